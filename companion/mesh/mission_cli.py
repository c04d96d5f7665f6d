"""``companion mission start|stop|land``: the operator's commands to a running swarm.

Opens an observer session on the mesh (it publishes no state and declares no
liveliness), looks for the swarm's agents for a moment, sends the command (several
copies of one command id: agents act once per id), then watches the agents' states
for their acknowledgement (``last_command`` equal to the command id) and says what it
saw. An agent that does not report ``last_command`` is confirmed by its phase moving
to one that the command leads to (start: takeoff/offboard/flying; land: landing/landed/
done; stop: holding) when it does. Exit 0 when every agent addressed confirmed, 1 when
some did not or none was found, 2 for bad arguments.

Examples::

    companion mission start --swarm lab --connect tcp/192.168.1.21:7447
    companion mission land --swarm lab --connect tcp/127.0.0.1:7447 --agent 3
    companion mission stop --swarm lab --scout        # find peers by multicast (a lab LAN)
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from companion.mesh.messages import COMMAND_KINDS
from companion.mesh.session import Mesh, MeshConfig

# phases that show an agent acted on a command (fallback when it does not report last_command)
PHASES_AFTER = {
    "start": {"takeoff", "offboard", "flying"},
    "land": {"landing", "landed", "done"},
    "stop": {"holding", "hold"},
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("command", choices=COMMAND_KINDS, help="what the swarm should do")
    parser.add_argument("--swarm", default="swarm", help="swarm name (the mesh key prefix; default: swarm)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="an agent's Zenoh endpoint, e.g. tcp/127.0.0.1:7447 (repeat for several)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="also listen on this endpoint (optional)")
    parser.add_argument("--scout", action="store_true",
                        help="find peers by Zenoh multicast scouting on the LAN instead of --connect")
    parser.add_argument("--agent", type=int, default=None, metavar="ID",
                        help="address one agent only (default: every agent)")
    parser.add_argument("--discover", type=float, default=1.5, metavar="S",
                        help="how long to look for agents before sending [s] (default 1.5)")
    parser.add_argument("--timeout", type=float, default=5.0, metavar="S",
                        help="how long to wait for acknowledgements [s] (default 5)")
    parser.add_argument("--json", action="store_true", help="print one JSON summary instead of text")


def run(args: argparse.Namespace) -> int:
    if not args.connect and not args.scout:
        print("companion mission: give --connect ENDPOINT (an agent's Zenoh endpoint, e.g. "
              "tcp/127.0.0.1:7447) or --scout to find peers on the LAN", file=sys.stderr)
        return 2
    try:
        cfg = MeshConfig(args.swarm, None, listen=tuple(args.listen), connect=tuple(args.connect),
                         multicast_scouting=bool(args.scout), gossip_scouting=bool(args.scout), observer=True)
    except ValueError as e:
        print(f"companion mission: {e}", file=sys.stderr)
        return 2
    try:
        mesh = Mesh(cfg).open()
    except ConnectionError as e:
        print(f"companion mission: {e}", file=sys.stderr)
        return 1
    try:
        report = _send_and_watch(mesh, args)
    finally:
        mesh.close()
    if args.json:
        print(json.dumps(report))
    else:
        for line in report["lines"]:
            print(line)
    return 0 if report["ok"] else 1


def _present(mesh: Mesh) -> set[int]:
    return mesh.alive() | set(mesh.latest())


def _send_and_watch(mesh: Mesh, args: argparse.Namespace) -> dict:
    t_open = time.monotonic()
    # Look for agents: liveliness history arrives at once; states within a tick or two.
    deadline = t_open + max(0.0, args.discover)
    while time.monotonic() < deadline:
        seen = _present(mesh)
        wanted = {args.agent} if args.agent is not None else seen
        # go once every agent addressed has been heard from (its phase before is then known)
        if seen and wanted and wanted <= set(mesh.latest()):
            break
        time.sleep(0.05)
    before = _present(mesh)
    addressed = {args.agent} if args.agent is not None else set(before)

    phase_before = {aid: p.state.phase for aid, p in mesh.latest().items()}
    cmd = mesh.send_command(args.command, target=args.agent, issued_by="mission-cli")
    t_sent = time.monotonic()
    acked: dict[int, float] = {}
    by_phase: dict[int, tuple[float, str, str]] = {}  # agent -> (delay, phase before, after)
    expected = PHASES_AFTER[args.command]
    next_repeat = t_sent + 0.2
    while time.monotonic() < t_sent + args.timeout:
        now = time.monotonic()
        for aid, peer in mesh.latest().items():
            if aid in acked or peer.received_at < t_sent:
                continue
            if peer.state.last_command == cmd.command_id:
                acked[aid] = peer.received_at - t_sent
                by_phase.pop(aid, None)
            elif (peer.state.last_command is None and peer.state.phase in expected
                  and phase_before.get(aid) not in expected and aid not in by_phase):
                by_phase[aid] = (peer.received_at - t_sent, str(phase_before.get(aid)), peer.state.phase)
        if args.agent is None:
            addressed |= _present(mesh)  # an agent that shows up late is addressed too
        if addressed and addressed <= set(acked):
            break
        if addressed and addressed <= set(acked) | set(by_phase) and now > t_sent + 0.5:
            break  # phase-confirmed ones cannot ack later; give real acks half a second
        if now >= next_repeat and now < t_sent + 2.0:
            mesh.send_command(args.command, target=args.agent, command_id=cmd.command_id, issued_by="mission-cli")
            next_repeat = now + 0.2
        time.sleep(0.02)

    latest = mesh.latest()
    alive = mesh.alive()
    target_text = f"agent {args.agent}" if args.agent is not None else "every agent"
    lines = [f"sent {args.command} (command {cmd.command_id}) to {target_text} of swarm '{args.swarm}'"]
    agents = []
    for aid in sorted(addressed | set(acked)):
        peer = latest.get(aid)
        phase = peer.state.phase if peer else None
        if aid in acked:
            status = "acknowledged"
            lines.append(f"  agent {aid}: acknowledged after {acked[aid] * 1000:.0f} ms (phase {phase})")
        elif aid in by_phase:
            delay, p0, p1 = by_phase[aid]
            status = "confirmed by phase"
            lines.append(f"  agent {aid}: phase {p0} -> {p1} after {delay * 1000:.0f} ms "
                         f"(it reports no command acknowledgement; taken as delivered)")
        elif peer is None:
            status = "alive, no state" if aid in alive else "not seen"
            lines.append(f"  agent {aid}: {status}: no acknowledgement")
        else:
            status = "no acknowledgement"
            why = "" if peer.state.last_command is not None else (
                "; it reports no command acknowledgement (last_command), so only a phase change could confirm")
            lines.append(f"  agent {aid}: no acknowledgement within {args.timeout:g} s "
                         f"(last state {peer.age_s():.1f} s ago, phase {phase}, alive: {'yes' if aid in alive else 'no'}{why})")
        delay_s = acked.get(aid, by_phase.get(aid, (None,))[0])
        agents.append({"id": aid, "status": status, "phase": phase,
                       "ack_ms": None if delay_s is None else round(delay_s * 1000, 1)})
    if not addressed:
        lines.append("  no agent seen on the mesh: is the swarm running, and are --swarm and --connect right?")
    confirmed = set(acked) | set(by_phase)
    ok = bool(addressed) and addressed <= confirmed
    missing = sorted(addressed - confirmed)
    lines.append("all addressed agents confirmed" if ok else
                 (f"NOT acknowledged by: {', '.join(map(str, missing))}" if addressed else "nothing confirmed"))
    return {"command": args.command, "command_id": cmd.command_id, "swarm": args.swarm, "target": args.agent,
            "agents": agents, "ok": ok, "lines": lines}

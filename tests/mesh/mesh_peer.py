"""A stand-in agent for cross-process mesh tests: publishes its state at a fixed rate and
acts on swarm commands the way the real agent does (phase change + last_command).

python tests/mesh/mesh_peer.py --swarm S --id N --listen PORT [--connect PORT ...] [--rate HZ]
Prints one JSON line {"event": "ready"} once its session is open, then a line per command.
"""

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from companion.mesh import Mesh, MeshConfig, StateMessage, new_boot_id  # noqa: E402

PHASE_AFTER = {"start": "flying", "stop": "holding", "land": "landing"}


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--swarm", required=True)
    p.add_argument("--id", type=int, required=True)
    p.add_argument("--listen", type=int, required=True)
    p.add_argument("--connect", type=int, action="append", default=[])
    p.add_argument("--rate", type=float, default=20.0)
    p.add_argument("--lease", type=float, default=1.0)
    p.add_argument("--no-ack", action="store_true", help="act on commands but never report last_command")
    p.add_argument("--deaf", action="store_true", help="ignore every command")
    a = p.parse_args()
    cfg = MeshConfig(a.swarm, a.id, listen=(f"tcp/127.0.0.1:{a.listen}",),
                     connect=tuple(f"tcp/127.0.0.1:{c}" for c in a.connect), lease_s=a.lease)
    boot = new_boot_id()
    phase, ack, seq = "waiting", None, 0
    with Mesh(cfg) as mesh:
        print(json.dumps({"event": "ready", "id": a.id, "boot": boot}), flush=True)
        period = 1.0 / a.rate
        while True:
            for cmd in mesh.poll_commands():
                if a.deaf:
                    continue
                phase, ack = PHASE_AFTER[cmd.kind], (None if a.no_ack else cmd.command_id)
                print(json.dumps({"event": "command", "kind": cmd.kind, "cid": cmd.command_id}), flush=True)
            seq += 1
            n = len(mesh.neighbours())
            mesh.publish_state(StateMessage(a.id, seq, boot, (float(a.id), 0.0, 1.0), (0.0, 0.0, 0.0), 1.0, 1.0, 1.0,
                                            slot=a.id, phase=phase, loop_hz=a.rate, neighbours=n, last_command=ack))
            time.sleep(period)


if __name__ == "__main__":
    sys.exit(main())

"""The launcher's observer session on H4's mesh (`companion.mesh.Mesh` in observer mode).

It subscribes to every agent's state, declares no liveliness token (so it never counts as a
swarm member at anyone's start barrier) and publishes no state; it sends swarm commands.
"""

from __future__ import annotations

import time

from companion.mesh import Mesh, MeshConfig
from companion.swarm.observer import ObservedState, RateEstimator


class MeshObserver:
    """SwarmObserver over Zenoh: listen on `listen`, connect to every agent's endpoint."""

    def __init__(self, *, swarm_name: str, listen: str, connect: list[str],
                 agent_ids: list[int], lease_s: float = 3.0) -> None:
        self.agent_ids = tuple(agent_ids)
        self.mesh = Mesh(MeshConfig(swarm=swarm_name, observer=True, listen=(listen,),
                                    connect=tuple(connect), lease_s=lease_s))
        self._rates: dict[int, RateEstimator] = {}
        self._last_seen: dict[int, tuple[int, int]] = {}  # agent -> (boot, seq) already counted

    def open(self) -> None:
        self.mesh.open()

    def close(self) -> None:
        self.mesh.close()

    def alive_ids(self) -> set[int]:
        return self.mesh.alive()

    @property
    def stats(self) -> dict:
        return self.mesh.stats.snapshot()

    def latest(self) -> dict[int, ObservedState]:
        out: dict[int, ObservedState] = {}
        for aid, peer in self.mesh.latest().items():
            st = peer.state
            rate = self._rates.setdefault(aid, RateEstimator())
            if self._last_seen.get(aid) != (st.boot, st.seq):
                self._last_seen[aid] = (st.boot, st.seq)
                rate.add(peer.received_at, st.seq)
            # obstacle id:mode per obstacle in its table; agents that do not share their
            # table still say whether they are avoiding
            modes = " ".join(f"{oid}:{mode}" for oid, mode in st.modes) or (
                "avoiding" if st.avoiding else "")
            out[aid] = ObservedState(
                agent_id=aid, received_at=peer.received_at, seq=st.seq,
                position=(float(st.position[0]), float(st.position[1])),
                phase=st.phase, modes=modes, neighbours=st.neighbours,
                avoiding=bool(st.avoiding),
                loop_hz=rate.rate() or st.loop_hz,  # measured from seq, else what it reports
            )
        return out

    def send_command(self, kind: str) -> None:
        # Three copies of one command id: agents act once, a copy lost while routes are
        # still forming does not matter.
        self.mesh.send_command(kind, repeats=3, issued_by="companion-swarm")



"""The agent's view of the Zenoh mesh (companion.mesh.Mesh) through the MeshPort interface."""

from __future__ import annotations

import time

import numpy as np

from companion.app.ports import OwnState, Peer
from companion.config import DroneConfig


class ZenohMeshPort:
    """One Zenoh peer session per agent: explicit endpoints, scouting as configured."""

    def __init__(self, cfg: DroneConfig) -> None:
        from companion.mesh import Mesh, MeshConfig, new_boot_id

        self._mesh = Mesh(MeshConfig(
            swarm=cfg.swarm_name, agent_id=cfg.agent_id, listen=cfg.mesh.listen, connect=cfg.mesh.connect,
            multicast_scouting=cfg.mesh.multicast_scouting, gossip_scouting=cfg.mesh.gossip_scouting,
            ttl_s=cfg.mesh.ttl_s, lease_s=cfg.mesh.lease_s,
        ))
        self._boot = new_boot_id()
        self._seq = 0
        self._rate_hz = cfg.rate_hz
        self.neighbour_count = 0
        self._last_command: str | None = None

    @property
    def stats(self):
        return self._mesh.stats

    def open(self) -> None:
        self._mesh.open()

    def close(self) -> None:
        self._mesh.close()

    def publish(self, s: OwnState) -> None:
        from companion.mesh import StateMessage

        self._seq += 1
        v_cmd = _tuple2(s.v_cmd)
        predicted = _tuple2(s.predicted)
        self._mesh.publish_state(StateMessage(
            agent_id=s.agent_id, seq=self._seq, boot=self._boot,
            position=tuple(float(v) for v in s.position[:3]), velocity=tuple(float(v) for v in s.velocity[:3]),
            J=float(s.J), J_q=float(s.J_q), shared_signal=float(s.shared_signal), slot=int(s.slot),
            avoiding=bool(s.avoiding), phase=s.phase, loop_hz=s.loop_hz if s.loop_hz is not None else self._rate_hz, neighbours=self.neighbour_count,
            last_command=self._last_command,
            t_sample=s.t_sample, v_cmd=v_cmd, predicted=predicted,
            # last, just before it goes out: receivers learn our clock from it (companion.mesh.clock)
            t_send=time.monotonic(),
        ))

    def peers(self, now: float | None = None) -> list[Peer]:
        """Fresh peers; ``age_s`` is the age of each one's position sample on our clock at ``now``."""
        now = time.monotonic() if now is None else now
        out = [_peer(p, now) for p in self._mesh.neighbours(now)]
        self.neighbour_count = len(out)
        return out

    def alive(self) -> set[int]:
        return self._mesh.alive()

    def set_neighbour_count(self, n: int) -> None:
        """How many neighbours the law used (what our state's ``nb`` says)."""
        self.neighbour_count = n

    def poll_commands(self) -> list[str]:
        """Commands since the last poll; the id of the last one is acknowledged in our state."""
        cmds = self._mesh.poll_commands()
        if cmds:
            self._last_command = cmds[-1].command_id
        return [c.kind for c in cmds]


def _tuple2(v) -> tuple[float, float] | None:
    return None if v is None else tuple(float(x) for x in np.asarray(v, dtype=float)[:2])


def _vec2(v) -> np.ndarray | None:
    return None if v is None else np.asarray(v[:2], dtype=float)


def _peer(p, now: float) -> Peer:
    st = p.state
    return Peer(agent_id=p.agent_id, slot=int(st.slot), position=np.asarray(st.position[:2], dtype=float),
                signal=float(st.shared_signal), age_s=p.sample_age_s(now), phase=st.phase,
                velocity=_vec2(st.velocity), v_cmd=_vec2(st.v_cmd), predicted=_vec2(st.predicted),
                rx_age_s=p.age_s(now))

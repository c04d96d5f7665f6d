"""The agent's view of H4's Zenoh mesh (companion.mesh.Mesh) through the MeshPort interface."""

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
        self._mesh.publish_state(StateMessage(
            agent_id=s.agent_id, seq=self._seq, boot=self._boot,
            position=tuple(float(v) for v in s.position[:3]), velocity=tuple(float(v) for v in s.velocity[:3]),
            J=float(s.J), J_q=float(s.J_q), shared_signal=float(s.shared_signal), slot=int(s.slot),
            avoiding=bool(s.avoiding), phase=s.phase, loop_hz=s.loop_hz if s.loop_hz is not None else self._rate_hz, neighbours=self.neighbour_count,
            last_command=self._last_command,
        ))

    def peers(self) -> list[Peer]:
        now = time.monotonic()
        out = [Peer(agent_id=p.agent_id, slot=int(p.state.slot), position=np.asarray(p.state.position[:2], dtype=float),
                    signal=float(p.state.shared_signal), age_s=p.age_s(now), phase=p.state.phase)
               for p in self._mesh.neighbours(now)]
        self.neighbour_count = len(out)
        return out

    def alive(self) -> set[int]:
        return self._mesh.alive()

    def poll_commands(self) -> list[str]:
        """Commands since the last poll; the id of the last one is acknowledged in our state."""
        cmds = self._mesh.poll_commands()
        if cmds:
            self._last_command = cmds[-1].command_id
        return [c.kind for c in cmds]

"""The swarm mesh: Zenoh peer sessions, state messages, liveliness, swarm commands.

``messages`` is pure (encoding and validation); ``session`` owns the Zenoh session;
``mission_cli`` is ``companion mission start|stop|land``.
"""

from companion.mesh.messages import (
    COMMAND_KINDS,
    Rejected,
    StateMessage,
    SwarmCommand,
    decode_command,
    decode_state,
    new_boot_id,
)
from companion.mesh.session import (
    Mesh,
    MeshConfig,
    MeshStats,
    PeerState,
    alive_key,
    command_key,
    state_key,
)

__all__ = [
    "COMMAND_KINDS", "Rejected", "StateMessage", "SwarmCommand", "decode_command", "decode_state",
    "new_boot_id", "Mesh", "MeshConfig", "MeshStats", "PeerState", "alive_key", "command_key", "state_key",
]

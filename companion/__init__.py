"""Companion-computer flight stack for drone swarms that locate a signal source.

Sub-packages, one job each:

- ``companion.control``: the thesis' control law, pure numpy, no I/O, no clocks.
- ``companion.sim``: offline simulator, Monte Carlo, metrics and plots.
- ``companion.mocap``, ``companion.mesh``, ``companion.flight``: the I/O edges
  (OptiTrack NatNet, Zenoh, MAVSDK).
- ``companion.app``: the asyncio agent that wires edges to the control core.
"""

__version__ = "0.1.0"

"""The flight agent (``companion run``): asyncio tasks wiring the edges to the control core.

Modules: ``agent`` (tasks, phases, the control loop), ``failsafe`` (pure state machines),
``watchdog`` (the out-of-loop stall watchdog), ``records`` (MCAP flight records),
``sdnotify`` (systemd notify), ``pose`` (pose sources), ``ports`` (edge interfaces),
``main`` (builds the real edges from a DroneConfig), ``cli``.
"""

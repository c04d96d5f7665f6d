"""Offline simulator of the swarm: the world (signal, obstacles, sensing), agent dynamics
(single integrator, optional lag and transport delay), communication graphs, a batched Monte
Carlo engine that steps every trial and agent at once through the control core's own functions,
and the metrics of DESIGN section 3. ``cli``, ``plots`` and ``report`` are H2's."""

"""Benchmark suite: how fast and how light each layer of the stack is, measured.

`companion bench` (or `scripts/bench`, which also regenerates the README table) runs every
benchmark in this package and writes one JSON file. These are benchmarks, not tests: nothing
here asserts a time. Each number carries its unit and, where it was repeated, its median and
percentiles, because the machines we run on are shared and noisy. The comparison that matters
(batched against one agent at a time) is measured side by side, interleaved in one run, so
that the ratio is not an artefact of the machine's mood.

Modules, one benchmark each:

- `control_tick`: one `AgentController.step`.
- `batched_sim`: Monte Carlo trials per second, against one-at-a-time stepping.
- `flight`: a virtual swarm in SITL: end-to-end latency, scale, footprint.
- `mesh_traffic`: size and rate of state messages, all-to-all against range-limited.
"""

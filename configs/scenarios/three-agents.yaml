# Three agents, no obstacle (2.2.1, 2.2.2): Figure 1 (the estimation matrix loses rank when the
# formation transient makes the agents collinear), Figure 2 (memory of 0..5 own samples smooths
# the dropouts out) and Figure 3 (normalisation never / always / selective). The agents start on
# a line across the direction of the target, so the transient into the circle [15] passes
# through collinear configurations. Vary `memory` and `normalisation` to reproduce the figures:
#   companion sim configs/scenarios/three-agents.yaml        (memory 5, selective)
# Checks: memory 5 removes the gradient dropouts memory 0 shows; selective normalisation brings
# the swarm to rest, always-normalise keeps it moving, never-normalise overshoots.
name: three-agents
figure: "Figure 1 / 2 / 3"
algorithm: 2
signal: {kind: quadratic, target: [6.0, 2.0], P: [[1, 0], [0, 1]]}
obstacles: []
agents:
  count: 3
  formation: circle
  radius: 0.5
  positions: [[0.0, -1.0], [0.0, 0.0], [0.0, 1.0]]
gains: {alpha: 1.8, beta: 5.0}
memory: 5
normalisation: selective
max_speed: 1.5
boundary: null
sim: {dt: 0.02, duration: 40.0, trials: 10, perturbation: 0.1, seed: 1}
# the thesis law as printed (chapter-2 figures): no delay compensation
compensation: {enabled: false}

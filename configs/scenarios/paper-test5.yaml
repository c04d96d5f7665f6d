# Thesis test 5, rendezvous (2.3.5): Figure 9.e; trajectories Figure 10.e / 14.e.
# Two sub-swarms of three (agents 1-3 around (0, 2), agents 4-6 around (0, -2)) join into one
# circle while an obstacle on the axis keeps them apart at first. Each sub-swarm keeps its
# members' circle offsets around its start point (agents.start_groups).
# Gains: Table 2, test 5 (alpha 1.0). Coordinates: DESIGN.md section 3.
# Checks: the sub-swarms rendezvous and locate the target with no collision (algorithm 2).
name: paper-test5
figure: "Figure 9.e / 10.e / 14.e"
algorithm: 2
signal: {kind: quadratic, target: [6.0, 0.0], P: [[1, 0], [0, 1]]}
obstacles: [[1.5, 0.0]]
agents:
  count: 6
  formation: circle
  radius: 0.5
  start_groups:
    - {agents: [0, 1, 2], at: [0.0, 2.0]}
    - {agents: [3, 4, 5], at: [0.0, -2.0]}
gains: {alpha: 1.0, beta: 5.0}
memory: 5
avoidance: {kappa: 1.5, h: 0.4, rho: 0.4, mu: 0.8, barrier: strongly_scaled_inverse_squared}
max_speed: 1.5
boundary: null
sim: {dt: 0.02, duration: 60.0, trials: 20, perturbation: 0.1, seed: 1}
# the thesis law as printed (chapter-2 figures): no delay compensation
compensation: {enabled: false}

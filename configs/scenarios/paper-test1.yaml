# Thesis test 1, canonical (2.3.5): Figure 9.a; trajectories Figure 10.a (algorithm 1) and
# Figure 14.a (algorithm 2). Six agents in a circle, one obstacle straight between them and the
# target: the decision point the hybrid modes resolve. Gains: Table 2, test 1.
# Coordinates: DESIGN.md section 3 (the thesis gives none).
# Checks: algorithm 2 locates the target in every trial with no collision.
name: paper-test1
figure: "Figure 9.a / 10.a / 14.a"
algorithm: 2
signal: {kind: quadratic, target: [6.0, 0.0], P: [[1, 0], [0, 1]]}
obstacles: [[3.0, 0.0]]
agents:
  count: 6
  formation: circle
  radius: 0.5
  start: [0.0, 0.0]
gains: {alpha: 1.8, beta: 5.0}
memory: 5
avoidance: {kappa: 1.5, h: 0.4, rho: 0.4, mu: 0.8, barrier: strongly_scaled_inverse_squared}
max_speed: 1.5
boundary: null
sim: {dt: 0.02, duration: 60.0, trials: 20, perturbation: 0.1, seed: 1}
# the thesis law as printed (chapter-2 figures): no delay compensation
compensation: {enabled: false}

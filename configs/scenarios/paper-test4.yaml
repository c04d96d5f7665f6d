# Thesis test 4, angle of approach (2.3.5, 2.3.4): Figure 9.d; trajectories Figure 10.d / 14.d.
# Target on the diagonal: the virtual box must be rotated to the gradient at detection.
# Gains: Table 2, test 4 (alpha 0.5). Coordinates: DESIGN.md section 3.
# Checks: algorithm 2 locates the target with no collision (rotation of the box works).
name: paper-test4
figure: "Figure 9.d / 10.d / 14.d"
algorithm: 2
signal: {kind: quadratic, target: [4.5, 4.5], P: [[1, 0], [0, 1]]}
obstacles: [[2.25, 2.25]]
agents:
  count: 6
  formation: circle
  radius: 0.5
  start: [0.0, 0.0]
gains: {alpha: 0.5, beta: 5.0}
memory: 5
avoidance: {kappa: 1.5, h: 0.4, rho: 0.4, mu: 0.8, barrier: strongly_scaled_inverse_squared}
max_speed: 1.5
boundary: null
sim: {dt: 0.02, duration: 60.0, trials: 20, perturbation: 0.1, seed: 1}
# the thesis law as printed (chapter-2 figures): no delay compensation
compensation: {enabled: false}

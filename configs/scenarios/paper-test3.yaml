# Thesis test 3, offset obstacles (2.3.5): Figure 9.c; trajectories Figure 10.c / 14.c.
# Obstacles offset in x: the agents meet first one obstacle, then two (mode changes of [12]).
# Gains: Table 2, test 3. Coordinates: DESIGN.md section 3.
# Checks: algorithm 2 locates the target with no collision.
name: paper-test3
figure: "Figure 9.c / 10.c / 14.c"
algorithm: 2
signal: {kind: quadratic, target: [6.0, 0.0], P: [[1, 0], [0, 1]]}
obstacles: [[2.5, 0.5], [4.2, -0.5]]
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

# Thesis test 2, bottleneck (2.3.5): Figure 9.b; trajectories Figure 10.b / 14.b.
# Two obstacles across the path; the swarm must squeeze between them (switching formation
# gain, 2.3.2). Gains: Table 2, test 2 (rho 0.2). Coordinates: DESIGN.md section 3.
# Checks: algorithm 2 passes the bottleneck and locates the target with no collision.
name: paper-test2
figure: "Figure 9.b / 10.b / 14.b"
algorithm: 2
signal: {kind: quadratic, target: [6.0, 0.0], P: [[1, 0], [0, 1]]}
obstacles: [[3.0, 0.8], [3.0, -0.8]]
agents:
  count: 6
  formation: circle
  radius: 0.5
  start: [0.0, 0.0]
gains: {alpha: 1.8, beta: 5.0}
memory: 5
avoidance: {kappa: 1.5, h: 0.4, rho: 0.2, mu: 0.8, barrier: strongly_scaled_inverse_squared}
max_speed: 1.5
boundary: null
sim: {dt: 0.02, duration: 60.0, trials: 20, perturbation: 0.1, seed: 1}
# the thesis law as printed (chapter-2 figures): no delay compensation
compensation: {enabled: false}

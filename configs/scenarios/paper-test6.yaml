# Thesis test 6, the target is an obstacle (2.3.5): Figure 9.f; trajectories Figure 10.f / 14.f.
# The signal source is itself a physical object: success is the formation centred on it with
# nobody inside its virtual box (keep-out entries = 0). A larger formation (A0 1.0) so the
# circle fits around the box. Gains: Table 2, test 6 (rho 0.2). Coordinates: DESIGN.md.
# Algorithm 1 digs a pit in J_q at the target and may not manage this: the report says what it does.
name: paper-test6
figure: "Figure 9.f / 10.f / 14.f"
algorithm: 2
signal: {kind: quadratic, target: [5.0, 0.0], P: [[1, 0], [0, 1]]}
obstacles: [[5.0, 0.0]]
agents:
  count: 6
  formation: circle
  radius: 1.0
  start: [0.0, 0.0]
gains: {alpha: 1.8, beta: 5.0}
memory: 5
avoidance: {kappa: 1.5, h: 0.4, rho: 0.2, mu: 0.8, barrier: strongly_scaled_inverse_squared}
max_speed: 1.5
boundary: null
# The obstacle is the source: perturb only the agents, so that the two stay one object.
sim: {dt: 0.02, duration: 60.0, trials: 20, perturbation: 0.1, perturb: [agents], seed: 1}
# the thesis law as printed (chapter-2 figures): no delay compensation
compensation: {enabled: false}

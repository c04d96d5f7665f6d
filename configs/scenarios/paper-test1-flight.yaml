# Thesis test 1 as it is FLOWN (the default of `companion swarm`): Figure 9.a / 14.a with the
# chapter-3 non-collision of the safety suite (3.2.2, version 2) that anything that flies runs
# (DESIGN section 2). Chapter 2 has no agent-to-agent avoidance: in the simulator paper-test1
# has agents merging while they slide along the barrier (agent collisions in 20 of 20 trials).
# The danger zone is 0.45 m instead of Table 7's 0.75 m because six agents on a circle of A0 0.5
# sit 0.5 m from their neighbours at rest: with 0.75 m, version 2 keeps pushing them apart and
# the formation never settles (DESIGN section 3, the thesis' own fix in 3.6.1.1). Gain a = 1.5
# instead of 0.6: with a 0.15 s velocity lag and 40 ms delay (what flight adds) it keeps the
# closest pair 0.23 m apart instead of 0.15 m (simulator, 10 trials), and without delay it
# still rests in every trial.
# Measured: `companion sim configs/scenarios/paper-test1-flight.yaml --trials 20` locates 20/20,
# no obstacle or agent collision, minimum separation 0.31 m, residual speed 0.
name: paper-test1-flight
figure: "Figure 9.a / 14.a (flown with the 3.2.2 safety suite)"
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
safety: {version: 2, noncollision: {danger_zone: 0.45, safety_radius: 0.0, gain: 1.5}}
sim: {dt: 0.02, duration: 60.0, trials: 20, perturbation: 0.1, seed: 1}

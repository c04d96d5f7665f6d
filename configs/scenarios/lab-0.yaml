# The lab with no obstacle (3.5): Figure 25 (simulation), Figure 26 (flight), Figure 27
# (formation centroid against time). Room of Table 6, four agents in shape [16] starting at the
# far end from the target, safety suite version 2 with the parameters of Table 7, as flight runs.
# Checks: the centroid reaches the target in every trial, nobody leaves the room, no two agents
# closer than 0.25 m; the residual speed is reported.
name: lab-0
figure: "Figure 25 / 26 / 27"
algorithm: 2
signal: {kind: quadratic, target: [6.0, -2.0], P: [[1, 0], [0, 1]]}
obstacles: []
agents:
  count: 4
  formation: asymmetric4
  # A0 1.0: the closest pair of shape [16] sits 0.66 A0 apart, outside the 0.5 m non-collision
  # danger zone below (3.6.1.1: the thesis enlarged the formation and shrank the zone).
  radius: 1.0
  start: [1.2, -2.0]
gains: {alpha: 0.5, beta: 2.0}
memory: 5
# Continuous saturation g / max(|g|, 0.1) instead of the printed selective normalisation: with
# the asymmetric shape [16] the printed one never lets the swarm rest (DESIGN.md, measured:
# lab-0 0/20 at rest, residual 0.24 m/s; saturate: 20/20, 0 m/s).
normalisation: saturate
# Lab-sized boxes: h 0.3 (reach 0.42 m when rotated), repulsion reach sqrt(rho) = 0.45 m.
avoidance: {kappa: 1.2, h: 0.3, rho: 0.2, mu: 0.8, barrier: strongly_scaled_inverse_squared}
max_speed: 0.5
boundary: {x: [0.1, 7.7], y: [-3.7, -0.5]}      # Table 6 (Randolph 26, version 2)
safety:
  version: 2
  boundary: {radius_of_effect: 0.3, gain: 0.5, safety_radius: 0.0}    # Tables 6 and 7
  noncollision: {danger_zone: 0.5, safety_radius: 0.0, gain: 0.6}     # Table 7, zone 0.75 -> 0.5
sim: {dt: 0.02, duration: 60.0, trials: 20, perturbation: 0.1, seed: 1}

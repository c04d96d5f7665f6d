# The SpaceDrones lab, Randolph 26 (thesis 3.5): target locating without obstacles.
# Room: the version-2 boundary of Table 6 (x 0.1..7.7 m, y -3.7..-0.5 m, radius of effect 0.3 m).
# Four agents in the asymmetric formation [16] (M1, RP1 physical; 4, 5 virtual), start near
# (1.2, -2), target (6, -2). The formation is enlarged and the non-collision zone shrunk so that
# neighbours do not sit inside each other's danger zone at rest (thesis 3.6.1.1; DESIGN.md 3).
name: randolph26-target
algorithm: 2
signal: {kind: quadratic, target: [6.0, -2.0], P: [[1, 0], [0, 1]]}
obstacles: []
agents:
  count: 4
  formation: asymmetric4
  radius: 0.9
  start: [1.2, -2.4]
gains: {alpha: 1.0, beta: 3.0}
memory: 5
avoidance: {kappa: 1.5, h: 0.4, rho: 0.4, mu: 0.8, barrier: strongly_scaled_inverse_squared}
max_speed: 0.5
boundary: {x: [0.1, 7.7], y: [-3.7, -0.5]}
sim: {dt: 0.02, duration: 90.0, trials: 5, perturbation: 0.1, seed: 1}

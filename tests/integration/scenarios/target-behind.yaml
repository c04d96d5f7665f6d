# A scenario nobody tuned to: the flown default's gains and safety suite (paper-test1-flight),
# three agents, the target behind and to the side of the start with an obstacle on the way.
# Flown on real PX4 by `scripts/swarm-trials` (sitl/README.md) to check that locating on PX4 is
# not a property of thesis test 1's geometry.
name: target-behind
algorithm: 2
signal: {kind: quadratic, target: [-4.0, 1.5], P: [[1, 0], [0, 1]]}
obstacles: [[-2.0, 0.6]]
agents:
  count: 3
  formation: circle
  radius: 0.5
  start: [0.0, 0.0]
gains: {alpha: 1.8, beta: 5.0}
memory: 5
avoidance: {kappa: 1.5, h: 0.4, rho: 0.4, mu: 0.8, barrier: strongly_scaled_inverse_squared}
max_speed: 1.5
boundary: null
safety: {version: 2, noncollision: {danger_zone: 0.45, safety_radius: 0.0, gain: 1.5}}
sim: {dt: 0.02, duration: 60.0, trials: 10, perturbation: 0.1, seed: 3}

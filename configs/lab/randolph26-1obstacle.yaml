# The SpaceDrones lab, Randolph 26 (thesis 3.6, Figure 28 left): one obstacle between the swarm
# and the target. Room and formation as randolph26-target.yaml. The obstacle's virtual box
# (h 0.4) stays clear of the walls' 0.3 m radius of effect.
name: randolph26-1obstacle
algorithm: 2
signal: {kind: quadratic, target: [6.0, -2.0], P: [[1, 0], [0, 1]]}
obstacles: [[3.6, -2.0]]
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
sim: {dt: 0.02, duration: 120.0, trials: 5, perturbation: 0.1, seed: 1}

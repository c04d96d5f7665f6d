# Algorithm 1 limitation (2.3.7 and 2.5): Figure 11 (configuration), Figures 12-13 (estimated
# gradient field with ghost obstacles, A0 2.0), Figure 15 (algorithm 1, 20 perturbed trials:
# an agent collides) and Figure 16 (algorithm 2, same trials: nobody collides).
# Four agents in the asymmetric shape [16] with a large radius A0 2.0; two small obstacles
# (virtual box h 0.15, the size of a drone) between the start and the target; the boundary
# avoidance of 3.2.2 constrains agents 1 and 2 (the thesis' light red box).
# Checks: algorithm 1 collides in some of 20 trials, algorithm 2 in none.
name: alg1-limitation
figure: "Figure 11 / 12 / 15 / 16"
algorithm: 1
signal: {kind: quadratic, target: [7.0, 0.0], P: [[1, 0], [0, 1]]}
obstacles: [[3.5, 0.1], [4.5, -1.1]]
agents:
  count: 4
  formation: asymmetric4
  radius: 2.0
  start: [0.0, 0.0]
gains: {alpha: 1.8, beta: 5.0}
memory: 5
avoidance: {kappa: 1.5, h: 0.15, rho: 0.2, mu: 0.8, barrier: strongly_scaled_inverse_squared}
max_speed: 1.5
boundary: {x: [-2.0, 9.5], y: [-2.0, 1.6]}
safety:
  version: 2
  boundary: {radius_of_effect: 0.3, gain: 0.5, safety_radius: 0.0, agents: [0, 1]}
  noncollision: {danger_zone: 0.5, safety_radius: 0.0, gain: 0.6}
sim: {dt: 0.02, duration: 60.0, trials: 20, perturbation: 0.1, seed: 1}
# the thesis law as printed (chapter-2 figures): no delay compensation
compensation: {enabled: false}

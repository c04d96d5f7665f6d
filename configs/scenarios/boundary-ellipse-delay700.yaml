# Boundary avoidance on an ellipse (3.2.1.3): Figure 20 (right), Figure 21, with a 700 ms transport delay of the
# velocity command (the thesis measured about 700 ms on the lab drones and saw the overshoot).
# One agent follows an ellipse larger than the allowed box {|x| <= 1.3, |y| <= 0.5}; boundary
# avoidance (version 1, the version the thesis tested here) is disabled inside the subspace
# {|x| <= 0.8, |y| <= 0.2}, i.e. radius of effect 0.5 m in x and 0.3 m in y. Agent 1 applies
# boundary avoidance, agent 2 does not (the outer path of Figure 20); the agents run half a
# lap apart (reference phase 2 pi i / N) so that they never meet.
# Checks: the overshoot beyond the boundary (version 1 vs 2, 0 vs 700 ms, with and without a
# velocity lag: Figures 20-23), measured by H1's tests on this file.
name: boundary-ellipse-delay700
figure: "Figure 20 (right), Figure 21"
algorithm: 2
signal: {kind: quadratic, target: [0.0, 0.0]}   # unused: the agents follow the reference
obstacles: []
agents:
  count: 2
  formation: circle
  radius: 0.0
  positions: [[1.0, 0.0], [-1.8, 0.0]]   # agent 1 starts inside the box, agent 2 on the path
gains: {alpha: 0.0, beta: 0.0}
max_speed: 1.5
boundary: {x: [-1.3, 1.3], y: [-0.5, 0.5]}
safety:
  version: 1
  boundary: {radius_of_effect: {x: 0.5, y: 0.3}, gain: 0.5, safety_radius: 0.0, agents: [0]}
  noncollision: {danger_zone: 0.3, safety_radius: 0.0, gain: 0.6}
reference: {kind: ellipse, center: [0.0, 0.0], semi_axes: [1.8, 0.9], period_s: 20.0, gain: 1.0}
dynamics: {lag_s: 0.0, delay_s: 0.7}
success: {tolerance_m: 10.0, rest_speed: 10.0}
sim: {dt: 0.02, duration: 40.0, trials: 1, perturbation: 0.0, seed: 1}
# the thesis law as printed (chapter-2 figures): no delay compensation
compensation: {enabled: false}

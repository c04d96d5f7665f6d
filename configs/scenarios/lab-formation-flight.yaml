# Formation flight in the lab (3.3): Figure 24. Three agents on a circle that rotates at a
# constant rate ([24]), with a go-to-point term holding the formation centre at the room centre
# the thesis used ([4.0, -1.54]). No target seeking (alpha 0): the signal block is only the
# room centre, used to score the centroid. The rotating formation never rests, so the rest
# speed is set above max_speed and only the centroid is judged (the thesis judged it that way:
# boundary avoidance distorts the circle near the wall at y = -0.5).
# Checks: nobody leaves the room, no two agents closer than 0.25 m, the centroid holds the centre.
name: lab-formation-flight
figure: "Figure 24"
algorithm: 2
signal: {kind: quadratic, target: [4.0, -1.54], P: [[1, 0], [0, 1]]}
obstacles: []
agents:
  count: 3
  formation: rotating_circle
  radius: 1.0
  omega: 0.3                   # [rad/s], one turn in about 21 s
  center: [4.0, -1.54]
  center_gain: 0.5
  start: [4.0, -2.2]
gains: {alpha: 0.0, beta: 2.0}
memory: 5
max_speed: 0.5
boundary: {x: [0.1, 7.7], y: [-3.7, -0.5]}      # Table 6
safety:
  version: 2
  boundary: {radius_of_effect: 0.3, gain: 0.5, safety_radius: 0.0}    # Tables 6 and 7
  noncollision: {danger_zone: 0.5, safety_radius: 0.0, gain: 0.6}     # Table 7, zone 0.5
success: {tolerance_m: 0.5, rest_speed: 1.0}
sim: {dt: 0.02, duration: 60.0, trials: 5, perturbation: 0.1, perturb: [agents], seed: 1}

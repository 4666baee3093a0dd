# Scenario 1 with a look-alike (follower eval follow --scenario corridor_lookalike): the corridor's
# walk, and a person dressed like the target (shirt CIE76 dE 8.1, pants dE 8.8 from the target's;
# same height, so the same build) crosses the corridor between the robot and the target on the way
# out, then walks back to the corridor's start and stands there while the target returns.
name: corridor_lookalike
corridors:
  - {path: [[-1.5, 0], [10, 0], [10, 7.5]], width: 2.4}
robot: {x: 0.0, y: 0.0, theta: 0.0}
target:
  path: [[1.0, 0.0], [10.0, 0.0], [10.0, 6.5]]
  speed: 0.4
  out_and_back: true
  start_delay_s: 1.0
  shirt: [0.8, 0.12, 0.12]
  pants: [0.12, 0.14, 0.35]
people:
  - behaviour: waypoints
    path: [[5.0, 0.9], [5.0, -0.9], [-0.8, -0.9]]
    speed: 0.6
    start_delay_s: 11.0
    height: 1.75
    shirt: [0.74, 0.15, 0.13]
    pants: [0.14, 0.15, 0.31]

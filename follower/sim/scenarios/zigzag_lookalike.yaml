# Scenario 2 with a look-alike (follower eval follow --scenario zigzag_lookalike): the zigzag's walk,
# and a person dressed like the target (shirt CIE76 dE 10.6, pants dE 3.4; same height, so the same
# build) crosses between the robot and the target on the third leg, then walks back along the
# zigzag to its start (passing the target head-on when it returns).
name: zigzag_lookalike
corridors:
  - {path: [[-1.5, 0], [6, 0], [6, 4], [11, 4], [11, 8], [16.5, 8]], width: 2.4}
robot: {x: 0.0, y: 0.0, theta: 0.0}
target:
  path: [[1.0, 0.0], [6.0, 0.0], [6.0, 4.0], [11.0, 4.0], [11.0, 8.0], [15.5, 8.0]]
  speed: 0.4
  out_and_back: true
  start_delay_s: 1.0
  shirt: [0.1, 0.55, 0.2]
  pants: [0.3, 0.25, 0.2]
people:
  - behaviour: waypoints
    path: [[8.0, 4.9], [8.0, 3.1], [6.0, 3.1], [6.0, 0.0], [-0.8, 0.0]]
    speed: 0.6
    start_delay_s: 28.5
    height: 1.75
    shirt: [0.13, 0.5, 0.22]
    pants: [0.27, 0.24, 0.2]

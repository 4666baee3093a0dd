# Scenario 3 with a look-alike (follower eval follow --scenario home_lookalike): the home's walk, and
# a person dressed like the target (shirt CIE76 dE 7.0, pants dE 3.4; same height, so the same
# build) crosses the kitchen between the robot and the target, then stands by the counter.
name: home_lookalike
walls:
  # outer walls of a 12 m x 8 m flat
  - [0, 0, 12, 0]
  - [12, 0, 12, 8]
  - [12, 8, 0, 8]
  - [0, 8, 0, 0]
  # living room | kitchen and bedroom, doorway at y 2.5..3.7
  - [5, 0, 5, 2.5]
  - [5, 3.7, 5, 8]
  # kitchen | bedroom, doorway at x 8.5..9.7
  - [5, 4.5, 8.5, 4.5]
  - [9.7, 4.5, 12, 4.5]
boxes:
  - {center: [1.2, 6.8], size: [2.0, 0.8], height: 0.8, color: [0.35, 0.3, 0.55]}   # sofa
  - {center: [3.0, 5.6], size: [0.8, 0.6], height: 0.45, color: [0.5, 0.35, 0.2]}   # coffee table
  - {center: [10.5, 1.5], size: [1.2, 0.8], height: 0.75, color: [0.6, 0.45, 0.3]}  # kitchen table
  - {center: [6.0, 0.4], size: [2.0, 0.6], height: 0.9, color: [0.8, 0.8, 0.82]}    # counter
  - {center: [10.6, 6.8], size: [2.0, 1.4], height: 0.5, color: [0.7, 0.7, 0.9]}    # bed
robot: {x: 1.0, y: 2.0, theta: 0.0}
target:
  path: [[2.0, 2.0], [3.8, 3.1], [6.3, 3.1], [8.0, 2.5], [9.1, 3.3], [9.1, 5.8], [7.2, 6.5]]
  speed: 0.4
  out_and_back: true
  start_delay_s: 1.0
  shirt: [0.9, 0.75, 0.1]
  pants: [0.15, 0.15, 0.15]
people:
  - behaviour: waypoints
    path: [[6.9, 4.1], [6.9, 1.2], [5.6, 1.2]]
    speed: 0.6
    start_delay_s: 13.0
    height: 1.75
    shirt: [0.86, 0.72, 0.16]
    pants: [0.18, 0.17, 0.16]

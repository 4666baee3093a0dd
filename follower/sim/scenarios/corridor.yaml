# Scenario 1 (the paper's Fig. 13a): a straight corridor with one right-angle turn.
name: corridor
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

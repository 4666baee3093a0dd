# Scenario 2 (the paper's Fig. 13c): a zigzag with several right-angle turns.
name: zigzag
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

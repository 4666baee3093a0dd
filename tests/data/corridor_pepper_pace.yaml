# Scenario 1 at a pace a Pepper under default ALMotion limits (0.35 m/s) can follow (the end-to-end test).
name: corridor_pepper_pace
corridors:
  - {path: [[-1.5, 0], [10, 0], [10, 7.5]], width: 2.4}
robot: {x: 0.0, y: 0.0, theta: 0.0}
target:
  path: [[1.0, 0.0], [10.0, 0.0], [10.0, 6.5]]
  speed: 0.3  # below the pepper profile's 0.35 m/s: a person Pepper can keep up with
  out_and_back: true
  start_delay_s: 1.0
  shirt: [0.8, 0.12, 0.12]
  pants: [0.12, 0.14, 0.35]

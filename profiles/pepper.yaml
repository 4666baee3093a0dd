# follower profile for a real Pepper driven over the network (NAOqi, via the `qi` package).
# The URL: this file, `--set robot.url=tcp://HOST:9559`, or the FOLLOWER_ROBOT_URL environment variable.
name: pepper
control_rate_hz: 15
perception: camera

robot:
  backend: naoqi
  url: tcp://127.0.0.1:9559   # the virtual Pepper (`follower sim serve-naoqi`); a robot: tcp://<pepper-ip>:9559
  credentials_file: null      # tcps:// only: a file with user/password or token (never logged)

distances: {desired_m: 1.0, min_m: 0.5, max_m: 2.0}

limits:                       # above ALMotion's default 0.35 m/s: sent as move config MaxVelXY (hardware 0.55)
  max_vx: 0.5
  max_vy: 0.3
  max_vtheta: 1.0
  max_acc: 0.8
  max_acc_theta: 2.5
  head_speed: 2.0

camera:
  width: 320
  height: 240
  rgb_hfov_deg: 56.3          # top camera (CameraTop)
  rgb_vfov_deg: 43.7
  depth_hfov_deg: 58.0        # 3-D sensor in the left eye (CameraDepth)
  depth_vfov_deg: 45.0
  fps: 30
  max_frame_age_s: 0.3

depth: {enabled: true, min_range_m: 0.4, max_range_m: 8.0}

detector:
  kind: cnn                   # a YOLO-NAS / YOLOv8 export: kind: onnx, model: path/to/model.onnx, format: auto
  model: models/detector.onnx
  score_threshold: 0.3

tracker:
  embedder: cnn
  reid_model: models/reid.onnx
  twin_beside: false         # true: a whole box in the target's look 0.2 m beside it is a twin, a contest (README: measured, not the default)
  second_track_candidates: false  # true: a second box on the target, where the lost target can be, may take it back (README: measured, not the default)
  ask_when_twin_seen: true  # while a twin once seen beside the target is out of view, nobody is taken back on looks alone: the robot asks

pose:
  shrink: 0.8
  min_valid_pixels: 5
  # RGB -> depth homography of the paper's Pepper (Eq. 3); recalibrate yours with
  # `follower calibrate homography --profile pepper --out my_h.yaml`
  homography:
    - [8.7795e-01, 2.7578e-02, 2.8110e+01]
    - [2.4932e-03, 8.5721e-01, -6.3316e+00]
    - [-1.9371e-04, 4.2107e-05, 1.0000e+00]

controller:
  kind: ppo
  policy: models/policy.onnx

recovery:
  lost_timeout_s: 3.0
  search_speed: 0.5
  search_timeout_s: 15.0
  head_first: true
  go_to_last_seen: true      # briefly lost: drive to the last sighting (people vanish round corners)
  give_way: true             # target not seen: back away from whoever walked up against the base
  drive_to_last_seen: false  # the search's first step: drive to desired_m short of the last sighting
  speech_text: "I lost you. Please stand in front of me and touch my head."
  head_touch_timeout_s: 60.0
  look_ahead: heading         # GoToLastSeen's gaze: 1 m on along the trail (heading) or where they walked on to (velocity; README)
  resume_search: false       # a search taken away by a hold goes on where it was (README: measured, not the default)
  wait_for_hidden_helper: false  # true: at the head touch, whoever walked up and stopped but is hidden a moment is waited for, 1 s (README: measured, not the default)

safety:
  enabled: true
  slow_zone_m: 0.8
  slow_speed: 0.15
  max_perception_age_s: 0.3
  watchdog_s: 0.5
  walker_echoes: false       # a laser echo beside one that just moved is that walker's (README: measured, not the default)
  unseen_walkers: false      # true: a walker who stepped into the lasers' blind gaps is kept at the minimum distance wherever they could be, 5 s (README: measured, not the default)
  wall_continuation_m: 1.0   # a wall seen running into unseen floor runs on this far, kept 0.03 m off (0: off)

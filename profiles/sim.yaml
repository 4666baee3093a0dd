# follower profile for the pybullet simulation. Every tunable lives here; `follower check-profile
# --profile sim` prints the whole profile with defaults filled in. Override one field with
# `--set section.field=value`.
name: sim
control_rate_hz: 15          # tree ticks per second (camera frames are rendered once per tick)
perception: camera           # camera = detector + tracker + depth pose; oracle = simulator truth (ablations)

robot:
  backend: sim

distances:
  desired_m: 1.0             # the paper's ideal distance
  min_m: 0.5                 # safety distance: never closer
  max_m: 2.0                 # beyond this the target counts as lost by the policy

limits:                      # Pepper: ~0.35 m/s under default ALMotion limits, 0.55 m/s hardware max
  max_vx: 0.5
  max_vy: 0.3
  max_vtheta: 1.0
  max_acc: 0.8
  max_acc_theta: 2.5
  head_yaw_min: -2.0857
  head_yaw_max: 2.0857
  head_pitch_min: -0.7068
  head_pitch_max: 0.4451
  head_speed: 2.0

camera:
  width: 320
  height: 240
  rgb_hfov_deg: 56.3
  rgb_vfov_deg: 43.7
  depth_hfov_deg: 58.0
  depth_vfov_deg: 45.0
  fps: 30
  max_frame_age_s: 0.3       # older frames are not used

depth:                       # simulated depth sensor model
  enabled: true
  min_range_m: 0.4
  max_range_m: 8.0
  noise_std_at_1m: 0.004
  edge_dropout: 0.5

detector:
  kind: cnn
  model: models/detector.onnx
  score_threshold: 0.3       # best F1 on a validation split
  threads: 1                 # onnxruntime threads (1 is faster on 2 busy cores)

tracker:
  # cnn+colour: the re-id CNN and part colour histograms, and after a look around the robot picks
  # someone only if both cues agree (README, "Who the target is"); cnn: the CNN alone
  embedder: cnn+colour
  reid_model: models/reid.onnx
  twin_beside: false         # true: a whole box in the target's look 0.2 m beside it is a twin, a contest (README: measured, not the default)
  second_track_candidates: false  # true: a second box on the target, where the lost target can be, may take it back (README: measured, not the default)
  ask_when_twin_seen: true  # while a twin once seen beside the target is out of view, nobody is taken back on looks alone: the robot asks

pose:
  shrink: 0.8                # fraction trimmed from the box in width and height (the paper: 80 %)
  min_valid_pixels: 5
  statistic: nearest_cluster # median of the nearest surface in the window (median = the paper's plain median)
  # RGB -> depth homography of the simulated robot: `follower calibrate homography --profile sim`
  # (fit plane 1.75 m, fit RMSE 0.48 px)
  homography:
    - [9.479393e-01, -6.136364e-04, 1.417365e+01]
    - [1.358707e-04, 9.487526e-01, -4.459707e+00]
    - [1.136382e-06, -3.823844e-06, 1.0]

controller:
  kind: proportional         # ppo = the trained policy; proportional = the baseline. Since the safety
                             # layer keeps the base off walls (safety.obstacle_*), PPO's sideways gait
                             # loses the person in scenario 1 (README, "Where it stands"): proportional
                             # is the default until a policy that faces the person beats it (issue #15)
  policy: models/policy.onnx
  k_distance: 1.2
  k_bearing: 1.8
  k_head: 0.6
  keep_in_view: 1.0          # below 1: the head keeps the person within this share of the half image width (1 = off; README)
  trail_graze: false        # true: past a jamb or an inner corner, and after a walk back past the base, the trail goal grazes walls (README)

recovery:
  lost_timeout_s: 3.0
  search_speed: 0.6
  search_timeout_s: 15.0
  head_first: true
  go_to_last_seen: true      # briefly lost: drive to the last sighting (people vanish round corners)
  give_way: true             # target not seen: back away from whoever walked up against the base
  drive_to_last_seen: false  # the search's first step: drive to desired_m short of the last sighting
  speech_text: "I lost you. Please stand in front of me and touch my head."
  head_touch_timeout_s: 30.0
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

sim:
  scenario: "1"
  distractors: 0
  render_depth: true
  # the 3-D sensor's frame rate (Hz; at most one frame per control tick)
  depth_fps: 15.0
  # how the 3-D sensor's image is made: "render" (a second TinyRenderer pass from the eye) or
  # "reproject" (the top camera's z-buffer moved into the eye's pose: identical geometry, no
  # values where only the eye sees, half the rendering cost; what lets the closed loop run
  # faster than real time on 2 cores)
  depth_source: reproject
  speech_tts: false
  touch_responder: true

# Contact reaching (paper §IV-A): two support platforms, the right one fixed relative to the
# left; one tag on the left platform; the right hand starts at a random position.
task: reach
simulation_duration: 20.0
directives:
- add_model:
    name: floor
    file: package://multisupport_models/scenes/floor.sdf
- add_weld:
    parent: world
    child: floor::floor
- add_model:
    name: reach_platforms
    file: package://multisupport_models/scenes/reach_platforms.sdf
- add_weld:
    parent: world
    child: reach_platforms::platforms
    X_PC:
      translation: [0.50, -0.12, 0.85]
randomization:
- model: reach_platforms
  # x, y (m) and yaw (deg) offsets of the platforms
  in_distribution: {min: [-0.05, -0.05, 0.0], max: [0.05, 0.05, 0.0]}
  out_of_distribution: {min: [-0.10, -0.10, 0.0], max: [0.10, 0.10, 0.0]}
effector_start:
- effector: right_hand
  in_distribution: {min: [-0.05, -0.05, -0.05], max: [0.05, 0.05, 0.05]}
  out_of_distribution: {min: [-0.10, -0.10, -0.10], max: [0.10, 0.10, 0.10]}
tags:
- id: 0
  frame: reach_platforms::tag_site
  size: 0.10
# SEIKO's weights when this task's demonstrator was tuned and its demonstrations recorded
# (the earlier defaults: hands weak against a stiff torso, a light velocity cost); the
# defaults of systems/seiko/params.py reach farther and release contacts smoothly.
seiko:
  w_hand_pos: 10.0
  w_hand_rot: 0.05
  w_posture: 0.05
  w_posture_legs: 0.05
  w_posture_torso: 2.0
  w_velocity: 0.001
  hand_force_target: 120.0

# Dishwasher, disturbance trial (paper §IV-C): close the upper then the lower drawer with the left hand; the
# lower one needs the right hand's support on top of the cabinet.
# The same scene as dishwasher.yaml (tests/test_scenarios_load.py holds them equal), plus a
# scripted pull that reopens the upper drawer 3 s after it was closed (systems/drawer_disturbance.py).
task: dishwasher
simulation_duration: 120.0
directives:
- add_model:
    name: floor
    file: package://multisupport_models/scenes/floor.sdf
- add_weld:
    parent: world
    child: floor::floor
- add_model:
    name: dishwasher
    file: package://multisupport_models/scenes/dishwasher.sdf
- add_weld:
    parent: world
    child: dishwasher::cabinet
    X_PC:
      translation: [0.52, 0.12, 0.0]
scene_joint_positions:
  dishwasher::upper_drawer_slide: 0.22
  dishwasher::lower_drawer_slide: 0.22
randomization:
- model: dishwasher
  in_distribution: {min: [-0.03, -0.05, -5.0], max: [0.03, 0.05, 5.0]}
tags:
- id: 3
  frame: dishwasher::top_tag_site
  size: 0.08
- id: 4
  frame: dishwasher::upper_drawer_tag_site
  size: 0.06
- id: 5
  frame: dishwasher::lower_drawer_tag_site
  size: 0.06
disturbances:
- joint: dishwasher::upper_drawer_slide
  after_closed_s: 3.0
  reopen_to: 0.15
  duration_s: 1.5
  max_force: 40.0

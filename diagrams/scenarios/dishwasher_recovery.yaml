# Dishwasher, recovery demonstrations (paper §IV-C: the policy "responds to disturbances that may
# reopen already closed drawers"): the disturbance trial's scene and pull (dishwasher_disturbance.yaml),
# the pull's wait after the upper drawer latched drawn per episode in [0.5, 8] s, and the
# opening it leaves in [2, 15] cm, from the disturbance stream, so the demonstrations recover
# from the states a trial's pull can leave (the hand still at the drawer, on its way to the
# support, or at the lower drawer) and from a drawer left barely open.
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
  after_closed_s: 0.5
  after_closed_max_s: 8.0
  reopen_to: 0.15
  reopen_to_min: 0.02
  duration_s: 1.5
  max_force: 40.0

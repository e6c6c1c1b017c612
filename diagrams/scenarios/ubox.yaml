# Non-prehensile U-box pushing (out of distribution for T-box policies): push the U-shaped box on the table to the fixed
# target outline with both hands; the right hand may rest on the table to reach far.
# Same placements as tbox.yaml (sized to the measured reach), so only the shape differs.
task: ubox
simulation_duration: 120.0
directives:
- add_model:
    name: floor
    file: package://multisupport_models/scenes/floor.sdf
- add_weld:
    parent: world
    child: floor::floor
- add_model:
    name: table
    file: package://multisupport_models/scenes/table.sdf
- add_weld:
    parent: world
    child: table::table
    X_PC:
      translation: [0.80, 0.0, 0.75]
- add_model:
    name: ubox_target
    file: package://multisupport_models/scenes/ubox_target.sdf
- add_weld:
    parent: table::table
    child: ubox_target::target
    X_PC:
      translation: [-0.22, 0.02, 0.0]
- add_model:
    name: ubox
    file: package://multisupport_models/scenes/ubox.sdf
    default_free_body_pose:
      ubox:
        translation: [0.525, 0.02, 0.751]
randomization:
- model: ubox
  # x, y (m) and yaw (deg) of the box on the table
  in_distribution: {min: [-0.025, -0.08, -20.0], max: [0.025, 0.08, 20.0]}
tags:
- id: 1
  frame: ubox::tag_site
  size: 0.06

# Non-prehensile T-box pushing (paper §IV-B): push the T-shaped box on the table to the fixed
# target outline with both hands; the right hand may rest on the table to reach far.
# Geometry sized to Talos's reach measured in this simulation (left hand at push height:
# x <= ~0.68 m alone, ~0.75 m with the right hand on the table): the box starts nearer than
# the target (pushed away, turned and shifted); its bar's ends and back need the support.
# SEIKO runs with its default weights (no `seiko:` block): the hands then stay within mm of
# their commands, which the millimetre pushing of the end game needs (docs/seiko.md).
task: tbox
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
    name: tbox_target
    file: package://multisupport_models/scenes/tbox_target.sdf
- add_weld:
    parent: table::table
    child: tbox_target::target
    X_PC:
      translation: [-0.22, 0.02, 0.0]
- add_model:
    name: tbox
    file: package://multisupport_models/scenes/tbox.sdf
    default_free_body_pose:
      tbox:
        translation: [0.525, 0.02, 0.751001]  # the control: the box 1 µm higher
randomization:
- model: tbox
  # x, y (m) and yaw (deg) of the box on the table
  in_distribution: {min: [-0.025, -0.08, -20.0], max: [0.025, 0.08, 20.0]}
tags:
- id: 1
  frame: tbox::tag_site
  size: 0.06

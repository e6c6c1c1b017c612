"""SEIKO whole-body retargeting (docs/seiko.md), in parts:

- params.py         SeikoParams, and the state carried from tick to tick (SeikoState, EffectorState)
- kinematics.py     the robot-only plant's indices and limits, and Kinematics (poses, Jacobians, CoM, gravity)
- torque_jacobian.py  d tau / dv by finite differences, a few columns per tick
- contacts.py       the contact phase machine and the wrench cone
- command_filter.py the free hands' command validation and filter
- qp_assembly.py    the tick's QP: costs, constraints, bounds, scaling, solved on MathematicalProgram
- retargeting.py    SeikoRetargetingQP, the pure-Python core: one tick from these parts
- system.py         SeikoRetargeting, the LeafSystem
"""

"""The names of the loop's signals: every port and recorded column that carries an
effector's, a tag's or the ground truth's signal is named here, and every builder,
recorder and reader takes its names from these functions (docs/architecture.md §Signals).

    pose_command("left_hand")      "left_hand.pose_command"      7: x, y, z, qw, qx, qy, qz (world)
    velocity_command("left_hand")  "left_hand.velocity_command"  6: angular, linear (world)
    contact_request("right_hand")  "right_hand.contact_request"  1: an operator's wish (≥ 0.5: on)
    contact_command("right_hand")  "right_hand.contact_command"  1: the switch SEIKO is given
    contact_state("right_hand")    "right_hand.contact_state"    1: SEIKO's support state
    tau("right_hand")              "right_hand.tau"              1: s since the last switch
    wrench_measured("left_foot")   "left_foot.wrench_measured"   6: torque, force (world)
    pose_retargeted("left_hand")   "left_hand.pose_retargeted"   7: SEIKO's retargeted pose
    tag_pose(0), tag_tau(0)        "tag_0.pose", "tag_0.tau"     7, 1: the detector's estimate, age
    truth_pose("box")              "truth.box.pose"              7: simulation's ground truth
"""
from __future__ import annotations

import typing

# The effectors whose signals the loop carries: the robot's side (systems/robot_model.py)
# and the policy's (policies/features.py) both read these.
FEET = ("left_foot", "right_foot")
HANDS = ("left_hand", "right_hand")
SUPPORT_HANDS = ("right_hand",)   # the hands that may switch contact (the left only manipulates)
OPERATOR_HANDS = ("left_hand",)   # shared autonomy: the operator drives these, the policy the rest (paper §IV-C)


def _effector_signal(name: str) -> typing.Callable[[str], str]:
    """The namer of an effector's signal `name`: effector -> "<effector>.<name>"."""
    def signal(effector: str) -> str:
        return f"{effector}.{name}"
    signal.__name__ = signal.__qualname__ = name
    signal.__doc__ = f"'<effector>.{name}'"
    return signal


pose_command = _effector_signal("pose_command")
velocity_command = _effector_signal("velocity_command")
contact_request = _effector_signal("contact_request")
contact_command = _effector_signal("contact_command")
contact_state = _effector_signal("contact_state")
tau = _effector_signal("tau")
wrench_measured = _effector_signal("wrench_measured")
pose_retargeted = _effector_signal("pose_retargeted")


def tag_pose(tag_id: int) -> str:
    return f"tag_{tag_id}.pose"


def tag_tau(tag_id: int) -> str:
    return f"tag_{tag_id}.tau"


def truth_pose(name: str) -> str:
    return f"truth.{name}.pose"

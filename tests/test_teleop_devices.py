"""Every teleop device drives both hands the way its mapping says (systems/meshcat_teleop.py,
gamepad_teleop.py, spacemouse_teleop.py), fed synthetic device readings through its
injectable reader; the velocity integrator turns the twists into pose commands, as in a run
(diagrams/commanders.device_source wires each the same way)."""
import sys
import types
from collections import namedtuple

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from common.errors import UserError
from diagrams.commanders import DEVICES, device_source
from systems.meshcat_teleop import BUTTONS, STEP_M
from systems.gamepad_teleop import GAMEPAD_SPEED
from systems.spacemouse_teleop import SPEED
from systems.velocity_integrator import MAX_LINEAR_SPEED, VelocityCommandIntegrator, vector_to_pose

HANDS = ("left_hand", "right_hand")
START = {"left_hand": [0.3, 0.2, 0.9], "right_hand": [0.3, -0.2, 0.9]}
SpaceMouseState = namedtuple("SpaceMouseState", "t x y z roll pitch yaw buttons")  # pyspacemouse's


class Reading:
    """A synthetic device: `value` is what the reader returns now; the test changes it."""

    def __init__(self, value):
        self.value = value

    def __call__(self):
        return self.value


def pad(axes=(0, 0, 0, 0), pressed=()):
    """A fake Meshcat gamepad state (Meshcat.Gamepad's fields), buttons by index."""
    values = [1.0 if i in pressed else 0.0 for i in range(17)]
    return types.SimpleNamespace(index=0, axes=list(axes), button_values=values)


def mouse(x=0.0, y=0.0, z=0.0, yaw=0.0, button=0):
    return SpaceMouseState(0.0, x, y, z, 0.0, 0.0, yaw, [button, 0])


def drive(device, reader, phases, devices=None):
    """The device (through device_source, as a run wires it) into the integrator; phases of
    (seconds, reading) — with `devices` (Readings, one per device) a reading per device.
    Returns per phase ({hand: pose command (7)}, the contact command)."""
    b = DiagramBuilder()
    integ = b.AddSystem(VelocityCommandIntegrator(
        initial_poses={h: RigidTransform(RollPitchYaw(0, 0, 0), START[h]) for h in HANDS}))
    source = device_source(device, reader)(b, None, integ)
    for h in HANDS:
        b.Connect(source.GetOutputPort(f"{h}.velocity_command"), integ.GetInputPort(f"{h}.velocity_command"))
    b.Connect(source.GetOutputPort("right_hand.contact_request"), integ.GetInputPort("right_hand.contact_request"))
    sim = Simulator(b.Build())
    c = integ.GetMyContextFromRoot(sim.get_mutable_context())
    out, t = [], 0.0
    for seconds, value in phases:
        for r, v in zip(devices or [reader], value if devices else [value]):
            r.value = v
        t = round(t + seconds, 6)
        sim.AdvanceTo(t)
        out.append(({h: integ.GetOutputPort(f"{h}.pose_command").Eval(c).copy() for h in HANDS},
                    integ.GetOutputPort("right_hand.contact_command").Eval(c)[0]))
    return out


def moved(poses, hand):
    return poses[hand][:3] - START[hand]


def test_gamepad_drives_both_hands_at_once():
    w, v = GAMEPAD_SPEED
    (p1, c1), (p2, c2), (p3, c3), (p4, _) = drive("gamepad", Reading(pad()), [
        # left stick pushed ahead, right stick to the left, LB up: both hands move at once
        (0.5, pad(axes=(0, -1, -1, 0), pressed={4})),
        # A pressed and held: the contact request toggles once; RT down moves the right hand down
        (0.3, pad(pressed={0, 7})),
        (0.2, pad()),
        # hold Y: the left stick to the left turns the left hand (yaw +), it does not move it
        (0.5, pad(axes=(-1, 0, 0, 0), pressed={3})),
    ])
    assert np.allclose(moved(p1, "left_hand"), [0.5 * v, 0, 0.5 * v], atol=3e-3)
    assert np.allclose(moved(p1, "right_hand"), [0, 0.5 * v, 0], atol=3e-3)
    assert c1 == 0 and c2 == 1 and c3 == 1
    assert np.allclose(p2["right_hand"][:3] - p1["right_hand"][:3], [0, 0, -0.3 * v], atol=3e-3)
    assert np.allclose(p4["left_hand"][:3], p3["left_hand"][:3], atol=1e-9)
    yaw = RollPitchYaw(vector_to_pose(p4["left_hand"]).rotation()).yaw_angle()
    assert abs(yaw - 0.5 * w) < 0.03
    # no gamepad connected: the hands hold still
    (p5, _), = drive("gamepad", Reading(types.SimpleNamespace(index=None, axes=[], button_values=[])),
                     [(0.2, types.SimpleNamespace(index=None, axes=[], button_values=[]))])
    assert all(np.allclose(moved(p5, h), 0) for h in HANDS)


def test_two_spacemice_drive_one_hand_each():
    w, v = SPEED
    readers = [Reading(mouse()), Reading(mouse())]
    phases = [(0.5, (mouse(x=1.0), mouse(z=-1.0))),            # left ahead, right down
              (0.2, (mouse(), mouse(button=1))),               # right button: contact on
              (0.2, (mouse(yaw=0.02), mouse(button=1)))]       # inside the deadzone: still
    (p1, c1), (p2, c2), (p3, c3) = drive("spacemouse", readers, phases, devices=readers)
    assert np.allclose(moved(p1, "left_hand"), [0.5 * v, 0, 0], atol=3e-3)
    assert np.allclose(moved(p1, "right_hand"), [0, 0, -0.5 * v], atol=3e-3)
    assert c1 == 0 and c2 == 1 and c3 == 1   # held: toggles once
    assert all(np.allclose(p3[h], p2[h], atol=1e-9) for h in HANDS)


def test_keyboard_drives_the_selected_hand():
    clicks = dict.fromkeys(BUTTONS, 0)
    clicks["+x (W)"] = 7     # made before the run: not commands

    def press(label, n=1):
        clicks[label] += n
        return dict(clicks)

    (p1, _), (p2, _), (p3, c3) = drive("keyboard", Reading(dict(clicks)), [
        (0.1, press("+x (W)")),                         # left hand (the first selected) +x
        (0.1, press("Switch hand (H)")),
        (0.1, press("-z (F)") | press("Toggle right-hand contact (Space)")),
    ])
    # one press moves the hand its whole documented step, paid out over the ticks the
    # integrator's speed limit needs (5 mm at 0.3 m/s: 2 ticks)
    step = STEP_M
    assert STEP_M > MAX_LINEAR_SPEED * 0.01        # more than one tick's worth: the case that matters
    assert np.allclose(moved(p1, "left_hand"), [step, 0, 0], atol=1e-9)
    assert np.allclose(moved(p1, "right_hand"), 0)
    assert np.allclose(p3["left_hand"], p2["left_hand"])
    assert np.allclose(moved(p3, "right_hand"), [0, 0, -step], atol=1e-9) and c3 == 1


def test_unknown_device_and_missing_extra_are_clear_errors(monkeypatch):
    with pytest.raises(UserError, match="--device 'joystick': expected one of keyboard, gamepad, spacemouse"):
        device_source("joystick", None)
    assert DEVICES == ("keyboard", "gamepad", "spacemouse")
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)   # import pyspacemouse raises ImportError
    from diagrams.commanders import device_reader

    with pytest.raises(UserError, match=r"optional extra 'spacemouse'.*pip install -e '\.\[spacemouse\]'"):
        device_reader("spacemouse")
    with pytest.raises(UserError, match="1 device readers, expected 2"):
        device_source("spacemouse", [Reading(mouse())])(DiagramBuilder(), None, None)


def test_the_cli_offers_every_device():
    """run.py lists the devices itself (it parses without importing Drake): the same ones."""
    import run

    sim = next(a for a in run.build_parser()._subparsers._group_actions[0].choices["sim"]._actions
               if a.dest == "device")
    assert tuple(sim.choices) == DEVICES and sim.default is None


def test_ten_key_presses_move_the_hand_ten_steps():
    """Auto-repeat delivers many presses at once: each one still moves its whole step."""
    clicks = dict.fromkeys(BUTTONS, 0)
    clicks["+y (A)"] = 10
    ((p1, _),) = drive("keyboard", Reading(dict.fromkeys(BUTTONS, 0)), [(0.3, dict(clicks))])
    assert np.allclose(moved(p1, "left_hand"), [0, 10 * STEP_M, 0], atol=1e-9)

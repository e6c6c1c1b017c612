"""Recorded teleoperation (`run.py sim --mode teleop --record DIR`, apps/teleop_record.py):
a session driven by a synthetic gamepad and scripted episode buttons, headless (the device
and the buttons come through run_sim's injected readers, no Meshcat), on the real reach loop.

Session A saves 2 episodes, then the run ends with a third one open; session B discards one
and is interrupted (Ctrl-C) in another. The dataset reader reads back the 2 episodes with
the columns collect writes for reach, and neither the open, the discarded nor the
interrupted episode changes a byte of the dataset.
"""
import hashlib
import json
import os
import shutil
import types

import numpy as np
import pytest

from apps.collect import extra_features, demonstration_loop
from apps.sim import run_sim
from apps.teleop_record import demonstration_columns
from common.errors import UserError
from diagrams.scenario import load_scenario
from policies.dataset import DatasetReader, DatasetWriter
from systems.episode_control import EVENTS
from systems.gamepad_teleop import GAMEPAD_SPEED

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TICKS = 30          # an episode: 30 ticks of 10 ms (0.3 simulated seconds)


class ScriptedPresses:
    """Synthetic episode buttons: `script` is a list of (reads, action); after that many more
    reads the action happens — an event name presses its button, "ctrl-c" raises
    KeyboardInterrupt, a callable is called. EpisodeControl reads once when it is built (a
    scene's baseline) and once per 10 ms tick, so (2, "start") presses at a scene's first tick."""

    def __init__(self, script):
        self.script, self.reads = list(script), 0
        self.presses = dict.fromkeys(EVENTS, 0)

    def __call__(self):
        self.reads += 1
        if self.script and self.reads >= self.script[0][0]:
            _, action = self.script.pop(0)
            self.reads = 0
            if action == "ctrl-c":
                raise KeyboardInterrupt
            if callable(action):
                action()
            else:
                self.presses[action] += 1
        return dict(self.presses)


def gamepad():
    """A fake Meshcat gamepad: left stick pushed ahead, right stick to the left."""
    return types.SimpleNamespace(index=0, axes=[0.0, -1.0, -1.0, 0.0], button_values=[0.0] * 17)


def digest(root) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode() + p.read_bytes())
    return h.hexdigest()


def session(out, script, *, duration=None, seed=0):
    return run_sim(task="reach", mode="teleop", record=str(out), device="gamepad", meshcat=None,
                   live=False, duration=duration, seed=seed,
                   readers={"device": gamepad, "episode": ScriptedPresses(script)})


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Session A: two saved episodes, then a third scene whose episode is open at the end."""
    out = tmp_path_factory.mktemp("teleop") / "reach"
    after_two = {}
    script = [(2, "start"), (TICKS, "end"),          # scene 0: episode 0
              (2, "start"), (TICKS, "end"),          # scene 1: episode 1
              (1, lambda: after_two.setdefault("digest", digest(out))),   # scene 2 is built
              (1, "start")]                          # ... and its episode is open at the end
    figures = session(out, script, duration=0.8)
    return out, figures, after_two["digest"]


def test_two_recorded_episodes_read_back_with_collects_columns(recorded):
    out, figures, _ = recorded
    assert figures["episodes_saved"] == 2 and figures["dataset_episodes"] == 2
    ds = DatasetReader(out)
    assert ds.task_name == "reach" and ds.num_episodes == 2
    # collect's columns for reach: its own schema function on its demonstration loop's signals
    scenario = load_scenario(task="reach")
    loop = demonstration_loop(scenario, 0)
    zeros = {n: np.zeros((1, k)) for n, k in loop.recorder.sizes().items()}
    collect = DatasetWriter(out / "unused", task_name="reach", tag_ids=[0],
                            extra_features=extra_features(zeros, [0]))
    assert ds.features == collect.features
    seeds = {ds.episode_meta(i)["seed"] for i in range(2)}
    assert len(seeds) == 2  # two scenes
    _, v = GAMEPAD_SPEED
    for i in range(2):
        ep = ds.episode(i)
        assert set(ep) == set(collect.features)
        assert ep["frame_index"][0] == 0 and ep["timestamp"][0] == 0
        assert TICKS - 1 <= len(ep["timestamp"]) <= TICKS + 2
        assert np.allclose(np.diff(ep["timestamp"]), 0.01, atol=1e-5)
        # the hands went the sticks' way: the left ahead (+x), the right to the left (+y)
        left = ep["left_hand.pose_command"][-1, :3] - ep["left_hand.pose_command"][0, :3]
        right = ep["right_hand.pose_command"][-1, :3] - ep["right_hand.pose_command"][0, :3]
        dist = v * (len(ep["timestamp"]) - 1) * 0.01
        assert np.allclose(left, [dist, 0, 0], atol=0.01 * v + 1e-6), left
        assert np.allclose(right, [0, dist, 0], atol=0.01 * v + 1e-6), right
    # a dataset collect started would take these episodes: the same schema opens it
    DatasetWriter(out, task_name="reach", tag_ids=[0], extra_features=extra_features(zeros, [0]))


def test_open_discarded_and_interrupted_episodes_leave_the_dataset_as_it_was(recorded):
    out, figures, after_two = recorded
    assert figures["episodes_discarded"] == 1       # open when session A's time ran out
    assert digest(out) == after_two
    # session B: one episode discarded, the next interrupted by Ctrl-C while it is open
    script = [(2, "start"), (20, "discard"), (2, "start"), (20, "ctrl-c")]
    b = session(out, script, seed=0)
    assert b["episodes_saved"] == 0 and b["episodes_discarded"] == 2 and b["dataset_episodes"] == 2
    assert digest(out) == after_two
    assert DatasetReader(out).num_episodes == 2


def test_a_dataset_of_another_schema_is_refused_before_driving(recorded, tmp_path):
    """A reach dataset whose columns differ (here one more feature) is refused with the
    schema's error before the operator's first tick, and left as it was."""
    out, _, _ = recorded
    other = tmp_path / "other"
    shutil.copytree(out, other)
    info = json.loads((other / "meta/info.json").read_text())
    info["features"]["bogus"] = {"dtype": "float32", "shape": [1], "names": None}
    (other / "meta/info.json").write_text(json.dumps(info))
    before = digest(other)
    presses = ScriptedPresses([(2, "start")])
    with pytest.raises(UserError, match="different task or schema.*bogus"):
        run_sim(task="reach", mode="teleop", record=str(other), device="gamepad", meshcat=None,
                live=False, duration=0.5, readers={"device": gamepad, "episode": presses})
    assert presses.presses["start"] == 0            # refused before its first tick
    assert digest(other) == before


def test_shared_mode_records_collects_columns_only():
    """In shared mode the policy's own signals (γ, inference time) are not episode columns."""
    loop = types.SimpleNamespace(
        commands=types.SimpleNamespace(record=dict.fromkeys(
            ["right_hand.gamma", "policy.inference_ms", "left_hand.velocity_command",
             "right_hand.velocity_command", "right_hand.contact_request"])),
        recorder=types.SimpleNamespace(names=["left_hand.pose_command", "right_hand.gamma",
                                              "policy.inference_ms", "left_hand.velocity_command",
                                              "right_hand.velocity_command", "right_hand.contact_request"]))
    assert demonstration_columns(loop) == ["left_hand.pose_command", "left_hand.velocity_command",
                                           "right_hand.velocity_command", "right_hand.contact_request"]


@pytest.mark.parametrize("kwargs,words", [
    (dict(mode="stand", record="x"), "--record: used by --mode teleop and shared only"),
    (dict(mode="auto", device="gamepad"), "--device: used by --mode teleop and shared only"),
    (dict(mode="teleop", device="joystick"), "--device 'joystick': expected one of"),
    (dict(mode="teleop", record="x", record_html="y.html"), "--record-html: not with --record"),
])
def test_bad_operator_options_are_clear_errors(kwargs, words):
    with pytest.raises(UserError, match=words):
        run_sim(task="reach", meshcat=None, live=False, **kwargs)


def test_episode_control_turns_presses_into_events():
    """Start opens an episode, end or discard closes it, quit wins; a press that does not
    apply (end with no episode open, start with one open) is no event."""
    from pydrake.systems.analysis import Simulator

    from systems.episode_control import EpisodeControl

    presses = ScriptedPresses([(2, "end"), (3, "start"), (3, "start"), (3, "discard"), (3, "quit")])
    control = EpisodeControl(presses)
    sim = Simulator(control)
    c = sim.get_mutable_context()
    out = lambda name: control.GetOutputPort(f"episode.{name}").Eval(c)[0]
    seen = []
    for k in range(1, 16):
        sim.AdvanceTo(k * 0.01 - 1e-9)
        seen.append((int(out("events")), EVENTS[int(out("last_event"))] if out("last_event") >= 0 else None,
                     int(out("recording"))))
    events = sorted({(n, e) for n, e, _ in seen if n})
    assert events == [(1, "start"), (2, "discard"), (3, "quit")]
    assert abs(out("start_time") - 0.03) < 1e-9 and seen[-1][2] == 0   # the 2nd start was no event


def test_cli_refuses_bad_operator_options():
    import subprocess
    import sys

    def error(*args):
        p = subprocess.run([sys.executable, "run.py", "sim", "--task", "reach", *args], cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
        lines = [l for l in p.stderr.splitlines() if l.startswith("error:")]
        assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
        return lines[0]

    assert "--device: used by --mode teleop and shared only" in error("--device", "gamepad", "--no-meshcat")
    try:
        import pyspacemouse  # noqa: F401
    except ImportError:   # without the optional extra, its name and how to install it
        assert "optional extra 'spacemouse'" in error("--mode", "teleop", "--device", "spacemouse",
                                                      "--no-meshcat")


def test_record_camera_stores_the_episodes_video(tmp_path):
    """`--record-camera` on a recording session: the saved episode carries the head camera's
    video, one decoded frame per dataset frame at the camera's size, starting with the image
    that was latest when the episode started."""
    pytest.importorskip("av")
    from policies.dataset.video import decode

    out = tmp_path / "reach"
    figures = run_sim(task="reach", mode="teleop", record=str(out), device="gamepad", meshcat=None,
                      live=False, duration=0.5, record_camera=True,
                      readers={"device": gamepad, "episode": ScriptedPresses([(12, "start"), (TICKS, "end")])})
    assert figures["episodes_saved"] == 1
    ds = DatasetReader(out)
    assert ds.video_keys == ["observation.images.head"]
    times, images = decode(ds.video_file(0, "observation.images.head"))
    stamps = ds.episode(0)["timestamp"]
    assert len(images) == len(stamps)
    assert np.allclose(np.asarray(times, float), stamps, atol=1e-3)   # frame i at the row's time
    assert np.shape(images[0]) == (480, 640, 3)
    assert np.ptp(np.asarray(images[0])) > 0      # a rendered scene, not a blank frame


def test_record_camera_needs_record():
    with pytest.raises(UserError, match="--record-camera: used with --record only"):
        run_sim(task="reach", mode="teleop", meshcat=None, live=False, duration=0.1, record_camera=True,
                readers={"device": gamepad})

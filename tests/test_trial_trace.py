"""tools/trial_trace.py: the printed lines of a trial's recorded signals."""
import importlib.util
from pathlib import Path

import numpy as np

spec = importlib.util.spec_from_file_location("trial_trace", Path(__file__).parents[1] / "tools" / "trial_trace.py")
trial_trace = importlib.util.module_from_spec(spec)
spec.loader.exec_module(trial_trace)


def _pose(x, y, z, yaw=0.0):
    return np.array([x, y, z, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def test_trace_reads_the_box_the_hands_the_contact_and_the_tag():
    t = np.arange(0.0, 4.0 + 1e-9, 0.01)
    n = len(t)
    target = _pose(0.58, 0.02, 0.75)
    box = np.repeat(_pose(0.50, 0.02, 0.75, np.radians(10.0))[None], n, 0)
    box[t >= 2.0] = target                                 # on target from 2 s on
    frames = {"timestamp": t, "truth.box.pose": box, "truth.target.pose": np.repeat(target[None], n, 0),
              "left_hand.pose_command": np.repeat(_pose(0.3, 0.2, 0.8)[None], n, 0),
              "truth.left_hand.pose": np.repeat(_pose(0.31, 0.2, 0.81)[None], n, 0),
              "right_hand.pose_command": np.repeat(_pose(0.4, -0.2, 0.8)[None], n, 0),
              "truth.right_hand.pose": np.repeat(_pose(0.4, -0.21, 0.8)[None], n, 0),
              "right_hand.contact_command": (t >= 3.0).astype(float)[:, None],
              "right_hand.contact_state": (t >= 3.5).astype(float)[:, None],
              "tag_1.tau": np.minimum(t, 20.0)[:, None]}
    lines = trial_trace.trace_lines("tbox", frames, every=1.0)
    assert lines[0] == "target: x 0.580 y 0.020 yaw 0.0°"
    assert len(lines) == 1 + 5                             # 0, 1, 2, 3, 4 s
    assert "box 0.500 0.020   10.0°" in lines[1] and "best 0.000" not in lines[1]
    assert "best 0.000" in lines[3] and "best 0.000" in lines[5]   # the best so far stays
    assert "L cmd 0.30 0.20 0.80 true 0.31 0.20 0.81" in lines[1]
    assert "contact 0/0" in lines[3] and "contact 1/0" in lines[4] and "contact 1/1" in lines[5]
    assert lines[5].endswith("tag_1 τ 4.0")

"""Paired A/B of the policy trial's 100 Hz stitching, in one process (session 16).

Two closed loops of the same reach trial (shipped reach_flow, the same seed) are advanced
segment by segment, one with the session's code ("after") and one with the stitching as it
was ("before": the vectorised `blend` and full deep copies of the stitcher's and the policy
runner's abstract state), alternating which goes first. Both loops simulate the same thing,
so the per-segment wall times pair up. Prints the CPU s per simulated s of each, per round.

    python results/performance/2026-12-21_stitcher_ab.py [SEGMENTS]
"""
import copy
import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from diagrams import evaluate as E
from policies import stitching as S
from systems.replace_only import ReplaceOnlyDict


def old_blend(old, new, t, *, t_switch, duration=0.5):  # the code before session 16
    s = 1.0 if old is None else float(np.clip((t - t_switch) / duration, 0.0, 1.0))
    out = {}
    for key in new:
        if key == "time":
            continue
        if key.endswith(".pose_command"):
            b = S.sample_pose(new["time"], new[key], t)[0]
            if s < 1.0:
                a = S.sample_pose(old["time"], old[key], t)[0]
                b = np.r_[(1 - s) * a[:3] + s * b[:3], S._quat_slerp(a[3:], b[3:], np.array([[s]]))[0]]
            out[key] = b
        else:
            b = float(S.sample_scalar(new["time"], new[key], t)[0])
            if s < 1.0:
                b = (1 - s) * float(S.sample_scalar(old["time"], old[key], t)[0]) + s * b
            out[key] = b
    return out


NEW_BLEND, NEW_COPY = S.blend, ReplaceOnlyDict.__deepcopy__


def old_copy(self, memo):
    return ReplaceOnlyDict(copy.deepcopy(dict(self), memo))


def use(before: bool):
    S.blend = old_blend if before else NEW_BLEND
    ReplaceOnlyDict.__deepcopy__ = old_copy if before else NEW_COPY


def main(segments: int = 8, seg_s: float = 1.5):
    sims = {}
    for name in ("before", "after"):
        loop = E.trial_loop(task="reach", policy="models/policies/reach_flow", sampler=None,
                            distribution="in", seed=501, horizon=segments * seg_s + 1)
        sims[name] = Simulator(loop.diagram)
        sims[name].Initialize()
    wall = {"before": [], "after": []}
    for k in range(segments):
        order = ("before", "after") if k % 2 == 0 else ("after", "before")
        for name in order:
            use(name == "before")
            t0 = time.process_time()  # CPU s: the VM's steal time is not the code's
            sims[name].AdvanceTo((k + 1) * seg_s)
            wall[name].append((time.process_time() - t0) / seg_s)
        print(f"segment {k}: before {wall['before'][-1]:.3f}  after {wall['after'][-1]:.3f} CPU s/s", flush=True)
    b, a = np.array(wall["before"]), np.array(wall["after"])
    print(f"total: before {b.mean():.3f}  after {a.mean():.3f} CPU s/s; after/before {a.sum() / b.sum():.3f}; "
          f"after faster in {int((a < b).sum())} of {segments} segments")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 8)

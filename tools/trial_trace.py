"""Rerun one evaluation trial and print what happened in it, every few seconds.

    python tools/trial_trace.py --task tbox --policy results/tbox_1epoch/checkpoints/flow --seed 10001 \
        --duration 90 [--sampler flow:20] [--every 2] [--save frames.npz]

The trial is the one `run.py eval` records for that seed (apps/evaluate.trial_loop: the
same scene, the same policy noise), cut at --duration. Each line: the time; for the push
tasks the box's true planar pose and the best overlap distance so far; each hand's commanded
and true position; the right hand's contact command and state; each tag's τ (seconds
unseen). The last line is the record `eval` would write for the trial cut there (for the
push tasks: the final error and miss, whose pushes moved the box), with the policy's largest
contact output γ. This is how a trial's failure is read (results/tbox_1epoch/NOTES.md).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from apps.evaluate import trial_loop  # noqa: E402
from systems.push_model import best_overlap_distance  # noqa: E402
from diagrams.tasks import get_task  # noqa: E402
from systems.poses import vector_to_pose  # noqa: E402


def _yaw_deg(pose7) -> float:
    return float(np.degrees(vector_to_pose(pose7).rotation().ToRollPitchYaw().yaw_angle()))


def trace_lines(task: str, frames: dict, every: float) -> list[str]:
    t = np.ravel(frames["timestamp"])
    push = "truth.box.pose" in frames
    if push:
        best = best_overlap_distance(task, frames["truth.box.pose"], frames["truth.target.pose"][0])
        target = frames["truth.target.pose"][0]
        lines = [f"target: x {target[0]:.3f} y {target[1]:.3f} yaw {_yaw_deg(target):.1f}°"]
    else:
        lines = []
    tags = sorted(k for k in frames if k.startswith("tag_") and k.endswith(".tau"))
    for k in np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, every)):
        cols = [f"{t[k]:6.1f} s"]
        if push:
            b = frames["truth.box.pose"][k]
            cols.append(f"box {b[0]:.3f} {b[1]:.3f} {_yaw_deg(b):6.1f}° best {best[k]:.3f}")
        for hand in ("left_hand", "right_hand"):
            c, r = frames[f"{hand}.pose_command"][k], frames[f"truth.{hand}.pose"][k]
            cols.append(f"{hand[0].upper()} cmd {c[0]:.2f} {c[1]:.2f} {c[2]:.2f} true {r[0]:.2f} {r[1]:.2f} {r[2]:.2f}")
        cols.append(f"contact {frames['right_hand.contact_command'][k][0]:.0f}/{frames['right_hand.contact_state'][k][0]:.0f}")
        cols += [f"{name[:-4]} τ {frames[name][k][0]:.1f}" for name in tags]
        lines.append(" | ".join(cols))
    return lines


def main(argv=None) -> int:
    from pydrake.systems.analysis import Simulator

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True)
    p.add_argument("--policy", required=True, metavar="CKPT")
    p.add_argument("--sampler", default=None)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--mode", default="auto", choices=("auto", "shared"))
    p.add_argument("--distribution", default="in", choices=("in", "out"))
    p.add_argument("--duration", type=float, default=None, help="simulated s (default: the trial's horizon)")
    p.add_argument("--latency-ms", type=float, default=None,
                   help="as eval --latency-ms (default: the paper's for the sampler)")
    p.add_argument("--every", type=float, default=2.0, help="s between two printed lines")
    p.add_argument("--save", default=None, metavar="NPZ", help="also write every recorded signal")
    a = p.parse_args(argv)
    horizon = get_task(a.task).trial_horizon_s if a.duration is None else a.duration
    loop = trial_loop(task=a.task, policy=a.policy, sampler=a.sampler, distribution=a.distribution,
                      seed=a.seed, mode=a.mode, horizon=horizon,
                      latency_s=None if a.latency_ms is None else a.latency_ms / 1e3)
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(horizon)
    frames = loop.recorder.frames(simulator.get_context())
    if a.save:
        np.savez_compressed(a.save, **frames)
    print("\n".join(trace_lines(a.task, frames, a.every)))
    # the record `eval` would write for this trial cut at --duration, the 1 Hz traces left out
    record = {k: v for k, v in get_task(a.task).record(frames).items() if not k.endswith("_trace")}
    if "right_hand.gamma" in frames:
        record["gamma_max"] = round(float(np.max(frames["right_hand.gamma"])), 4)
    print("record:", json.dumps(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())

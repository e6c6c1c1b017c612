#!/usr/bin/env python3
"""The loop benchmark on an older tree and on this one, one after the other, same harness.

    git worktree add /tmp/before <commit>
    python tools/loop_before_after.py --before /tmp/before [--duration 20] [--task reach]

Speed work ends with the same figures measured before and after in one run
(docs/performance.md). A tree from before `bench loop` existed has no part timers: the
older systems are wrapped here with the same ones (common/timing.py): the camera's time
is the detector's image evaluation (which renders the RgbdSensor's frame), the detection
time `detect_tags`, SEIKO's the cores' `step`. Prints one JSON object {before, after}.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_WRAP_OLD = r'''
import os, sys, json, types
sys.path.insert(0, {before!r})
spec = __import__("importlib.util").util.spec_from_file_location("timing", {timing!r})
timing = __import__("importlib.util").util.module_from_spec(spec); spec.loader.exec_module(timing)
import common
sys.modules["common.timing"] = timing
common.timing = timing
import systems.tag_detector as td, systems.seiko_controller as sc

def wrap(owner, name, part):
    inner = getattr(owner, name)
    def timed(*a, **k):
        with timing.timed(part):
            return inner(*a, **k)
    setattr(owner, name, timed)

if not hasattr(td, "tag_poses_from_corners"):  # a tree without the systems' own timers
    wrap(td.TagDetector, "_image", "camera_render")
    wrap(td, "detect_tags", "tag_detection")
    import systems.seiko_retargeting as sr  # such a tree predates systems/seiko/
    wrap(sr.SeikoRetargetingQP, "step", "seiko_retargeting")
    wrap(sc.SeikoControllerCore, "step", "seiko_controller")
src = open({bench!r}).read().replace("from common import timing", "").replace("from __future__ import annotations", "")
if not os.path.isdir(os.path.join({before!r}, "apps")):  # a tree from before apps/ holds the runners in diagrams/
    src = src.replace("from apps.collect import", "from diagrams.collect import")
exec(compile(src, {bench!r}, "exec"))
print(json.dumps(bench_loop(task={task!r}, duration={duration!r})))
'''


def _last_json(result: subprocess.CompletedProcess):
    if result.returncode != 0:
        return {"error": result.stderr[-2000:]}
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", required=True, help="a checkout of the older commit")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--task", default="reach")
    a = parser.parse_args()
    code = _WRAP_OLD.format(before=os.path.abspath(a.before), timing=os.path.join(ROOT, "common", "timing.py"),
                            bench=os.path.join(ROOT, "apps", "bench_loop.py"), task=a.task,
                            duration=a.duration)
    before = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=a.before)
    after = subprocess.run([sys.executable, "run.py", "bench", "loop", "--task", a.task, "--duration",
                            str(a.duration), "--json"], capture_output=True, text=True, cwd=ROOT)
    print(json.dumps({"before": _last_json(before), "after": _last_json(after)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

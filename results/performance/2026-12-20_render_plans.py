"""Which way each colour frame of `bench loop` is rendered, and what it costs (CPU ms).

    python results/performance/2026-12-20_render_plans.py TASK DURATION [direct]

`direct` turns the aimed windows off (every box grown to the image centre, as before
2026-12-20) in the same code. Prints bench loop's JSON, then per kind of frame (its windows:
full, direct, aimed, or several joined by +): the count, the median pixels rendered, the
median CPU ms of the frame's colour and the total. Results beside this file.
"""
import collections
import os
import runpy
import sys
import time

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
sys.path.insert(0, ROOT)
import systems.roi_rgbd_camera as rc  # noqa: E402

task, duration = sys.argv[1], sys.argv[2]
direct_only = len(sys.argv) > 3 and sys.argv[3] == "direct"
log = []
calc_color = rc.RoiRgbdCamera._calc_color


def timed_color(self, context, output):
    if direct_only:
        self._aim = False
    t = time.process_time()
    calc_color(self, context, output)
    ms = (time.process_time() - t) * 1e3
    plans = self.plan(context)
    plans = plans if isinstance(plans, tuple) else (plans,)  # one window a frame before per-tag boxes
    kinds = []
    px = 0
    for p in plans:
        px += p.region[2] * p.region[3] if p.aimed is None else p.aimed.info.width() * p.aimed.info.height()
        kinds.append("aimed" if p.aimed is not None else ("full" if p.region == (0, 0, 640, 480) else "direct"))
    log.append(("+".join(sorted(kinds)), px, ms))


rc.RoiRgbdCamera._calc_color = timed_color
sys.argv = ["run.py", "bench", "loop", "--task", task, "--duration", duration, "--json"]
try:
    runpy.run_path(os.path.join(ROOT, "run.py"), run_name="__main__")
except SystemExit:
    pass
kinds = collections.defaultdict(list)
for kind, px, ms in log:
    kinds[kind].append((px, ms))
for kind, rows in sorted(kinds.items()):
    a = np.array(rows)
    print(f"{kind}: {len(a)} colour frames, median {np.median(a[:, 0]):.0f} px, "
          f"median {np.median(a[:, 1]):.2f} CPU ms, total {a[:, 1].sum() / 1e3:.2f} CPU s")

"""Paired, on every tracking box of `bench loop`: the aruco detector the tag detector's plan chose
(one threshold window from the tag's expected size, or aruco's three for a small tag) and
aruco's default three windows, on the same crop, in alternating order (the second call on a
crop runs on warm caches): CPU ms of each, the tags each found, their corners' difference.

    python results/performance/2026-12-21_threshold_windows_paired.py TASK DURATION

Output of the session's runs beside this file (…_paired.txt)."""
import os, runpy, sys, time, collections
import numpy as np
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
sys.path.insert(0, ROOT)
import systems.tag_detector as td
stats = collections.defaultdict(list)
base = td.make_aruco_detector()
orig = td.find_tag_corners
def g(rgb, info, ids, detector=None, roi=None):
    if roi is None or roi[2] * roi[3] >= info.width() * info.height():
        return orig(rgb, info, ids, detector, roi)
    order = [("c", detector), ("d", base)]
    if len(stats["chosen_ms"]) % 2: order.reverse()
    out = {}
    for name, d in order:
        t = time.process_time(); out[name] = (orig(rgb, info, ids, d, roi), (time.process_time() - t) * 1e3)
    (r, ms), (r0, ms0) = out["c"], out["d"]
    stats["chosen_ms"].append(ms); stats["default_ms"].append(ms0)
    stats["found_chosen"].append(len(r)); stats["found_default"].append(len(r0))
    stats["disagree"].append(set(r) != set(r0))
    for k in set(r) & set(r0):
        stats["corner_diff_px"].append(np.abs(r[k] - r0[k]).max())
    return r
td.find_tag_corners = g
sys.argv = ["run.py", "bench", "loop", "--task", sys.argv[1], "--duration", sys.argv[2], "--json"]
try: runpy.run_path(os.path.join(ROOT, "run.py"), run_name="__main__")
except SystemExit: pass
for k, v in stats.items():
    v = np.array(v, float)
    print(f"{k}: n={len(v)} median {np.median(v):.3f} mean {v.mean():.3f} max {v.max():.3f} sum {v.sum():.2f}")

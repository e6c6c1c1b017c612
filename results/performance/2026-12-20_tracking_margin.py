"""The tracking box's margin and the render window's size quantum: what the detector needs,
and what the camera renders. Three probes, each running the code of this commit with
systems/tag_detector.py's ROI_MARGIN and systems/roi_rgbd_camera.py's RENDER_SIZE_QUANTUM_PX
set for the run (so the before and after of session 15, 0.25 / 32 and 0.10 / 16, run on the
same code):

    python results/performance/2026-12-20_tracking_margin.py shift TASK SECONDS
        the scripted loop of `bench loop`: for every frame that detects a tag seen in the frame
        before, how far the box predicted from the last pose (through the current camera
        estimate) lies from the box of the pose then seen, as a fraction of the tag's size;
    python results/performance/2026-12-20_tracking_margin.py pixels MARGIN QUANTUM TASK SECONDS
        per kind of colour render window (full frame, direct, aimed): the count and the mean
        pixels, and how often the window's size changed (the engine reallocates then);
    python results/performance/2026-12-20_tracking_margin.py sweep MARGIN QUANTUM PLACEMENTS
        `bench camera`'s sweep (accuracy, detect rate, ms per frame) at that margin and quantum;
    python results/performance/2026-12-20_tracking_margin.py paired PLACEMENTS
        `bench camera`'s placements, each seen by both variants in turn (0.25 / 32, then
        0.10 / 16), so that the machine's drift reaches both alike: per variant the median
        tracking frame (render + detection, wall and CPU ms) and how many
        placements it detected;
    python results/performance/2026-12-20_tracking_margin.py loop TASK SECONDS ROUNDS
        `bench loop` of TASK for SECONDS, ROUNDS times per variant, the variants alternating
        in one process: per variant the median camera_render, tag_detection and real-time
        factor, and the median of the rounds' after/before ratios of camera_render.
"""
import json
import os
import sys

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
sys.path.insert(0, ROOT)
import systems.roi_rgbd_camera as rc  # noqa: E402
import systems.tag_detector as td  # noqa: E402
from systems.poses import vector_to_pose  # noqa: E402


def set_variant(margin: float, quantum: int) -> None:
    td.ROI_MARGIN = margin
    rc.RENDER_SIZE_QUANTUM_PX = quantum
    window = rc.render_window.__wrapped__ if hasattr(rc.render_window, "__wrapped__") else rc.render_window

    def render_window(roi, info, quantum=quantum):
        return window(roi, info, quantum)
    render_window.__wrapped__ = window
    rc.render_window = render_window


def shift(task: str, seconds: float) -> dict:
    errs = []
    update = td.TagDetector._update

    def probe(self, context, discrete_state):
        x0 = np.array(context.get_discrete_state(self._state_index).value())
        X_CW = self._camera_pose(context).inverse()
        update(self, context, discrete_state)
        x1 = np.array(discrete_state.get_vector(self._state_index).value())
        t = context.get_time()
        for k, tag_id in enumerate(self._ids):
            s = k * td._STATE_PER_TAG
            seen_before = x0[s + td.POSE_SIZE + 1] > 0.5 and t - x0[s + td.POSE_SIZE] < 1.5 * self.period
            if seen_before and x1[s + td.POSE_SIZE] == t:
                b0 = td.projected_box(X_CW @ vector_to_pose(x0[s:s + 7]), self._sizes[tag_id], self._K)
                b1 = td.projected_box(X_CW @ vector_to_pose(x1[s:s + 7]), self._sizes[tag_id], self._K)
                if b0 and b1:
                    size = np.array([b0[2] - b0[0], b0[3] - b0[1]] * 2)
                    errs.append(float(np.max(np.abs(np.subtract(b1, b0)) / size)))
    td.TagDetector._update = probe
    from diagrams.bench_loop import bench_loop
    bench_loop(task=task, duration=seconds)
    e = np.array(errs)
    return {"task": task, "seconds": seconds, "consecutive_detections": len(e),
            "shift_over_size_median": round(float(np.median(e)), 4),
            "shift_over_size_p99": round(float(np.percentile(e, 99)), 4),
            "shift_over_size_max": round(float(e.max()), 4)}


def pixels(margin: float, quantum: int, task: str, seconds: float) -> dict:
    set_variant(margin, quantum)
    count, px, state = {}, {}, {"changes": 0, "last": None}
    calc_color = rc.RoiRgbdCamera._calc_color

    def probe(self, context, output):
        for plan in self.plan(context):
            w, h = (plan.aimed.info.width(), plan.aimed.info.height()) if plan.aimed is not None else plan.region[2:]
            kind = "full" if (w, h) == (640, 480) else ("aimed" if plan.aimed is not None else "direct")
            count[kind] = count.get(kind, 0) + 1
            px[kind] = px.get(kind, 0) + w * h
            state["changes"] += (w, h) != state["last"]
            state["last"] = (w, h)
        return calc_color(self, context, output)
    rc.RoiRgbdCamera._calc_color = probe
    from diagrams.bench_loop import bench_loop
    figs = bench_loop(task=task, duration=seconds)
    return {"task": task, "margin": margin, "quantum": quantum,
            "windows": {k: {"renders": n, "mean_px": px[k] // n} for k, n in count.items()},
            "size_changes": state["changes"], "camera_render": figs["camera_render"],
            "real_time_factor": figs["real_time_factor"]}


def sweep(margin: float, quantum: int, placements: int) -> dict:
    set_variant(margin, quantum)
    from diagrams import bench_camera
    r = bench_camera.sweep(placements, progress=False)
    keys = ("detect_rate", "pos_err_m_median", "pos_err_m_p90", "rot_err_deg_median", "rot_err_deg_p90",
            "ms_per_frame", "render_ms", "detect_ms", "cpu_ms_per_frame", "load_average_1min")
    return {"margin": margin, "quantum": quantum, "placements": placements, **{k: r[k] for k in keys}}


def paired(placements: int) -> dict:
    import time

    from diagrams import bench_camera as bc
    rig = bc._sweep_rig(bc.bench_scenario())
    rng = np.random.default_rng(0)
    rig.depth_port.Eval(rig.sc), rig.rgb_port.Eval(rig.sc)  # the renderer's first frame
    variants = {"0.25/32": (0.25, 32), "0.10/16": (0.10, 16)}
    out = {k: {"frame_ms": [], "cpu_ms": [], "detected": 0} for k in variants}
    frames = k = 0
    while k < placements:
        X_CT = bc._sample_placement(rng, rig.K, rig.info.width(), rig.info.height(), rig.X_WC)
        seen = {}
        for name, v in variants.items():
            set_variant(*v)
            t_search, t_render, t_detect, t_cpu, rgb, depth = bc._see_placement(rig, X_CT, frames)
            frames += 2
            seen[name] = (t_render + t_detect, t_cpu, rig.tau_port.Eval(rig.dc)[0] == 0.0, depth)
        if bc._occluded(rig, X_CT, seen["0.25/32"][3]):
            continue
        k += 1
        for name, (t, c, det, _) in seen.items():
            out[name]["frame_ms"].append(1e3 * t)
            out[name]["cpu_ms"].append(1e3 * c)
            out[name]["detected"] += int(det)
    return {name: {"placements": placements, "detected": o["detected"],
                   "ms_per_frame_median": round(float(np.median(o["frame_ms"])), 2),
                   "cpu_ms_per_frame_median": round(float(np.median(o["cpu_ms"])), 2)}
            for name, o in out.items()}


def loop(task: str, seconds: float, rounds: int) -> dict:
    from diagrams.bench_loop import bench_loop
    variants = {"0.25/32": (0.25, 32), "0.10/16": (0.10, 16)}
    runs = {k: [] for k in variants}
    for _ in range(rounds):
        for name, v in variants.items():
            set_variant(*v)
            runs[name].append(bench_loop(task=task, duration=seconds))
    out = {name: {k: round(float(np.median([f[k] for f in fs])), 4)
                  for k in ("camera_render", "tag_detection", "real_time_factor", "cpu_s_per_sim_s")}
           for name, fs in runs.items()}
    ratios = [b["camera_render"] / a["camera_render"] for a, b in zip(runs["0.25/32"], runs["0.10/16"])]
    return {"task": task, "seconds": seconds, "rounds": rounds, **out,
            "camera_render_ratio_median": round(float(np.median(ratios)), 3)}


if __name__ == "__main__":
    cmd, args = sys.argv[1], sys.argv[2:]
    if cmd == "shift":
        out = shift(args[0], float(args[1]))
    elif cmd == "pixels":
        out = pixels(float(args[0]), int(args[1]), args[2], float(args[3]))
    elif cmd == "loop":
        out = loop(args[0], float(args[1]), int(args[2]))
    elif cmd == "paired":
        out = paired(int(args[0]))
    elif cmd == "sweep":
        out = sweep(float(args[0]), int(args[1]), int(args[2]))
    else:
        raise SystemExit(__doc__)
    print(json.dumps(out))

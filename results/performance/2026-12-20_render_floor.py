"""The head camera's render floor: what a pass costs when nothing is in view.

    python results/performance/2026-12-20_render_floor.py [RENDERS]

Builds the reach demonstration loop (seed 1), simulates 1 s, and renders the detector's
tracking window through the scene's RenderEngineVtk RENDERS times (default 300) in each of
four ways, colour and depth: the window as the loop renders it (the tag, the platform, maybe
the hand), the same window with the camera turned 120° up (only the background: every
geometry outside the view), a 32 × 32 px window turned up, and the whole 640×480 frame. Prints the median CPU ms per render
(`time.process_time`, which counts the renderer's threads too). The difference between the
first two is what the scene's geometry costs; the third is the engine's fixed cost per pass.
"""
import os
import sys
import time

import numpy as np
from pydrake.geometry import ColorRenderCamera, DepthRenderCamera, RenderCameraCore
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
from diagrams.collect import demonstration_loop, episode_seed  # noqa: E402
from diagrams.scenario import load_scenario  # noqa: E402
from systems.pinhole import render_info  # noqa: E402
from systems.roi_rgbd_camera import RoiRgbdCamera, window_info  # noqa: E402


def systems_of(diagram):
    for s in diagram.GetSystems():
        yield s
        if isinstance(s, Diagram):
            yield from systems_of(s)


def main(renders: int) -> None:
    scenario = load_scenario(task="reach")
    scenario.random_seed = seed = episode_seed(1, 0)
    loop = demonstration_loop(scenario, seed)
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(1.0)
    cam = next(s for s in systems_of(loop.diagram) if isinstance(s, RoiRgbdCamera))
    ctx = cam.GetMyContextFromRoot(simulator.get_context())
    query = cam._query.Eval(ctx)
    window = cam.regions(ctx)[0]
    print(f"tracking window {window} ({window[2] * window[3]} px), {renders} renders each, "
          f"load average {os.getloadavg()[0]:.2f}")
    tiny = (304, 224, 32, 32)  # on the image centre (Drake: the principal point inside)
    up = cam._X_PB @ RigidTransform(RotationMatrix(RollPitchYaw(np.deg2rad([-120.0, 0.0, 0.0]))))
    for kind in ("colour", "depth"):
        core = cam._color_core if kind == "colour" else cam._depth_core
        render = query.RenderColorImage if kind == "colour" else query.RenderDepthImage
        for label, region, X_PB in (("the window", window, cam._X_PB), ("the window, turned up", window, up),
                                    ("32 × 32 px, turned up", tiny, up), ("the whole frame", (0, 0, 640, 480), cam._X_PB)):
            c = RenderCameraCore(core.renderer_name(), render_info(window_info(cam._info, region)),
                                 core.clipping(), core.sensor_pose_in_camera_body())
            camera = ColorRenderCamera(c, False) if kind == "colour" else DepthRenderCamera(c, cam._depth_range)
            n = renders if region[2] * region[3] < 20000 else max(20, renders // 10)
            ms = []
            for _ in range(n + 5):
                t = time.process_time()
                render(camera, cam._parent, X_PB)
                ms.append((time.process_time() - t) * 1e3)
            print(f"{kind:6s} {label:22s} median {np.median(ms[5:]):6.2f} CPU ms")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 300)

"""Probe (session 17): CPU ms of one colour and one depth render of a tracking window around a
10 cm tag facing the head camera at distance D (argv[1], default 0.7 m), at full and half
resolution (same field of view, half the pixels each way). Three alternating rounds of 40
renders each. Run from the repository root: python results/performance/2026-12-21_halfres_window.py 0.7"""
import sys
import time

import numpy as np
from pydrake.geometry import ColorRenderCamera, DepthRenderCamera, RenderCameraCore
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.sensors import CameraInfo

sys.path.insert(0, ".")
from diagrams import bench_camera as bc  # noqa: E402
from systems.pinhole import render_info  # noqa: E402
from systems.roi_rgbd_camera import RoiRgbdCamera, window_info  # noqa: E402


def main(d: float) -> None:
    builder, station, _ = bc._build(bc.bench_scenario())
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    cam = next(s for s in station.GetSystems() if isinstance(s, RoiRgbdCamera))
    rig = bc._sweep_rig(bc.bench_scenario())  # for the camera's true pose
    plant = bc.station_plant(station)
    pc = plant.GetMyContextFromRoot(ctx)
    plate = plant.GetBodyByName("plate", plant.GetModelInstanceByName("tag_plate"))
    X_CT = RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0.0, 0.0, d])
    plant.SetFreeBodyPose(pc, plate, rig.X_WC @ X_CT @ bc.tag_frame_offset().inverse())
    query = cam._query.Eval(cam.GetMyContextFromRoot(ctx))
    info = cam.intrinsics
    side = info.focal_x() * 0.1 / d
    w = h = int(np.ceil(side * 1.6 / 16) * 16)
    region = (int(info.center_x() - w / 2), int(info.center_y() - h / 2), w, h)
    wi = window_info(info, region)

    def core(c, s):
        ci = CameraInfo(width=int(w * s), height=int(h * s), focal_x=wi.focal_x() * s, focal_y=wi.focal_y() * s,
                        center_x=(wi.center_x() + 0.5) * s - 0.5, center_y=(wi.center_y() + 0.5) * s - 0.5)
        return RenderCameraCore(c.renderer_name(), render_info(ci), c.clipping(), c.sensor_pose_in_camera_body())

    res = {}
    for s in (1.0, 0.5) * 3:
        cc = ColorRenderCamera(core(cam._color_core, s), False)
        dc = DepthRenderCamera(core(cam._depth_core, s), cam._depth_range)
        for _ in range(5):
            query.RenderColorImage(cc, cam._parent, cam._X_PB)
            query.RenderDepthImage(dc, cam._parent, cam._X_PB)
        tc = td = 0.0
        for _ in range(40):
            t0 = time.process_time()
            query.RenderColorImage(cc, cam._parent, cam._X_PB)
            t1 = time.process_time()
            query.RenderDepthImage(dc, cam._parent, cam._X_PB)
            td += time.process_time() - t1
            tc += t1 - t0
        res.setdefault(s, []).append((round(tc / 40 * 1e3, 2), round(td / 40 * 1e3, 2)))
    print(f"tag side {side:.1f} px, window {region}; (colour ms, depth ms) per scale: {res}")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 0.7)

"""Probe (2026-12-20, docs/performance.md "What is left" 4): render the detector's tag box with a virtual camera aimed at it (same optical
centre, principal point inside), warp back by K R K^-1, and compare with today's window.

    python results/performance/2026-12-20_aimed_window_probe.py T BOX OFF
T: simulated seconds of T-box trial 10001 before the frame; BOX: u0,v0,w,h of the tag's box
(without the principal-point growth); OFF: 0.5 for the pixel-centre convention; a fourth
argument `world` lights the scene with one world-fixed directional light instead of Drake's
default headlight (which turns with the camera).
"""
import sys, time
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
import numpy as np, cv2
from pydrake.systems.analysis import Simulator
from pydrake.geometry import ColorRenderCamera, DepthRenderCamera, RenderCameraCore
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.sensors import CameraInfo
from diagrams.evaluate import trial_loop
if len(sys.argv) > 4 and sys.argv[4] == "world":
    import diagrams.camera as _camera
    from pydrake.geometry import LightParameter, RenderEngineVtkParams

    class _WorldLit(RenderEngineVtkParams):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.lights = [LightParameter(type="directional", frame="world", direction=[0.3, 0.2, -1.0], intensity=1.0)]
    _camera.RenderEngineVtkParams = _WorldLit
from systems.roi_rgbd_camera import window_info, render_window, renderable_roi
from systems import tag_detector as td

loop = trial_loop(task="tbox", policy="results/tbox/checkpoints/flow", sampler="flow:20", distribution="in", seed=10001, horizon=300)
sim = Simulator(loop.diagram); sim.Initialize(); root = sim.get_context()
sim.AdvanceTo(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0)
from systems.roi_rgbd_camera import RoiRgbdCamera
def find(sys_, kind):
    from pydrake.systems.framework import Diagram
    for s in sys_.GetSystems():
        if isinstance(s, kind): return s
        if isinstance(s, Diagram):
            r = find(s, kind)
            if r is not None: return r
cam = find(loop.diagram, RoiRgbdCamera); det = loop.parts.detector
cctx = cam.GetMyContextFromRoot(root); dctx = det.GetMyContextFromRoot(root)
mode, box = det.plan_frame(dctx); print("plan", mode, box)
info = cam._info; K = td.intrinsics_matrix(info)
query = cam._query.Eval(cctx)
def render(core_info, X_PB):
    c = RenderCameraCore(cam._color_core.renderer_name(), core_info, cam._color_core.clipping(), cam._color_core.sensor_pose_in_camera_body())
    d = RenderCameraCore(cam._depth_core.renderer_name(), core_info, cam._depth_core.clipping(), cam._depth_core.sensor_pose_in_camera_body())
    col = query.RenderColorImage(ColorRenderCamera(c, False), cam._parent, X_PB).data
    dep = query.RenderDepthImage(DepthRenderCamera(d, cam._depth_range), cam._parent, X_PB).data
    return col, dep
# today: the window grown to the principal point
win = cam.roi(cctx); print("today's window", win)
def timeit(f, n=20):
    f(); t = []
    for _ in range(n):
        t0 = time.process_time(); f(); t.append(time.process_time() - t0)
    return 1e3 * np.median(t)
col_win, dep_win = render(window_info(info, win), cam._X_PB)
print("today ms (colour+depth)", round(timeit(lambda: render(window_info(info, win), cam._X_PB)), 2))
# aimed: the virtual camera V turned so that its axis goes through the box centre
u0, v0, w, h = [int(x) for x in sys.argv[2].split(',')] if len(sys.argv) > 2 else [int(round(x)) for x in box]
off = float(sys.argv[3]) if len(sys.argv) > 3 else 0.0
uc, vc = u0 + w / 2 - 0.5, v0 + h / 2 - 0.5
ray = np.linalg.solve(K, [uc, vc, 1.0]); z = ray / np.linalg.norm(ray)
x = np.cross([0, 1, 0], z); x /= np.linalg.norm(x); y = np.cross(z, x)
R_CV = np.column_stack([x, y, z])
# the box's corner rays in V, projected with V's intrinsics (principal point at its centre)
corners = np.array([[u0 - 0.5, v0 - 0.5], [u0 + w - 0.5, v0 - 0.5], [u0 - 0.5, v0 + h - 0.5], [u0 + w - 0.5, v0 + h - 0.5]])
rays = np.linalg.solve(K, np.c_[corners, np.ones(4)].T).T @ R_CV   # rows: R_CV^T r
pu = K[0, 0] * rays[:, 0] / rays[:, 2]; pv = K[1, 1] * rays[:, 1] / rays[:, 2]
W = int(np.ceil(2 * np.abs(pu).max())) + 2; H = int(np.ceil(2 * np.abs(pv).max())) + 2
infoV = CameraInfo(width=W, height=H, focal_x=K[0, 0], focal_y=K[1, 1], center_x=W / 2, center_y=H / 2)
# camera body pose: X_PB; the sensor pose in the body is the colour core's; rotate the body about the optical centre
X_BC = cam._color_core.sensor_pose_in_camera_body()
X_PC = cam._X_PB @ X_BC
X_PV = RigidTransform(X_PC.rotation() @ RotationMatrix(R_CV), X_PC.translation())
X_PBv = X_PV @ X_BC.inverse()
colV, depV = render(infoV, X_PBv)
print("aimed window", W, H, "ms (colour+depth)", round(timeit(lambda: render(infoV, X_PBv)), 2))
# warp back: for each pixel (u, v) of the box, its ray in V
uu, vv = np.meshgrid(np.arange(u0, u0 + w), np.arange(v0, v0 + h))
r = np.linalg.solve(K, np.stack([uu.ravel() + off, vv.ravel() + off, np.ones(uu.size)])).T @ R_CV
mapu = (K[0, 0] * r[:, 0] / r[:, 2] + W / 2 - off).reshape(uu.shape).astype(np.float32)  # V's cx = W/2 (pixel-centre: u+0.5?)
mapv = (K[1, 1] * r[:, 1] / r[:, 2] + H / 2 - off).reshape(uu.shape).astype(np.float32)
def warp():
    c = cv2.remap(np.ascontiguousarray(colV), mapu, mapv, cv2.INTER_LINEAR)
    d = cv2.remap(np.ascontiguousarray(depV[..., 0] if depV.ndim == 3 else depV), mapu, mapv, cv2.INTER_NEAREST)
    return c, d
print("warp ms", round(timeit(warp), 3))
c, d = warp()
ref = col_win[v0 - win[1]:v0 - win[1] + h, u0 - win[0]:u0 - win[0] + w]
print("colour |diff| mean", np.abs(c.astype(int) - ref.astype(int))[..., :3].mean().round(2), "max", np.abs(c.astype(int) - ref.astype(int))[..., :3].max())
# detect on both: put the box into a full-size image
full_ref = np.zeros((info.height(), info.width(), 4), np.uint8); full_ref[win[1]:win[1]+win[3], win[0]:win[0]+win[2]] = col_win
full_new = np.zeros_like(full_ref); full_new[v0:v0+h, u0:u0+w] = c
fr = td.find_tag_corners(full_ref, info, det._sizes, None, (u0, v0, w, h)); fn = td.find_tag_corners(full_new, info, det._sizes, None, (u0, v0, w, h))
print("corners ref", {k: v.round(2).tolist() for k, v in fr.items()}); print("corners new", {k: v.round(2).tolist() for k, v in fn.items()})
g = cv2.cvtColor(np.ascontiguousarray(ref), cv2.COLOR_RGBA2GRAY).astype(float)
gx = np.abs(cv2.Sobel(g, cv2.CV_64F, 1, 0)) + np.abs(cv2.Sobel(g, cv2.CV_64F, 0, 1))
flat = cv2.erode((gx < 20).astype(np.uint8), np.ones((5, 5))) > 0
dd = np.abs(c.astype(int) - ref.astype(int))[..., :3].mean(-1)
print("flat px", flat.sum(), "of", flat.size, "diff mean flat", dd[flat].mean().round(2), "median flat", np.median(dd[flat]), "mean ref flat", g[flat].mean().round(1))
dref = dep_win[v0 - win[1]:v0 - win[1] + h, u0 - win[0]:u0 - win[0] + w].squeeze()
# depth: V's depth is along V's axis; convert to C's axis along each pixel's ray
zc = d / r[:, 2].reshape(uu.shape)  # P_C = R_CV P_V = d ray_C / r_V.z, and ray_C.z = 1
ok = np.isfinite(dref) & np.isfinite(zc)
print("depth |diff| median mm", (1e3 * np.median(np.abs(zc[ok] - dref[ok]))).round(3), "p95", (1e3 * np.percentile(np.abs(zc[ok] - dref[ok]), 95)).round(3))

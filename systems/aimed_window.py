"""The geometry of an aimed render window: a box of the head camera's image rendered by a
virtual camera turned towards it, and mapped back (numpy and OpenCV; no Drake systems).

Why: Drake's CameraInfo needs the principal point inside the image, so a window of the head
camera must stretch from its box to the image centre. A tag off the centre then costs a
window several times its box (docs/performance.md "What is left" 4: 20,480 px for a 66 × 60
box in the T-box). A virtual camera V at the same optical centre, turned so that its axis
passes through the box's centre, sees the box around its own principal point. Both cameras
are pinholes at one point, so each pixel's ray is the same ray in both, and V's image maps
back onto the box exactly up to resampling:

    ray_C(u, v) = K⁻¹ [u, v, 1]       (pixel-centre convention, Drake's and OpenCV's)
    (u_V, v_V)  = K_V project(R_CVᵀ ray_C)
    z_C         = z_V / (R_CVᵀ ray_C)_z   (depth is measured along each camera's own axis)

The maps depend only on the box and the intrinsics, so they are computed once per box.
Shading agrees only if the lights do not turn with the camera (Drake's default light is a
headlight); measured by results/performance/2026-12-20_aimed_window_probe.py.

RoiRgbdCamera renders through it whenever that halves the pixels of a box's window.
"""
from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.systems.sensors import CameraInfo

from systems.pinhole import intrinsics_matrix

MARGIN_PX = 2  # V's window reaches this far beyond the box's mapped corners (bilinear taps)
# m: neighbouring depth samples further apart than this lie across an edge (not blended);
# a surface seen at 60° from 2 m changes by ~7 mm a pixel, so it is still blended
DEPTH_BLEND_MAX_M = 0.01


@dc.dataclass(frozen=True)
class AimedWindow:
    roi: tuple  # (u0, v0, w, h): the head camera's box it stands for, in pixels
    R_CV: np.ndarray  # (3, 3) V's axes in the head camera's optical frame C
    info: CameraInfo  # V's intrinsics: C's focal lengths, the principal point at its centre
    map_u: np.ndarray  # (h, w) float32: V's column of each box pixel (cv2.remap's map1)
    map_v: np.ndarray  # (h, w) float32: V's row of each box pixel
    near_u: np.ndarray  # (h, w) float32: map_u rounded (the nearest sample)
    near_v: np.ndarray  # (h, w) float32: map_v rounded
    z_scale: np.ndarray  # (h, w) float32: z_C = z_V × z_scale


def aim_rotation(ray: np.ndarray) -> np.ndarray:
    """R_CV whose z axis is `ray` (in C) and whose x axis stays in C's horizontal plane
    (perpendicular to C's y), so V is turned, not rolled."""
    z = np.asarray(ray, float) / np.linalg.norm(ray)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _turned_rays(R_CV, info: CameraInfo, u, v):
    """R_CVᵀ K⁻¹ [u, v, 1] for broadcastable pixel coordinates u, v: its three components."""
    x = (u - info.center_x()) / info.focal_x()
    y = (v - info.center_y()) / info.focal_y()
    return tuple(R_CV[0, i] * x + R_CV[1, i] * y + R_CV[2, i] for i in range(3))


def aimed_window(roi, info: CameraInfo, quantum: int = 1) -> AimedWindow:
    """The virtual camera and maps for the box roi = (u0, v0, w, h) of a camera `info`; V's
    width and height are rounded up to multiples of `quantum` pixels (a render engine
    reallocates its framebuffers when the size changes)."""
    u0, v0, w, h = (int(x) for x in roi)
    if w <= 0 or h <= 0:
        raise ValueError(f"aimed_window: an empty box {roi}")
    centre = np.linalg.solve(intrinsics_matrix(info), [u0 + (w - 1) / 2.0, v0 + (h - 1) / 2.0, 1.0])
    R_CV = aim_rotation(centre)
    fx, fy = info.focal_x(), info.focal_y()
    # V's window: symmetric about its principal point, holding every mapped pixel; a
    # homography takes the box's extremes to its corners'
    cu, cv = np.array([u0, u0 + w - 1, u0, u0 + w - 1], float), np.array([v0, v0, v0 + h - 1, v0 + h - 1], float)
    rx, ry, rz = _turned_rays(R_CV, info, cu, cv)
    W = -(-(2 * (int(np.ceil(np.abs(fx * rx / rz).max())) + MARGIN_PX) + 1) // quantum) * quantum
    H = -(-(2 * (int(np.ceil(np.abs(fy * ry / rz).max())) + MARGIN_PX) + 1) // quantum) * quantum
    cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
    info_V = CameraInfo(width=W, height=H, focal_x=fx, focal_y=fy, center_x=cx, center_y=cy)
    rx, ry, rz = _turned_rays(R_CV.astype(np.float32), info,
                              np.arange(u0, u0 + w, dtype=np.float32)[None, :],
                              np.arange(v0, v0 + h, dtype=np.float32)[:, None])
    inv_z = (1.0 / rz).astype(np.float32)
    map_u = (fx * rx * inv_z + cx).astype(np.float32)
    map_v = (fy * ry * inv_z + cy).astype(np.float32)
    return AimedWindow(roi=(u0, v0, w, h), R_CV=R_CV, info=info_V, map_u=map_u, map_v=map_v,
                       near_u=np.round(map_u), near_v=np.round(map_v), z_scale=inv_z)


def warp_color(window: AimedWindow, image_V: np.ndarray) -> np.ndarray:
    """V's colour image (H, W, C) uint8 → the box's pixels (h, w, C), bilinear."""
    import cv2

    return cv2.remap(np.ascontiguousarray(image_V), window.map_u, window.map_v, cv2.INTER_LINEAR)


def warp_depth(window: AimedWindow, depth_V: np.ndarray) -> np.ndarray:
    """V's depth image (H, W[, 1]) float32, metres along V's axis → the box's depth along
    C's axis (h, w). Bilinear on a surface; the nearest sample where the two differ by more
    than DEPTH_BLEND_MAX_M, i.e. across a depth edge, where a blend would be a point on
    neither surface. Pixels with no return (0 or inf) stay so."""
    import cv2

    d = np.ascontiguousarray(np.asarray(depth_V, np.float32).reshape(depth_V.shape[0], depth_V.shape[1]))
    nearest = cv2.remap(d, window.near_u, window.near_v, cv2.INTER_NEAREST)
    with np.errstate(invalid="ignore"):
        blend = cv2.remap(d, window.map_u, window.map_v, cv2.INTER_LINEAR)
        edge = ~(np.abs(blend - nearest) <= DEPTH_BLEND_MAX_M) | (nearest <= 0) | ~np.isfinite(nearest)
    return np.where(edge, nearest, blend) * window.z_scale

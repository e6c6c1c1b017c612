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

Not wired into RoiRgbdCamera yet (docs/performance.md "What is left" 4 says what it takes).
"""
from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.systems.sensors import CameraInfo

from systems.tag_detector import intrinsics_matrix

MARGIN_PX = 2  # V's window reaches this far beyond the box's mapped corners (bilinear taps)


@dc.dataclass(frozen=True)
class AimedWindow:
    roi: tuple  # (u0, v0, w, h): the head camera's box it stands for, in pixels
    R_CV: np.ndarray  # (3, 3) V's axes in the head camera's optical frame C
    info: CameraInfo  # V's intrinsics: C's focal lengths, the principal point at its centre
    map_u: np.ndarray  # (h, w) float32: V's column of each box pixel (cv2.remap's map1)
    map_v: np.ndarray  # (h, w) float32: V's row of each box pixel
    z_scale: np.ndarray  # (h, w) float32: z_C = z_V × z_scale


def aim_rotation(ray: np.ndarray) -> np.ndarray:
    """R_CV whose z axis is `ray` (in C) and whose x axis stays in C's horizontal plane
    (perpendicular to C's y), so V is turned, not rolled."""
    z = np.asarray(ray, float) / np.linalg.norm(ray)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def aimed_window(roi, info: CameraInfo) -> AimedWindow:
    """The virtual camera and maps for the box roi = (u0, v0, w, h) of a camera `info`."""
    u0, v0, w, h = (int(x) for x in roi)
    if w <= 0 or h <= 0:
        raise ValueError(f"aimed_window: an empty box {roi}")
    K = intrinsics_matrix(info)
    centre = np.linalg.solve(K, [u0 + (w - 1) / 2.0, v0 + (h - 1) / 2.0, 1.0])
    R_CV = aim_rotation(centre)
    uu, vv = np.meshgrid(np.arange(u0, u0 + w, dtype=float), np.arange(v0, v0 + h, dtype=float))
    rays = np.linalg.solve(K, np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])).T @ R_CV  # rows R_CVᵀ r
    xs, ys = info.focal_x() * rays[:, 0] / rays[:, 2], info.focal_y() * rays[:, 1] / rays[:, 2]
    # V's window: symmetric about its principal point, holding every mapped pixel
    half_w = int(np.ceil(np.abs(xs).max())) + MARGIN_PX
    half_h = int(np.ceil(np.abs(ys).max())) + MARGIN_PX
    W, H = 2 * half_w + 1, 2 * half_h + 1
    info_V = CameraInfo(width=W, height=H, focal_x=info.focal_x(), focal_y=info.focal_y(),
                        center_x=float(half_w), center_y=float(half_h))
    return AimedWindow(roi=(u0, v0, w, h), R_CV=R_CV, info=info_V,
                       map_u=(xs + half_w).reshape(h, w).astype(np.float32),
                       map_v=(ys + half_h).reshape(h, w).astype(np.float32),
                       z_scale=(1.0 / rays[:, 2]).reshape(h, w).astype(np.float32))


def warp_color(window: AimedWindow, image_V: np.ndarray) -> np.ndarray:
    """V's colour image (H, W, C) uint8 → the box's pixels (h, w, C), bilinear."""
    import cv2

    return cv2.remap(np.ascontiguousarray(image_V), window.map_u, window.map_v, cv2.INTER_LINEAR)


def warp_depth(window: AimedWindow, depth_V: np.ndarray) -> np.ndarray:
    """V's depth image (H, W[, 1]) float32, metres along V's axis → the box's depth along
    C's axis (h, w). Nearest sample: a blend across a depth edge would be a point on
    neither surface. Pixels with no return (inf or NaN) stay so."""
    import cv2

    d = np.ascontiguousarray(np.asarray(depth_V, np.float32).reshape(depth_V.shape[0], depth_V.shape[1]))
    return cv2.remap(d, np.round(window.map_u), np.round(window.map_v), cv2.INTER_NEAREST) * window.z_scale

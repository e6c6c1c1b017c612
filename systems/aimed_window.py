"""The geometry of an aimed render window: a box of the head camera's image rendered by a
virtual camera turned towards it, and mapped back (numpy and OpenCV; no Drake systems).

Why: Drake's CameraInfo needs the principal point inside the image, so a window of the head
camera must stretch from its box to the image centre. A tag off the centre then costs a
window several times its box (20,480 px for a 66 × 60 box in the T-box; docs/performance.md
§Camera render). A virtual camera V at the same optical centre, turned so that its axis
passes through the box's centre, sees the box around its own principal point. Both cameras
are pinholes at one point, so each pixel's ray is the same ray in both, and V's image maps
back onto the box exactly up to resampling:

    ray_C(u, v) = K⁻¹ [u, v, 1]       (pixel-centre convention, Drake's and OpenCV's)
    (u_V, v_V)  = K_V project(R_CVᵀ ray_C)
    z_C         = z_V / (R_CVᵀ ray_C)_z   (depth is measured along each camera's own axis)

The map is a homography (K_V R_CVᵀ K⁻¹) and z_V / z_C an affine function of the pixel, so the
warps are OpenCV's perspective warps: no per-pixel maps are built for a box.
Shading agrees only if the lights do not turn with the camera (Drake's default light is a
headlight); docs/camera.md gives the measured differences.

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
    # (3, 3) homography: box pixel (u - u0, v - v0, 1) → V's pixel (homogeneous). Its last
    # row gives z_V / z_C = (R_CVᵀ ray_C)_z, affine in the box pixel, so the warps need no
    # per-pixel maps
    H_VB: np.ndarray

    # The per-pixel maps (what the warps compute, as arrays; for inspection and tests).
    @property
    def map_u(self) -> np.ndarray:
        """(h, w) float32: V's column of each box pixel."""
        return self._mapped(0)

    @property
    def map_v(self) -> np.ndarray:
        """(h, w) float32: V's row of each box pixel."""
        return self._mapped(1)

    @property
    def z_scale(self) -> np.ndarray:
        """(h, w) float32: z_C = z_V × z_scale."""
        return (1.0 / self._row(2)).astype(np.float32)

    def z_scale_range(self) -> tuple:
        """(min, max) of z_scale over the box: at its corners (1/z_scale is affine)."""
        _, _, w, h = self.roi
        r = self.H_VB[2]
        inv = [r[0] * x + r[1] * y + r[2] for x in (0, w - 1) for y in (0, h - 1)]
        return 1.0 / max(inv), 1.0 / min(inv)

    def _row(self, i: int) -> np.ndarray:
        """(h, w): row i of H_VB applied to every box pixel."""
        _, _, w, h = self.roi
        r = self.H_VB[i]
        return r[0] * np.arange(w, dtype=float)[None, :] + r[1] * np.arange(h, dtype=float)[:, None] + r[2]

    def _mapped(self, i: int) -> np.ndarray:
        return (self._row(i) / self._row(2)).astype(np.float32)


def aim_rotation(ray: np.ndarray) -> np.ndarray:
    """R_CV whose z axis is `ray` (in C) and whose x axis stays in C's horizontal plane
    (perpendicular to C's y), so V is turned, not rolled."""
    z0, z1, z2 = np.asarray(ray, float) / np.linalg.norm(ray)
    n = np.hypot(z2, z0)                   # x = (C's y) × z / |…| = (z2, 0, -z0) / n
    x0, x2 = z2 / n, -z0 / n
    # columns x, y = z × x, z (np.cross is ~20 µs a call)
    return np.array([[x0, z1 * x2, z0],
                     [0.0, z2 * x0 - z0 * x2, z1],
                     [x2, -z1 * x0, z2]])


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
    # box pixel → V's pixel: K_V R_CVᵀ K⁻¹ shifted by the box's corner (its last row, as
    # K_V's last row is (0, 0, 1), is (R_CVᵀ ray_C)_z, the inverse of z_scale)
    shift = np.array([[1.0, 0.0, u0], [0.0, 1.0, v0], [0.0, 0.0, 1.0]])
    H_VB = intrinsics_matrix(info_V) @ R_CV.T @ np.linalg.solve(intrinsics_matrix(info), shift)
    return AimedWindow(roi=(u0, v0, w, h), R_CV=R_CV, info=info_V, H_VB=H_VB)


def _warp(window: AimedWindow, image: np.ndarray, interpolation: int) -> np.ndarray:
    import cv2

    _, _, w, h = window.roi
    return cv2.warpPerspective(image, window.H_VB, (w, h), flags=interpolation | cv2.WARP_INVERSE_MAP)


def warp_color(window: AimedWindow, image_V: np.ndarray) -> np.ndarray:
    """V's colour image (H, W, C) uint8 → the box's pixels (h, w, C), bilinear."""
    import cv2

    return _warp(window, np.ascontiguousarray(image_V), cv2.INTER_LINEAR)


def warp_depth(window: AimedWindow, depth_V: np.ndarray) -> np.ndarray:
    """V's depth image (H, W[, 1]) float32, metres along V's axis → the box's depth along
    C's axis (h, w). Bilinear on a surface; the nearest sample where the two differ by more
    than DEPTH_BLEND_MAX_M, i.e. across a depth edge, where a blend would be a point on
    neither surface. Pixels with no return (0 or inf) stay so."""
    import cv2

    d = np.ascontiguousarray(np.asarray(depth_V, np.float32).reshape(depth_V.shape[0], depth_V.shape[1]))
    nearest = _warp(window, d, cv2.INTER_NEAREST)
    with np.errstate(invalid="ignore"):
        blend = _warp(window, d, cv2.INTER_LINEAR)
        edge = ~(np.abs(blend - nearest) <= DEPTH_BLEND_MAX_M) | (nearest <= 0) | ~np.isfinite(nearest)
    return np.where(edge, nearest, blend) * window.z_scale

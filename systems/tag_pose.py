"""A tag's pose from an image: corners by OpenCV's ArUco detector (the 36h11 family), the
pose from the depth image's points on the tag (a plane fit, then Kabsch), and the tag's
projected box (systems/tag_detector.py tracks it frame to frame; docs/camera.md).
"""
from __future__ import annotations

import dataclasses as dc
import functools
import typing

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.sensors import CameraInfo

from systems.apriltag import QUAD_HALF, aruco_dictionary, tag_corners_in_tag_frame
from systems.pinhole import full_frame, intrinsics_matrix

@dc.dataclass
class Detection:
    """One tag seen in one frame, in the camera frame C."""

    tag_id: int
    X_CT: RigidTransform
    corners_px: np.ndarray  # (4, 2) aruco order: top-left, top-right, bottom-right, bottom-left
    plane_rms_m: float  # residual of the depth plane fit
    num_depth_points: int


def make_aruco_detector(threshold_window: typing.Optional[int] = None):
    """OpenCV's AprilTag 36h11 detector, corners refined by line fits to the square's
    contour (as accurate in rotation as the AprilTag refinement, 3× cheaper).

    threshold_window: one adaptive-threshold window (odd, pixels) for a tag whose size in the
    image is known (a tracking box, `tracking_threshold_window`); None: aruco's default
    windows (3, 13, 23), for a search whose tags may have any size."""
    import cv2

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
    if threshold_window is not None:
        if threshold_window < 3 or threshold_window % 2 == 0:
            raise ValueError(f"threshold_window: expected an odd number of pixels >= 3, got {threshold_window}")
        params.adaptiveThreshWinSizeMin = params.adaptiveThreshWinSizeMax = int(threshold_window)
    # The black square lies one module inside the quad's white edge; at aruco's default
    # (0.125) the two nested contours count as "too close" and the outer one (which does not
    # decode) is kept: a tag in plain view went undetected in ~3 % of the frames.
    params.minMarkerDistanceRate = 0.02
    return cv2.aruco.ArucoDetector(aruco_dictionary(), params)


@functools.lru_cache(maxsize=None)
def shared_aruco_detector(threshold_window: typing.Optional[int] = None):
    """`make_aruco_detector(threshold_window)`, made once per process: a detector holds only
    its parameters and dictionary (detectMarkers keeps nothing between calls), and making
    one costs ~5 ms, which every trial's TagDetector would pay again for each window."""
    return make_aruco_detector(threshold_window)


def check_color_array(rgb, width: int, height: int, where: str = "color_image") -> np.ndarray:
    """(H, W, 3|4) uint8 or a clear ValueError naming `where` and the expected size/type."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"{where}: expected an RGB(A) uint8 image of shape ({height}, {width}, 4), "
                         f"got dtype {a.dtype} and shape {a.shape}")
    if a.shape[:2] != (height, width):
        raise ValueError(f"{where}: expected a {width}×{height} image (the camera's size), "
                         f"got {a.shape[1]}×{a.shape[0]}")
    return a


def check_depth_array(depth, width: int, height: int, where: str = "depth_image") -> np.ndarray:
    """(H, W) float32 metres or a clear ValueError naming `where` and the expected size/type."""
    a = np.asarray(depth)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.dtype != np.float32 or a.ndim != 2:
        raise ValueError(f"{where}: expected a float32 depth image in metres of shape "
                         f"({height}, {width}, 1), got dtype {a.dtype} and shape {np.shape(depth)}")
    if a.shape != (height, width):
        raise ValueError(f"{where}: expected a {width}×{height} image (the camera's size), "
                         f"got {a.shape[1]}×{a.shape[0]}")
    return a


def _fit_plane(points: np.ndarray, iterations: int = 3):
    """Robust plane through (N, 3) points: (unit normal n, offset d with n·p = d, rms).

    Weighted least squares (smallest eigenvector of the 3×3 weighted scatter), reweighted
    with Cauchy weights and a 6σ cut-off (σ from the residuals' median absolute deviation)."""
    w = np.ones(len(points))
    c_prev = n_prev = None
    for _ in range(iterations + 1):
        c = (w @ points) / w.sum()
        q = points - c
        _, vecs = np.linalg.eigh((q * w[:, None]).T @ q)
        n = vecs[:, 0]
        r = q @ n
        # Converged (a clean plane: reweighting moved it by < 2e-6 rad and < 1e-8 m, far
        # below the fit's own error): further iterations would not move it either.
        if n_prev is not None and 1.0 - abs(n @ n_prev) < 2e-12 and np.abs(c - c_prev).max() < 1e-8:
            break
        c_prev, n_prev = c, n
        scale = max(1.4826 * np.median(np.abs(r)), 2e-4)
        w = 1.0 / (1.0 + (r / (2.5 * scale)) ** 2)  # Cauchy weights
        w[np.abs(r) > 6 * scale] = 0.0
        if w.sum() < 3:
            w = np.ones(len(points))
            break
    inliers = w > 0.5
    rms = float(np.sqrt(np.mean(r[inliers] ** 2))) if inliers.any() else float("inf")
    return n, float(n @ c), rms


def _kabsch(model: np.ndarray, measured: np.ndarray) -> RigidTransform:
    """X such that measured ≈ X · model (least squares, rotation proper)."""
    cm, cs = model.mean(0), measured.mean(0)
    H = (model - cm).T @ (measured - cs)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return RigidTransform(RotationMatrix(R), cs - R @ cm)


def estimate_tag_pose(corners_px: np.ndarray, depth: np.ndarray, K: np.ndarray, size: float,
                      *, depth_range=(0.25, 5.46), min_points: int = 12, max_points: int = 1500,
                      shrink: float = 0.8):
    """X_CT of a tag from its 4 image corners and the depth image, or None (too few depth
    points). `shrink` keeps depth samples away from the square's edge (mixed pixels)."""
    import cv2

    corners = np.asarray(corners_px, float).reshape(4, 2)
    centre = corners.mean(0)
    inner = centre + shrink * (corners - centre)
    h, w = depth.shape
    x0, y0 = np.clip(np.floor(inner.min(0)).astype(int), 0, [w - 1, h - 1])
    x1, y1 = np.clip(np.ceil(inner.max(0)).astype(int) + 1, 1, [w, h])
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(mask, np.round((inner - [x0, y0]) * 16).astype(np.int32), 1, shift=4)
    vs, us = np.nonzero(mask)
    z = depth[y0 + vs, x0 + us].astype(float)
    ok = np.isfinite(z) & (z >= depth_range[0]) & (z <= depth_range[1])
    if ok.sum() < min_points:
        return None
    us, vs, z = us[ok] + x0, vs[ok] + y0, z[ok]
    if len(z) > max_points:  # a close tag covers thousands of pixels: a regular subsample
        keep = np.linspace(0, len(z) - 1, max_points).astype(int)
        us, vs, z = us[keep], vs[keep], z[keep]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    pts = np.column_stack([(us - cx) * z / fx, (vs - cy) * z / fy, z])
    n, d, rms = _fit_plane(pts)
    rays = np.column_stack([(corners[:, 0] - cx) / fx, (corners[:, 1] - cy) / fy, np.ones(4)])
    denom = rays @ n
    if np.any(np.abs(denom) < 1e-6):
        return None
    P = rays * (d / denom)[:, None]
    if np.any(P[:, 2] <= 0):
        return None
    X = _kabsch(tag_corners_in_tag_frame(size), P)
    return Detection(tag_id=-1, X_CT=X, corners_px=corners, plane_rms_m=rms,
                     num_depth_points=int(ok.sum()))


def find_tag_corners(rgb, info: CameraInfo, ids, detector=None, roi=None) -> typing.Dict[int, np.ndarray]:
    """{id: (4, 2) corners in pixels (pixel-centre convention)} of the tags `ids` seen in the
    colour image rgb ((H, W, 3|4) uint8), searched inside the box roi = (u0, v0, w, h) (the
    whole image when None); the first one of an id seen twice."""
    import cv2

    rgb = check_color_array(rgb, info.width(), info.height())
    detector = detector or shared_aruco_detector()
    u0, v0, w, h = full_frame(info) if roi is None else roi
    crop = rgb[v0:v0 + h, u0:u0 + w]
    gray = cv2.cvtColor(crop, cv2.COLOR_RGBA2GRAY if rgb.shape[2] == 4 else cv2.COLOR_RGB2GRAY)
    corners, found, _ = detector.detectMarkers(gray)
    out = {}
    if found is None:
        return out
    for c, i in zip(corners, np.asarray(found).ravel()):
        i = int(i)
        if i in ids and i not in out:
            out[i] = c.reshape(4, 2).astype(float) + [u0, v0]
    return out


def tag_poses_from_corners(found: typing.Dict[int, np.ndarray], depth, info: CameraInfo,
                           sizes: typing.Dict[int, float], depth_range=(0.25, 5.46)) -> typing.Dict[int, Detection]:
    """Detections {id: Detection} of the tags whose corners were found, posed from the depth."""
    depth = check_depth_array(depth, info.width(), info.height())
    out = {}
    K = intrinsics_matrix(info)
    for i, c in found.items():
        det = estimate_tag_pose(c, depth, K, sizes[i], depth_range=depth_range)
        if det is not None:
            det.tag_id = i
            out[i] = det
    return out


def detect_tags(rgb, depth, info: CameraInfo, sizes: typing.Dict[int, float], detector=None,
                depth_range=(0.25, 5.46)) -> typing.Dict[int, Detection]:
    """Detections {id: Detection} of the tags in `sizes` (id → black-square edge, m).

    rgb: (H, W, 3|4) uint8; depth: (H, W[, 1]) float32 metres, registered to the colour."""
    check_depth_array(depth, info.width(), info.height())
    found = find_tag_corners(rgb, info, sizes, detector)
    return tag_poses_from_corners(found, depth, info, sizes, depth_range)


_QUAD_SIGNS = np.array([[sx, sy] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0)])


def projected_box(X_CT: RigidTransform, size: float, K: np.ndarray):
    """(u0, v0, u1, v1) pixel box of a tag's printed quad (black square and white margin)
    seen from camera pose C, or None when part of it is behind the camera."""
    h = QUAD_HALF * size
    R = X_CT.rotation().matrix()
    P = _QUAD_SIGNS @ (h * R[:, :2].T) + X_CT.translation()  # the quad's corners in C
    if np.any(P[:, 2] < 0.05):
        return None
    uv = (K @ P.T).T
    uv = uv[:, :2] / uv[:, 2:]
    return (*uv.min(0), *uv.max(0))

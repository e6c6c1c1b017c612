"""Pinhole-camera helpers shared by the camera and the detector (numpy only; no systems).

Pixel coordinates follow the pixel-centre convention of OpenCV and of a calibrated camera:
pixel (u, v) is the image of the ray K⁻¹ [u, v, 1]. Drake's renderer is half a pixel off it;
the simulated cameras render with `render_info` so that their images are in it too.
"""
from __future__ import annotations

import typing

import numpy as np
from pydrake.systems.sensors import CameraInfo

Roi = typing.Tuple[int, int, int, int]  # u0, v0, width, height (pixels)

# px: Drake's renderer puts pixel (u, v)'s centre on the ray K⁻¹ [u + ½, v + ½, 1] (`render_info`)
RENDER_PIXEL_OFFSET = 0.5


def intrinsics_matrix(info: CameraInfo) -> np.ndarray:
    return np.array([[info.focal_x(), 0.0, info.center_x()],
                     [0.0, info.focal_y(), info.center_y()],
                     [0.0, 0.0, 1.0]])


def full_frame(info: CameraInfo) -> Roi:
    return (0, 0, info.width(), info.height())


def clip_roi(roi, info: CameraInfo) -> typing.Optional[Roi]:
    """`roi` (u0, v0, w, h; any reals) as the integer pixels it covers inside the image, or
    None when it covers none (empty, non-finite, or wholly outside the image)."""
    u0, v0, w, h = (float(x) for x in roi)
    if not (w > 0 and h > 0) or not all(np.isfinite([u0, v0, w, h])):
        return None
    u1, v1 = min(info.width(), int(np.ceil(u0 + w))), min(info.height(), int(np.ceil(v0 + h)))
    u0, v0 = max(0, int(np.floor(u0))), max(0, int(np.floor(v0)))
    if u1 <= u0 or v1 <= v0:
        return None
    return (u0, v0, u1 - u0, v1 - v0)


def render_info(info: CameraInfo) -> CameraInfo:
    """The intrinsics to give Drake's renderer for an image whose pixel (u, v) is to see the
    ray K⁻¹ [u, v, 1] (this module's convention).
    The renderer's pixel (u, v) sees K⁻¹ [u + ½, v + ½, 1] (measured: the depth of a plane
    matches that ray to 1e-6 m; tests/test_camera_window.py), so its principal point is moved
    by half a pixel."""
    return CameraInfo(width=info.width(), height=info.height(), focal_x=info.focal_x(),
                      focal_y=info.focal_y(), center_x=info.center_x() + RENDER_PIXEL_OFFSET,
                      center_y=info.center_y() + RENDER_PIXEL_OFFSET)


def box_inside(box: Roi, region: Roi) -> bool:
    """Whether the box (u0, v0, w, h) lies inside `region`."""
    return region[0] <= box[0] and region[1] <= box[1] and \
        box[0] + box[2] <= region[0] + region[2] and box[1] + box[3] <= region[1] + region[3]


def merge_overlapping(boxes) -> typing.List[Roi]:
    """The boxes, with every two that overlap replaced by their union (until none overlap)."""
    out = [tuple(b) for b in boxes]
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                (a0, b0, aw, bh), (c0, d0, cw, dh) = out[i], out[j]
                if a0 < c0 + cw and c0 < a0 + aw and b0 < d0 + dh and d0 < b0 + bh:
                    u0, v0 = min(a0, c0), min(b0, d0)
                    out[i] = (u0, v0, max(a0 + aw, c0 + cw) - u0, max(b0 + bh, d0 + dh) - v0)
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return out


def boxes_to_vector(boxes, rows: int) -> np.ndarray:
    """`boxes` as a region_of_interest vector of `rows` rows (u0, v0, w, h); unused rows 0."""
    if len(boxes) > rows:
        raise ValueError(f"{len(boxes)} boxes do not fit a region_of_interest of {rows}")
    v = np.zeros(4 * rows)
    for k, box in enumerate(boxes):
        v[4 * k:4 * k + 4] = box
    return v


def vector_to_boxes(vector) -> typing.List[tuple]:
    """The boxes of a region_of_interest vector: its rows of positive width and height."""
    rows = np.asarray(vector, float).reshape(-1, 4)
    return [tuple(r) for r in rows if r[2] > 0 and r[3] > 0]

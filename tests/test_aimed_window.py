"""systems/aimed_window.py: a box of the image rendered by a camera turned towards it maps
back onto the head camera's pixels (pinhole geometry on synthetic points, no rendering)."""
import numpy as np
import pytest
from pydrake.systems.sensors import CameraInfo

from systems.aimed_window import MARGIN_PX, aimed_window, warp_color, warp_depth
from systems.roi_rgbd_camera import renderable_roi

INFO = CameraInfo(width=640, height=480, focal_x=520.0, focal_y=515.0, center_x=319.5, center_y=239.5)
K = np.array([[520.0, 0, 319.5], [0, 515.0, 239.5], [0, 0, 1]])
BOX = (523, 187, 66, 60)  # a tag's box off the image centre (the T-box's, docs/performance.md)


def _project(K_, P):
    p = (K_ @ P.T).T
    return p[:, :2] / p[:, 2:]


def test_every_box_pixel_lands_where_the_aimed_camera_sees_its_ray():
    win = aimed_window(BOX, INFO)
    u0, v0, w, h = BOX
    rng = np.random.default_rng(0)
    uv = np.c_[rng.integers(u0, u0 + w, 50), rng.integers(v0, v0 + h, 50)]
    depth = rng.uniform(0.4, 2.0, 50)
    P_C = depth[:, None] * np.linalg.solve(K, np.c_[uv, np.ones(50)].T).T   # points seen at those pixels
    assert np.allclose(_project(K, P_C), uv)
    P_V = P_C @ win.R_CV                                                    # R_CVᵀ P, row-wise
    K_V = np.array([[win.info.focal_x(), 0, win.info.center_x()], [0, win.info.focal_y(), win.info.center_y()], [0, 0, 1]])
    seen = _project(K_V, P_V)
    rows, cols = uv[:, 1] - v0, uv[:, 0] - u0
    assert np.allclose(win.map_u[rows, cols], seen[:, 0], atol=1e-3)
    assert np.allclose(win.map_v[rows, cols], seen[:, 1], atol=1e-3)
    # depth along V's axis, scaled back, is depth along C's axis
    assert np.allclose(P_V[:, 2] * win.z_scale[rows, cols], P_C[:, 2], rtol=1e-6)


def test_the_aimed_window_is_the_box_not_the_box_stretched_to_the_image_centre():
    win = aimed_window(BOX, INFO)
    W, H = win.info.width(), win.info.height()
    assert MARGIN_PX <= win.map_u.min() and win.map_u.max() <= W - 1 - MARGIN_PX
    assert MARGIN_PX <= win.map_v.min() and win.map_v.max() <= H - 1 - MARGIN_PX
    assert W * H < 1.3 * BOX[2] * BOX[3]
    _, _, gw, gh = renderable_roi(BOX, INFO)                                 # the centred window of renderable_roi
    assert gw * gh > 4 * W * H
    # its axis goes through the box's centre: V's principal point is the centre's image
    c = (BOX[2] - 1) / 2
    assert win.map_u[int((BOX[3] - 1) / 2), int(c)] == pytest.approx(win.info.center_x(), abs=1.0)


def test_warps_resample_colour_and_convert_depth_along_each_ray():
    win = aimed_window(BOX, INFO)
    W, H = win.info.width(), win.info.height()
    K_V = np.array([[win.info.focal_x(), 0, win.info.center_x()], [0, win.info.focal_y(), win.info.center_y()], [0, 0, 1]])
    uV, vV = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays_V = np.linalg.solve(K_V, np.stack([uV.ravel(), vV.ravel(), np.ones(uV.size)])).T
    rays_C = rays_V @ win.R_CV.T
    # colour: a smooth pattern of the ray's direction in C, seen by V
    def pattern(r):
        return 128 + 100 * np.sin(8 * r[:, 0] / r[:, 2]) * np.cos(6 * r[:, 1] / r[:, 2])
    img_V = np.repeat(pattern(rays_C).reshape(H, W, 1), 4, axis=2).round().astype(np.uint8)
    u0, v0, w, h = BOX
    uu, vv = np.meshgrid(np.arange(u0, u0 + w, dtype=float), np.arange(v0, v0 + h, dtype=float))
    rays_box = np.linalg.solve(K, np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])).T
    expected = pattern(rays_box).reshape(h, w)
    got = warp_color(win, img_V)
    assert got.shape == (h, w, 4)
    assert np.abs(got[..., 0].astype(float) - expected).max() <= 2.0      # bilinear on a smooth image
    # depth: a plane tilted in C, z_C = 1 + 0.2 x_C, as V measures it along its own axis
    s = 1.0 / (rays_C[:, 2] - 0.2 * rays_C[:, 0])        # P = s r_C on the plane
    depth_V = (s * (rays_C @ win.R_CV)[:, 2]).reshape(H, W).astype(np.float32)
    depth_V[0, :] = np.inf                                # no return stays no return
    z = warp_depth(win, depth_V[..., None])
    s_box = 1.0 / (rays_box[:, 2] - 0.2 * rays_box[:, 0])
    assert z.shape == (h, w)
    assert np.abs(z - (s_box * rays_box[:, 2]).reshape(h, w)).max() < 1e-3   # metres; nearest sample
    assert np.isfinite(z).all()                           # the box's rays miss V's first row


def test_an_empty_box_is_refused():
    with pytest.raises(ValueError, match="empty box"):
        aimed_window((10, 10, 0, 5), INFO)

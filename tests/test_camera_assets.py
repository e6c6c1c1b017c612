"""AprilTag assets: the committed files are what the generator writes, and the textured quad
reaches both the camera (RenderEngineVtk) and Meshcat with its texture."""
import base64
import re

import numpy as np
from pydrake.systems.analysis import Simulator

from apps.simulator_tools import make_meshcat
from diagrams.scenario import load_scenario
from diagrams.tasks import task_names
from diagrams.station import MakeStation
from systems.apriltag import tag_image, tag_mtl_text, tag_obj_text, tag_paths


def test_committed_tag_assets_are_the_generated_ones():
    import cv2

    for task in task_names():
        for tag in load_scenario(task=task).tags:
            paths = tag_paths(tag.id)
            png = cv2.imread(paths["png"], cv2.IMREAD_GRAYSCALE)
            assert np.array_equal(png, tag_image(tag.id)), paths["png"]
            with open(paths["obj"]) as f:
                assert f.read() == tag_obj_text(tag.id)
            with open(paths["mtl"]) as f:
                assert f.read() == tag_mtl_text(tag.id)


def test_meshcat_receives_the_tag_texture():
    meshcat = make_meshcat()
    station = MakeStation(load_scenario(task="reach"), meshcat=meshcat)
    Simulator(station).Initialize()
    path = "/drake/illustration/reach_platforms/platforms/reach_platforms/tag36h11_0"
    assert meshcat.HasPath(path)
    # The viewer commands, as Meshcat's public StaticHtml embeds them (base64 data URLs).
    commands = [base64.b64decode(data) for data in
                re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", meshcat.StaticHtml())]
    packed = [c for c in commands if b"set_object" in c and path.encode() in c]
    assert packed, "the tag's object reaches Meshcat"
    # The MTL with its map_Kd, and the PNG itself shipped as a resource.
    assert any(b"map_Kd tag36h11_0.png" in c and b"data:image/png;base64,iVBOR" in c for c in packed)


def test_the_camera_sees_the_tag_texture():
    """Where the true tag pose projects through the camera's intrinsics, the rendered frame
    shows the tag's texture module for module (the right way round), and the project's
    detector decodes the tag there."""
    from pydrake.multibody.parsing import GetScopedFrameByName

    from diagrams.camera import head_camera_config, tag_frame_offset
    from diagrams.station import station_plant
    from systems.apriltag import BLACK_MODULES, MARGIN_MODULES, tag_corners_in_tag_frame
    from systems.tag_detector import detect_tags

    scenario = load_scenario(task="tbox")
    tag = scenario.tags[0]
    station = MakeStation(scenario)
    context = station.CreateDefaultContext()
    plant = station_plant(station)
    pc = plant.GetMyContextFromRoot(context)
    config = head_camera_config(scenario)
    info = config.MakeCameras()[0].core().intrinsics()
    X_WC = GetScopedFrameByName(plant, config.X_PB.base_frame).CalcPoseInWorld(pc) @ \
        config.X_PB.GetDeterministicValue() @ config.X_BC.GetDeterministicValue()
    X_CT = X_WC.inverse() @ GetScopedFrameByName(plant, tag.frame).CalcPoseInWorld(pc) @ tag_frame_offset()
    K = np.array([[info.focal_x(), 0, info.center_x()], [0, info.focal_y(), info.center_y()], [0, 0, 1]])

    def project(p_T):
        p_C = X_CT.rotation().matrix() @ np.asarray(p_T).T + X_CT.translation()[:, None]
        uv = K @ p_C
        return (uv[:2] / uv[2]).T

    rgb = station.GetOutputPort("head_camera.rgb_image").Eval(context).data
    depth = station.GetOutputPort("head_camera.depth_image").Eval(context).data
    grey = rgb[:, :, :3].mean(axis=2)
    # The centre of every module of the quad (black square and white margin), row 0 at +y.
    n = BLACK_MODULES + 2 * MARGIN_MODULES
    m = tag.size / BLACK_MODULES
    centres = np.array([[(i - (n - 1) / 2) * m, ((n - 1) / 2 - j) * m, 0.0]
                        for j in range(n) for i in range(n)])
    uv = np.rint(project(centres)).astype(int)
    assert np.all((uv >= 0) & (uv < [info.width(), info.height()])), "the tag is out of view"
    seen = grey[uv[:, 1], uv[:, 0]].reshape(n, n)
    texture = tag_image(tag.id, px_per_module=1)
    assert texture.shape == (n, n) and 20 < (texture == 0).sum() < 80
    assert np.all(seen[texture == 0] < 60) and np.all(seen[texture == 255] > 150), seen.round()
    # The detector finds this id at the projected corners of the black square.
    found = detect_tags(rgb, depth, info, {tag.id: tag.size})
    assert tag.id in found
    assert np.abs(found[tag.id].corners_px - project(tag_corners_in_tag_frame(tag.size))).max() < 1.5

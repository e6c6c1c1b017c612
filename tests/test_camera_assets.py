"""AprilTag assets: the committed files are what the generator writes, and the textured quad
reaches both the camera (RenderEngineVtk) and Meshcat with its texture."""
import numpy as np
from pydrake.systems.analysis import Simulator

from diagrams.scenario import TASKS, load_scenario
from diagrams.simulate import make_meshcat
from diagrams.station import MakeStation
from systems.apriltag import tag_image, tag_mtl_text, tag_obj_text, tag_paths


def test_committed_tag_assets_are_the_generated_ones():
    import cv2

    for task in TASKS:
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
    packed = meshcat._GetPackedObject(path)
    # The MTL with its map_Kd, and the PNG itself shipped as a resource.
    assert b"map_Kd tag36h11_0.png" in packed
    assert b"data:image/png;base64,iVBOR" in packed


def test_the_camera_sees_the_tag_texture():
    """The rendered tag has the black square and the white margin of the texture."""
    station = MakeStation(load_scenario(task="tbox"))
    rgb = station.GetOutputPort("head_camera.rgb_image").Eval(station.CreateDefaultContext()).data
    grey = rgb[:, :, :3].mean(axis=2)
    assert (grey < 30).sum() > 100 and (grey > 170).sum() > 100

"""The head RGB-D camera, the AprilTags in the scenes, and the tag detector's wiring.

Builder functions in the style of Drake's ApplyXConfig (docs/camera.md):
  ApplyTags(scenario, plant)                 a textured tag quad on each scenario tag frame
                                             (before plant.Finalize())
  ApplyHeadCamera(scenario, builder, plant, scene_graph)
                                             the head camera (a RoiRgbdCamera on RenderEngineVtk,
                                             a default "head_camera" when none is declared);
                                             Drake's RgbdSensor for any other scenario camera
  AddTagDetector(builder, station, scenario) the TagDetector wired to the station's camera
                                             images, estimated robot state and (simulation)
                                             the camera's region of interest

The station exports `head_camera.rgb_image` (Rgba8U) and `head_camera.depth_image` (Depth32F,
metres), the names a hardware station exports too. The camera is pull-based: nothing is
rendered unless something evaluates those ports (the detector, at the camera rate), and then
only the box on `head_camera.region_of_interest` (simulation only).
"""
from __future__ import annotations

import copy
import os

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.geometry import (GeometryInstance, LightParameter, MakeRenderEngineGl, MakeRenderEngineVtk,
                              Mesh, RenderEngineGlParams, RenderEngineVtkParams, Rgba, Role)
from pydrake.lcm import DrakeLcm
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import GetScopedFrameByName
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.sensors import ApplyCameraConfig, CameraConfig

from common.errors import UserError
from diagrams.robot_plant import SharedControllerPlant
from diagrams.scenario import HEAD_CAMERA, HEAD_CAMERA_FPS, validate_tags
from systems.apriltag import FAMILY, TAG_LIFT, tag_paths
from systems.roi_rgbd_camera import RoiRgbdCamera
from systems.tag_detector import MAX_TAU, TagDetector

HEAD_OPTICAL_FRAME = "talos::rgbd_rgb_optical_frame"
# The neck is locked (docs/architecture.md §Robot model): the camera is mounted looking this far down (deg) from the
# optical frame's forward axis, so the workspace in front of the robot is in view.
HEAD_PITCH_DOWN_DEG = 58.0
# Visual meshes of the head shell, which encloses the camera's optical frame in the derived
# model: the real camera looks out of the head, so the shell is hidden from the cameras.
HEAD_SHELL_MESHES = ("head_head_1.obj", "head_head_2.obj")


def scene_lights() -> list:
    """The render engine's light when a scenario names only its class: one directional light
    fixed in the world, from above and behind the robot, so that the tasks' upward tags
    (platforms, box tops, the cabinet) and the drawer fronts facing the robot are both lit
    (0.8 and 0.6 of its intensity). Drake's default is a headlight, which a real RGB-D camera
    does not carry and which would turn with the head camera's aimed windows
    (systems/roi_rgbd_camera.py); one light, as before, keeps the shading cost the same."""
    return [LightParameter(type="directional", frame="world", direction=[0.6, 0.0, -0.8], intensity=1.0)]


def default_head_camera_config() -> CameraConfig:
    """A Femto Bolt-class RGB-D camera, colour and depth registered, 640×480 at 30 Hz.

    fx = fy = 504 px: the colour camera's 51° vertical field of view over 480 rows (a 4:3
    crop of its 80°×51° 16:9 field), ~65° horizontally; depth 0.25–5.46 m (its NFOV mode).
    """
    c = CameraConfig()
    c.name = HEAD_CAMERA
    c.width, c.height = 640, 480
    c.focal = CameraConfig.FocalLength(x=504.0, y=504.0)
    c.clipping_near, c.clipping_far = 0.05, 20.0
    c.z_near, c.z_far = 0.25, 5.46
    c.X_PB = Transform(base_frame=HEAD_OPTICAL_FRAME,
                       rotation=Rotation(RollPitchYaw(np.deg2rad([-HEAD_PITCH_DOWN_DEG, 0.0, 0.0]))))
    c.fps = HEAD_CAMERA_FPS
    c.rgb, c.depth, c.label = True, True, False
    c.renderer_name = "vtk"
    c.renderer_class = "RenderEngineVtk"
    c.background = Rgba(0.85, 0.88, 0.92, 1.0)
    c.show_rgb = False
    return c


def head_camera_config(scenario) -> CameraConfig:
    """The scenario's head camera (its own config when declared, else the default)."""
    if HEAD_CAMERA in scenario.cameras:
        c = copy.deepcopy(scenario.cameras[HEAD_CAMERA])
        c.name = HEAD_CAMERA
        return c
    return default_head_camera_config()


def tag_frame_offset() -> RigidTransform:
    """Pose of a tag's printed face in the frame it is attached to."""
    return RigidTransform([0.0, 0.0, TAG_LIFT])


def ApplyTags(scenario, plant: MultibodyPlant) -> dict:
    """Adds each scenario tag as a textured quad (illustration + perception) on its frame.

    Call before plant.Finalize(). Returns {tag id: plant frame}."""
    validate_tags(scenario)
    frames = {}
    for k, tag in enumerate(scenario.tags):
        try:
            frame = GetScopedFrameByName(plant, tag.frame)
        except RuntimeError:
            raise UserError(f"scenario: tags[{k}].frame: no frame {tag.frame!r} in the scene "
                            "(expected 'model::frame' of a model in the directives)") from None
        paths = tag_paths(tag.id)
        if not os.path.isfile(paths["obj"]):
            raise UserError(f"scenario: tags[{k}].id {tag.id}: no asset {paths['obj']}; "
                            f"run `python tools/make_tags.py --ids {tag.id}`")
        X_BG = frame.GetFixedPoseInBodyFrame() @ tag_frame_offset()
        instance = GeometryInstance(X_BG, Mesh(paths["obj"], tag.size), f"{FAMILY}_{tag.id}")
        plant.RegisterVisualGeometry(frame.body(), instance)
        frames[tag.id] = frame
    return frames


def HideHeadShell(plant: MultibodyPlant, scene_graph) -> int:
    """Removes the perception role of the robot's head shell; returns how many geometries."""
    inspector = scene_graph.model_inspector()
    robot = plant.GetModelInstanceByName(HEAD_OPTICAL_FRAME.split("::")[0])
    hidden = 0
    for body_index in plant.GetBodyIndices(robot):
        for gid in plant.GetVisualGeometriesForBody(plant.get_body(body_index)):
            shape = inspector.GetShape(gid)
            if isinstance(shape, Mesh) and os.path.basename(str(shape.source().path())) in HEAD_SHELL_MESHES \
                    and inspector.GetPerceptionProperties(gid) is not None:
                scene_graph.RemoveRole(plant.get_source_id(), gid, Role.kPerception)
                hidden += 1
    return hidden


def _renderer_params(config: CameraConfig):
    """The config's render-engine parameters: its own, or the class's defaults with
    `scene_lights()` and the config's background as the clear colour."""
    kind = config.renderer_class
    background = [config.background.r(), config.background.g(), config.background.b()]
    if isinstance(kind, (RenderEngineVtkParams, RenderEngineGlParams)):
        params = copy.deepcopy(kind)
    elif kind in ("", "RenderEngineVtk"):
        params = RenderEngineVtkParams(lights=scene_lights())
    elif kind == "RenderEngineGl":
        params = RenderEngineGlParams(lights=scene_lights())
    else:
        raise UserError(f"scenario: cameras[{config.name!r}].renderer_class: expected "
                        f"'RenderEngineVtk' or 'RenderEngineGl', got {kind!r}")
    params.default_clear_color = background if isinstance(params, RenderEngineVtkParams) else config.background
    return params


def world_lit(params) -> bool:
    """Whether every light of a render engine's parameters is fixed in the world (none set:
    Drake's headlight, which moves with the camera)."""
    return bool(params.lights) and all(light.frame == "world" for light in params.lights)


def _add_renderer(config: CameraConfig, scene_graph) -> bool:
    """The config's render engine in SceneGraph (once per renderer name), as ApplyCameraConfig
    makes it but lit by `scene_lights()` unless the config gives its own parameters; returns
    whether the engine's lights are fixed in the world (the first config of a name decides)."""
    params = _renderer_params(config)
    if not scene_graph.HasRenderer(config.renderer_name):
        engine = (MakeRenderEngineVtk if isinstance(params, RenderEngineVtkParams) else MakeRenderEngineGl)(params)
        scene_graph.AddRenderer(config.renderer_name, engine)
    return world_lit(params)


def _add_head_camera(config: CameraConfig, builder: DiagramBuilder, plant: MultibodyPlant, scene_graph,
                     *, max_boxes: int):
    """The head camera: a RoiRgbdCamera (systems/roi_rgbd_camera.py) on the config's frame,
    taking `max_boxes` boxes to render (the detector asks for one per tag)."""
    if not (config.rgb and config.depth):
        raise UserError(f"scenario: cameras[{HEAD_CAMERA!r}]: the tag camera needs rgb: true "
                        "and depth: true")
    if not config.fps > 0:
        raise UserError(f"scenario: cameras[{HEAD_CAMERA!r}].fps must be > 0, got {config.fps}")
    try:
        color_camera, depth_camera = config.MakeCameras()
        frame = GetScopedFrameByName(plant, config.X_PB.base_frame or "")
    except (RuntimeError, ValueError) as e:
        msg = " ".join(str(e).split())
        raise UserError(f"scenario: cameras[{HEAD_CAMERA!r}]: {msg}") from None
    aim = _add_renderer(config, scene_graph)
    X_PB = frame.GetFixedPoseInBodyFrame() @ config.X_PB.GetDeterministicValue()
    camera = builder.AddNamedSystem(f"rgbd_sensor_{HEAD_CAMERA}", RoiRgbdCamera(
        plant.GetBodyFrameIdOrThrow(frame.body().index()), X_PB, color_camera, depth_camera,
        aim=aim and config.X_BC.GetDeterministicValue().IsExactlyEqualTo(config.X_BD.GetDeterministicValue()),
        max_boxes=max_boxes))
    builder.Connect(scene_graph.get_query_output_port(), camera.GetInputPort("query_object"))
    return camera


def ApplySoftwareRenderThreads(scenario) -> None:
    """Sets Mesa's LP_NUM_THREADS from `scenario.software_render_threads` unless the user's
    environment sets it. Mesa reads it once, at the process's first render, so the first
    station built in a process decides; a GPU renderer ignores it. Why 0 by default: llvmpipe
    hands each frame's tiles to its threads and waits for them, which costs more than the
    few thousand pixels of a tracking window take to shade (docs/camera.md)."""
    if scenario.software_render_threads is not None:
        os.environ.setdefault("LP_NUM_THREADS", str(scenario.software_render_threads))


def ApplyHeadCamera(scenario, builder: DiagramBuilder, plant: MultibodyPlant, scene_graph) -> dict:
    """Adds the head camera (a RoiRgbdCamera that renders only the detector's region of
    interest) and, for every other scenario camera, Drake's RenderEngine + RgbdSensor;
    returns {camera name: sensor system}. No LCM: images stay in the diagram."""
    ApplySoftwareRenderThreads(scenario)
    if plant.HasModelInstanceNamed(HEAD_OPTICAL_FRAME.split("::")[0]):
        HideHeadShell(plant, scene_graph)
    sensors = {HEAD_CAMERA: _add_head_camera(head_camera_config(scenario), builder, plant, scene_graph,
                                             max_boxes=max(1, len(scenario.tags)))}
    for name, config in scenario.cameras.items():
        if name == HEAD_CAMERA:
            continue
        config = copy.deepcopy(config)
        config.name = name
        try:
            ApplyCameraConfig(config=config, builder=builder, plant=plant, scene_graph=scene_graph,
                              lcm=DrakeLcm("memq://null"))
        except (RuntimeError, ValueError) as e:
            msg = " ".join(str(e).split())
            raise UserError(f"scenario: cameras[{name!r}]: {msg}") from None
        sensors[name] = builder.GetMutableSubsystemByName(f"rgbd_sensor_{name}")
    return sensors


def ExportCameraPorts(builder: DiagramBuilder, sensors: dict) -> None:
    """Exports `<camera>.rgb_image` and `<camera>.depth_image` (32F) for each camera, and the
    head camera's `<camera>.region_of_interest` input (simulation only: what to render)."""
    for name, sensor in sensors.items():
        builder.ExportOutput(sensor.GetOutputPort("color_image"), f"{name}.rgb_image")
        builder.ExportOutput(sensor.GetOutputPort("depth_image_32f"), f"{name}.depth_image")
        if sensor.HasInputPort("region_of_interest"):
            builder.ExportInput(sensor.GetInputPort("region_of_interest"), f"{name}.region_of_interest")


def MakeTagDetector(scenario, *, max_tau: float | None = None, intrinsics=None):
    """The TagDetector of the scenario's tags and head camera, with its own robot-only plant
    (the controllers' model: camera → world from the estimated state, never ground truth).
    intrinsics: the camera's CameraInfo as the robot reports it (the camera-info channel,
    docs/hardware.md), or None for the scenario's camera config."""
    validate_tags(scenario)
    config = head_camera_config(scenario)
    if not (config.rgb and config.depth):
        raise UserError(f"scenario: cameras[{HEAD_CAMERA!r}]: the tag detector needs rgb: true "
                        "and depth: true")
    if not config.X_BC.GetDeterministicValue().IsExactlyEqualTo(config.X_BD.GetDeterministicValue()):
        raise UserError(f"scenario: cameras[{HEAD_CAMERA!r}]: X_BC and X_BD must be equal (the "
                        "detector needs depth registered to colour)")
    if not config.fps > 0:
        raise UserError(f"scenario: cameras[{HEAD_CAMERA!r}].fps must be > 0, got {config.fps}")
    plant = SharedControllerPlant(scenario)
    base = config.X_PB.base_frame or ""
    try:
        frame = GetScopedFrameByName(plant, base)
    except RuntimeError:
        raise UserError(f"scenario: cameras[{HEAD_CAMERA!r}].X_PB.base_frame {base!r} is not a "
                        "frame of the robot (the detector computes the camera pose from the "
                        "robot's kinematics)") from None
    X_FC = config.X_PB.GetDeterministicValue() @ config.X_BC.GetDeterministicValue()
    color_camera, depth_camera = config.MakeCameras()
    r = depth_camera.depth_range()
    return TagDetector(plant, frame, X_FC, intrinsics or color_camera.core().intrinsics(),
                       [(t.id, t.size) for t in scenario.tags], period=1.0 / scenario.tag_detection_rate,
                       max_tau=MAX_TAU if max_tau is None else max_tau,
                       depth_range=(r.min_depth(), r.max_depth()))


def AddTagDetector(builder: DiagramBuilder, station: Diagram, scenario, *, name: str = "tag_detector",
                   region_of_interest: bool = True, intrinsics=None):
    """Adds the TagDetector for the scenario's tags, wired to the station's head camera and
    estimated robot state (and, on the simulated station, its region of interest to the
    camera's `head_camera.region_of_interest`); returns it.

    .. pydrake_system::

        name: tag_detector
        input_ports:
        - color_image
        - depth_image
        - robot_state
        output_ports:
        - tag_<id>.pose
        - tag_<id>.tau
        - region_of_interest

    One `tag_<id>.pose` (7: world position, quaternion wxyz) and `tag_<id>.tau` (1: seconds
    since the tag was last seen) per scenario tag (docs/camera.md).

    Args:
        builder: the builder that already holds `station`.
        station: a MakeStation diagram, simulated or hardware.
        scenario: the task's scenario (its tags and head camera).
        name: the detector's system name.
        region_of_interest: False leaves the camera rendering whole frames (tests that move
            a tag anywhere between two frames).
        intrinsics: the camera's CameraInfo from the hardware station's camera-info channel,
            or None for the scenario's camera (MakeTagDetector).
    """
    detector = builder.AddNamedSystem(name, MakeTagDetector(scenario, intrinsics=intrinsics))
    builder.Connect(station.GetOutputPort(f"{HEAD_CAMERA}.rgb_image"),
                    detector.GetInputPort("color_image"))
    builder.Connect(station.GetOutputPort(f"{HEAD_CAMERA}.depth_image"),
                    detector.GetInputPort("depth_image"))
    builder.Connect(station.GetOutputPort("robot.state_estimated"),
                    detector.GetInputPort("robot_state"))
    roi = f"{HEAD_CAMERA}.region_of_interest"
    if region_of_interest and station.HasInputPort(roi):  # simulation: render only what the detector reads
        builder.Connect(detector.GetOutputPort("region_of_interest"), station.GetInputPort(roi))
    return detector

"""`run.py bench camera`: accuracy, detection rate, speed and occlusion of the tag camera.

1. Sweep: a 10 cm tag on a plate (a free body posed in the context) in front of the head
   camera of the standing robot, at `placements` random poses 0.6–2.0 m from the camera,
   fully in view (corners ≥ 8 px inside the image), facing it within 50°, unoccluded
   (checked against the rendered depth), any in-plane rotation. Each placement is seen in
   two frames, as the closed loop sees a tag: an acquisition frame (the tag never seen
   before: the whole 640×480 frame is rendered and searched; search_ms_per_frame), then a
   tracking frame (only the box around the tag's last pose is rendered and read, as in every
   later frame of the loop). Accuracy and ms_per_frame = render + detection are the
   tracking frame's; errors are against the tag's true world pose.
2. Occlusion: the reach task's station in closed loop (posture hold); the left arm is
   commanded in front of the camera's view of the platform tag and back. τ_tag must grow
   while the tag is hidden and reset on re-detection.
"""
from __future__ import annotations

import dataclasses
import os
import sys
import time

import cv2
import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import GetScopedFrameByName
from pydrake.solvers import Solve
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from tqdm import tqdm

from common import timing
from common import random_streams, signals
from common.errors import UserError
from diagrams.camera import (AddTagDetector, HEAD_CAMERA, head_camera_config,
                             tag_frame_offset)
from diagrams.loop_builder import holding_command
from diagrams.scenario import Scenario, load_scenario
from diagrams.station import MakeControllerPlant, MakeStation, station_plant
from systems.apriltag import QUAD_HALF
from systems.robot_model import JOINTS
from systems.pinhole import intrinsics_matrix
from systems.tag_detector import detect_tags, vector_to_pose

BENCH_TAG_ID = 0
BENCH_TAG_SIZE = 0.10
DIST_RANGE = (0.6, 2.0)
MAX_VIEW_ANGLE_DEG = 50.0
EDGE_MARGIN_PX = 8
# Depth noise of the robustness figures (the rendered depth is exact): σ = 1.5 mm at 1 m,
# growing with the square of the distance (time-of-flight cameras of the Femto Bolt class).
DEPTH_NOISE_AT_1M = 0.0015

_BENCH_YAML = f"""
task: reach
directives:
- add_model:
    name: floor
    file: package://multisupport_models/scenes/floor.sdf
- add_weld:
    parent: world
    child: floor::floor
- add_model:
    name: tag_plate
    file: package://multisupport_models/scenes/tag_plate.sdf
tags:
- id: {BENCH_TAG_ID}
  frame: tag_plate::tag_site
  size: {BENCH_TAG_SIZE}
"""


def renderer_description(config) -> str:
    """The head camera's render engine, as the figures report it (e.g. "RenderEngineVtk")."""
    kind = config.renderer_class
    if isinstance(kind, str):
        return kind or "RenderEngineVtk"
    backend = getattr(kind, "backend", "")
    return type(kind).__name__.replace("Params", "") + (f" ({backend})" if backend else "")


def bench_scenario() -> Scenario:
    return yaml_load_typed(schema=Scenario, data=_BENCH_YAML)


def _rotation_error_deg(R_a: RotationMatrix, R_b: RotationMatrix) -> float:
    return float(np.degrees((R_a.inverse() @ R_b).ToAngleAxis().angle()))


def _build(scenario):
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario))
    detector = AddTagDetector(builder, station, scenario)
    return builder, station, detector


def _sample_placement(rng, K, width, height, X_WC: RigidTransform):
    """A random tag pose X_CT (in view, facing the camera) whose quad stays above the floor."""
    half_quad = QUAD_HALF * BENCH_TAG_SIZE
    quad = np.array([[sx * half_quad, sy * half_quad, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    for _ in range(1000):
        d = rng.uniform(*DIST_RANGE)
        u, v = rng.uniform([0, 0], [width - 1, height - 1])
        ray = np.linalg.solve(K, [u, v, 1.0])
        ray /= np.linalg.norm(ray)
        p = d * ray
        # Normal towards the camera, tilted by up to MAX_VIEW_ANGLE_DEG about a random axis.
        tilt = np.radians(rng.uniform(0.0, MAX_VIEW_ANGLE_DEG))
        axis = np.cross(ray, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        n = RotationMatrix(AngleAxis(tilt, axis)) @ (-ray)
        R = RotationMatrix.MakeFromOneVector(n, 2) @ RotationMatrix.MakeZRotation(rng.uniform(0, 2 * np.pi))
        X_CT = RigidTransform(R, p)
        corners_C = np.array([X_CT @ c for c in quad])
        if np.any(corners_C[:, 2] < 0.3):
            continue
        px = (K @ corners_C.T).T
        px = px[:, :2] / px[:, 2:]
        if np.any(px < EDGE_MARGIN_PX) or np.any(px[:, 0] > width - 1 - EDGE_MARGIN_PX) or \
                np.any(px[:, 1] > height - 1 - EDGE_MARGIN_PX):
            continue
        X_WT = X_WC @ X_CT
        corners_W = np.array([X_WT @ c for c in quad])
        if np.any(corners_W[:, 2] < 0.03) or np.any(corners_W[:, 0] < 0.15):
            continue  # under the floor, or inside the robot
        return X_CT
    raise RuntimeError("no valid tag placement found")


@dataclasses.dataclass
class _SweepRig:
    """The sweep's standing robot and tag plate, with the contexts and ports it reads."""

    context: object
    plant: object
    pc: object          # the plant's context
    dc: object          # the detector's context
    sc: object          # the station's context
    detector: object
    plate: object       # the tag plate's body
    info: object        # the colour camera's CameraInfo
    K: np.ndarray       # its intrinsics matrix
    X_WC: RigidTransform  # the camera's true pose (bench only: to place the tag in view)
    rgb_port: object
    depth_port: object
    pose_port: object
    tau_port: object
    unseen: np.ndarray  # the detector's state before any detection


def _sweep_rig(scenario) -> _SweepRig:
    builder, station, detector = _build(scenario)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant = station_plant(station)
    pc = plant.GetMyContextFromRoot(context)
    config = head_camera_config(scenario)
    color_camera, _ = config.MakeCameras()
    info = color_camera.core().intrinsics()
    X_WC = GetScopedFrameByName(plant, config.X_PB.base_frame).CalcPoseInWorld(pc) @ \
        config.X_PB.GetDeterministicValue() @ config.X_BC.GetDeterministicValue()
    return _SweepRig(
        context=context, plant=plant, pc=pc, dc=detector.GetMyContextFromRoot(context),
        sc=station.GetMyContextFromRoot(context), detector=detector,
        plate=plant.GetBodyByName("plate", plant.GetModelInstanceByName("tag_plate")),
        info=info, K=intrinsics_matrix(info), X_WC=X_WC,
        rgb_port=station.GetOutputPort(f"{HEAD_CAMERA}.rgb_image"),
        depth_port=station.GetOutputPort(f"{HEAD_CAMERA}.depth_image"),
        pose_port=detector.GetOutputPort(signals.tag_pose(BENCH_TAG_ID)),
        tau_port=detector.GetOutputPort(signals.tag_tau(BENCH_TAG_ID)),
        unseen=np.array(detector.CreateDefaultContext().get_discrete_state(0).value()))


def _detector_frame(rig: _SweepRig):
    """One camera frame as the simulator runs it: the detector's periodic update computed on
    the unchanged context (pulling its images renders them once, into the camera's output
    cache), then applied. Returns (wall s, cpu s, render s, rgb, depth): the frame's images as the
    detector read them (copies; the depth is rendered here, untimed, when the detector did not
    read it).

    ExecuteForcedEvents is not used: it marks the context's state-dependent values out of date
    before the update, so images rendered beforehand are rendered a second time inside it (the old
    bench counted that second render as detection: detect_ms 7 ms instead of ~1.5 ms)."""
    render0 = timing.totals().get("camera_render", (0.0, 0))[0]
    c0, t0 = time.process_time(), time.perf_counter()
    update = rig.detector.EvalUniquePeriodicDiscreteUpdate(rig.dc)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    render = timing.totals().get("camera_render", (0.0, 0))[0] - render0
    rgb = np.array(rig.rgb_port.Eval(rig.sc).data)
    depth = np.array(rig.depth_port.Eval(rig.sc).data[:, :, 0])
    rig.dc.SetDiscreteState(update)
    return wall, cpu, render, rgb, depth


def _see_placement(rig: _SweepRig, X_CT: RigidTransform, frames: int):
    """Poses the plate at X_CT and runs the acquisition frame, then the tracking frame.

    Returns (search s, render s, detect s, cpu s, rgb, depth): the wall seconds of the
    acquisition frame, of the tracking frame's render and detection, its CPU seconds, and
    the tracking frame's images."""
    X_WT = rig.X_WC @ X_CT
    rig.plant.SetFreeBodyPose(rig.pc, rig.plate, X_WT @ tag_frame_offset().inverse())
    # 1. acquisition: the tag was never seen, so the detector searches the whole frame
    rig.dc.get_mutable_discrete_state(0).SetFromVector(rig.unseen)
    # a new camera time per frame: τ = 0 iff this frame detected the tag
    rig.context.SetTime((frames + 1) * rig.detector.period)
    t_search = _detector_frame(rig)[0]
    # 2. tracking (the loop's usual frame): only the box around the tag is rendered and read
    rig.context.SetTime((frames + 2) * rig.detector.period)
    t_frame, cpu, t_render, rgb, depth = _detector_frame(rig)
    return t_search, t_render, t_frame - t_render, cpu, rgb, depth


def _occluded(rig: _SweepRig, X_CT: RigidTransform, depth) -> bool:
    """The robot's hands are at the image's bottom: the true depth at the tag's centre."""
    c = rig.K @ X_CT.translation()
    u, v = int(round(c[0] / c[2])), int(round(c[1] / c[2]))
    return not abs(float(depth[v, u]) - X_CT.translation()[2]) < 0.01


def _score(rig: _SweepRig, rng, X_CT: RigidTransform, rgb, depth, m: dict) -> None:
    """Appends the placement's errors to `m`: with noisy depth (camera frame; not timed) and,
    when the tracking frame detected the tag, the detector's (world frame)."""
    noisy = depth + (rng.normal(size=depth.shape) * DEPTH_NOISE_AT_1M * depth ** 2).astype(np.float32)
    found = detect_tags(rgb, noisy, rig.info, {BENCH_TAG_ID: BENCH_TAG_SIZE})
    if BENCH_TAG_ID in found:
        X = found[BENCH_TAG_ID].X_CT
        m["noisy_pos"].append(float(np.linalg.norm(X.translation() - X_CT.translation())))
        m["noisy_rot"].append(_rotation_error_deg(X.rotation(), X_CT.rotation()))
    m["dists"].append(float(np.linalg.norm(X_CT.translation())))
    if rig.tau_port.Eval(rig.dc)[0] == 0.0:
        X_WT = rig.X_WC @ X_CT
        X = vector_to_pose(rig.pose_port.Eval(rig.dc))
        m["pos_err"].append(float(np.linalg.norm(X.translation() - X_WT.translation())))
        m["rot_err"].append(_rotation_error_deg(X.rotation(), X_WT.rotation()))


def sweep(placements: int, seed: int = 0, progress: bool = True) -> dict:
    rig = _sweep_rig(bench_scenario())
    rng = random_streams.generator(seed, random_streams.SCENE)   # the placements are its scenes
    m = {k: [] for k in ("pos_err", "rot_err", "frame_ms", "render_ms", "detect_ms", "dists",
                         "cpu_ms", "noisy_pos", "noisy_rot", "search_ms")}
    occluded = 0
    # Warm up the renderer (first frame builds its pipelines).
    rig.depth_port.Eval(rig.sc), rig.rgb_port.Eval(rig.sc)
    bar = tqdm(total=placements, desc="camera sweep", unit="frame", file=sys.stderr,
               disable=not (progress and sys.stderr.isatty()))
    k = frames = 0
    while k < placements:
        X_CT = _sample_placement(rng, rig.K, rig.info.width(), rig.info.height(), rig.X_WC)
        t_search, t_render, t_detect, t_cpu, rgb, depth = _see_placement(rig, X_CT, frames)
        frames += 2
        if _occluded(rig, X_CT, depth):
            occluded += 1
            continue
        k += 1
        bar.update(1)
        m["search_ms"].append(1e3 * t_search)
        m["render_ms"].append(1e3 * t_render)
        m["detect_ms"].append(1e3 * t_detect)
        m["frame_ms"].append(1e3 * (t_render + t_detect))
        m["cpu_ms"].append(1e3 * t_cpu)
        _score(rig, rng, X_CT, rgb, depth, m)
    bar.close()
    return _sweep_figures(m, placements, occluded, rig.info)


def _sweep_figures(m: dict, placements: int, occluded: int, info) -> dict:
    pos_err, rot_err, frame_ms = np.array(m["pos_err"]), np.array(m["rot_err"]), m["frame_ms"]
    noisy_pos, noisy_rot, dists = m["noisy_pos"], m["noisy_rot"], m["dists"]
    return {
        "placements": placements,
        "detected": len(pos_err),
        "detect_rate": round(len(pos_err) / placements, 4),
        "pos_err_m_median": round(float(np.median(pos_err)), 5) if len(pos_err) else None,
        "pos_err_m_p90": round(float(np.percentile(pos_err, 90)), 5) if len(pos_err) else None,
        "rot_err_deg_median": round(float(np.median(rot_err)), 3) if len(rot_err) else None,
        "rot_err_deg_p90": round(float(np.percentile(rot_err, 90)), 3) if len(rot_err) else None,
        "ms_per_frame": round(float(np.median(frame_ms)), 2),
        "ms_per_frame_p10": round(float(np.percentile(frame_ms, 10)), 2),
        "render_ms": round(float(np.median(m["render_ms"])), 2),
        "detect_ms": round(float(np.median(m["detect_ms"])), 2),
        "search_ms_per_frame": round(float(np.median(m["search_ms"])), 2),
        "cpu_ms_per_frame": round(float(np.median(m["cpu_ms"])), 2),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "noisy_depth_sigma_at_1m_m": DEPTH_NOISE_AT_1M,
        "noisy_depth_pos_err_m_median": round(float(np.median(noisy_pos)), 5) if noisy_pos else None,
        "noisy_depth_rot_err_deg_median": round(float(np.median(noisy_rot)), 3) if noisy_rot else None,
        "noisy_depth_detect_rate": round(len(noisy_pos) / placements, 4),
        "distance_m_range": [round(min(dists), 3), round(max(dists), 3)],
        "resolution": [info.width(), info.height()],
        "renderer": renderer_description(head_camera_config(bench_scenario())),
        "rejected_occluded": occluded,
    }


def occluding_arm_command(scenario, q_robot: np.ndarray, hold: np.ndarray, target_W: np.ndarray) -> np.ndarray:
    """Joint commands: `hold` with the left arm (joints 1–4) placing the left palm at
    target_W (IK on the robot-only model at the robot positions q_robot)."""
    plant = MakeControllerPlant(scenario)
    robot = plant.GetModelInstanceByName("talos")
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, robot, q_robot)
    q0 = plant.GetPositions(ctx)
    ik = InverseKinematics(plant, with_joint_limits=True)
    q = ik.q()
    arm = [f"arm_left_{i}_joint" for i in range(1, 5)]
    free = {plant.GetJointByName(j).position_start() for j in arm}
    for i in range(plant.num_positions()):
        if i not in free:
            ik.prog().AddBoundingBoxConstraint(q0[i], q0[i], q[i])
    # The palm (gripper motors), not the tool point between the open fingers.
    palm = plant.GetFrameByName("gripper_left_base_link")
    ik.AddPositionCost(plant.world_frame(), target_W, palm, [0.0, 0.0, -0.03], np.eye(3))
    ik.prog().SetInitialGuess(q, q0)
    result = Solve(ik.prog())
    q_sol = result.GetSolution(q)
    plant.SetPositions(ctx, q_sol)
    cmd = np.array(hold, float)
    for j in arm:
        cmd[JOINTS.index(j)] = plant.GetJointByName(j).get_angle(ctx)
    return cmd


def occlusion_run(save_frame: str | None = None) -> dict:
    """Left hand in front of the reach tag for 2 s and back, in closed loop (posture hold).

    Returns {"seen", "hidden", "back": [(t, τ, pose 7)] per camera frame of each phase}."""
    scenario = load_scenario(task="reach")
    builder, station, detector = _build(scenario)
    plant = station_plant(station)
    hold = holding_command(plant, scenario)
    source = builder.AddNamedSystem("joint_command", ConstantVectorSource(hold))
    builder.Connect(source.get_output_port(), station.GetInputPort("robot.joint_position_command"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    context = sim.get_mutable_context()
    sim.Initialize()
    pc = plant.GetMyContextFromRoot(context)
    dc = detector.GetMyContextFromRoot(context)
    tag = scenario.tags[0]
    tau_port = detector.GetOutputPort(signals.tag_tau(tag.id))
    pose_port = detector.GetOutputPort(signals.tag_pose(tag.id))
    config = head_camera_config(scenario)
    X_WCam = GetScopedFrameByName(plant, config.X_PB.base_frame).CalcPoseInWorld(pc) @ \
        config.X_PB.GetDeterministicValue()
    p_tag = GetScopedFrameByName(plant, tag.frame).CalcPoseInWorld(pc).translation()
    p_cam = X_WCam.translation()
    target = p_cam + 0.40 * (p_tag - p_cam) / np.linalg.norm(p_tag - p_cam)
    q_robot = plant.GetPositions(pc, plant.GetModelInstanceByName("talos"))
    occlude = occluding_arm_command(scenario, q_robot, hold, target)

    def run(until, log):
        while context.get_time() < until - 1e-9:
            sim.AdvanceTo(min(until, context.get_time() + detector.period))
            log.append((context.get_time(), float(tau_port.Eval(dc)[0]), np.array(pose_port.Eval(dc))))

    seen, hidden, back = [], [], []
    run(0.5, seen)
    if save_frame:  # the whole view (the loop's camera renders only the detector's box)
        view = MakeStation(scenario)
        view_context = view.CreateDefaultContext()
        station_plant(view).SetPositions(station_plant(view).GetMyContextFromRoot(view_context),
                                         plant.GetPositions(pc))
        _save_png(view.GetOutputPort(f"{HEAD_CAMERA}.rgb_image").Eval(view_context), save_frame)
    source.get_mutable_source_value(source.GetMyContextFromRoot(context)).set_value(occlude)
    run(2.5, hidden)
    source.get_mutable_source_value(source.GetMyContextFromRoot(context)).set_value(hold)
    run(4.0, back)
    return {"seen": seen, "hidden": hidden, "back": back}


def occlusion_test(save_frame: str | None = None) -> dict:
    """Left hand in front of the reach tag and back; τ must grow while hidden, then reset."""
    logs = occlusion_run(save_frame)
    seen = [(t, tau) for t, tau, _ in logs["seen"]]
    hidden = [(t, tau) for t, tau, _ in logs["hidden"]]
    back = [(t, tau) for t, tau, _ in logs["back"]]
    hidden_tail = [tau for t, tau in hidden if t >= 1.5]
    growing = len(hidden_tail) > 2 and all(b > a for a, b in zip(hidden_tail, hidden_tail[1:]))
    ok = (seen[-1][1] < 0.1 and growing and hidden[-1][1] > 1.0 and back[-1][1] < 0.1)
    return {
        "occlusion_tau_ok": bool(ok),
        "occlusion_tau_before_s": round(seen[-1][1], 3),
        "occlusion_tau_hidden_max_s": round(max(tau for _, tau in hidden), 3),
        "occlusion_tau_after_s": round(back[-1][1], 3),
    }


def _save_png(image, path: str) -> None:
    rgb = np.array(image.data[:, :, :3], copy=True)
    if not cv2.imwrite(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise UserError(f"--save-frame: cannot write {path!r}")


def bench_camera(save_frame: str | None = None, placements: int = 60, seed: int = 0) -> dict:
    if placements < 1:
        raise UserError(f"--placements must be ≥ 1, got {placements}")
    if save_frame:
        parent = os.path.dirname(os.path.abspath(save_frame))
        if not os.path.isdir(parent):
            raise UserError(f"--save-frame: directory {parent!r} does not exist")
        if not save_frame.lower().endswith(".png"):
            raise UserError(f"--save-frame: {save_frame!r} must end in .png")
    figures = sweep(placements, seed)
    figures.update(occlusion_test(save_frame))
    if save_frame:
        figures["saved_frame"] = save_frame
    return figures

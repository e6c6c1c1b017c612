"""Typed scenarios: one YAML file per task, loaded with Drake's yaml_load_typed.

Mirrors Drake's examples/hardware_sim: a dataclass whose fields are other configs (Drake's
own where one exists), so a typo or a wrong type in the YAML is an error naming the field.
"""

import dataclasses as dc
import os
import typing

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import ModelDirective
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.sensors import CameraConfig
from pydrake.visualization import VisualizationConfig

from common import signals
from common.errors import UserError
from diagrams.tasks.dishwasher import DRAWER_CLOSED
from diagrams.tasks import get_task, task_names
from systems.apriltag import check_tag_id
from systems.robot_model import HALF_SITTING, JOINTS
from systems.seiko.params import SeikoParams

SCENARIO_DIR = os.path.join(os.path.dirname(__file__), "scenarios")


# The head RGB-D camera's name in `Scenario.cameras` and its default frame rate (a Femto
# Bolt-class camera; diagrams/camera.default_head_camera_config has the rest of it).
HEAD_CAMERA = "head_camera"
HEAD_CAMERA_FPS = 30.0


@dc.dataclass
class Range:
    """A uniform box: each coordinate drawn independently in [min, max]."""

    min: typing.List[float] = dc.field(default_factory=list)  # the lower corner, one entry per coordinate
    max: typing.List[float] = dc.field(default_factory=list)  # the upper corner, as many entries


@dc.dataclass
class PoseRandomization:
    """A planar offset (x, y, yaw_deg) added to a model's pose at each episode's start."""

    # Model instance whose pose is offset: its weld to the world, or its free body.
    model: str = ""
    # Offset range of the training data and of in-distribution evaluation.
    in_distribution: Range = dc.field(default_factory=Range)
    # Wider range of out-of-distribution evaluation; draws inside in_distribution are redrawn.
    out_of_distribution: typing.Optional[Range] = None


@dc.dataclass
class EffectorStart:
    """Where an effector's command starts, as an offset from its pose in the reset posture."""

    # Effector name (left_hand, right_hand).
    effector: str = ""
    # Offset range (dx, dy, dz) in the world frame, training / in-distribution.
    in_distribution: Range = dc.field(default_factory=Range)
    # Wider out-of-distribution range (draws inside in_distribution are redrawn).
    out_of_distribution: typing.Optional[Range] = None


@dc.dataclass
class RobotConfig:
    """The robot and how it starts."""

    # Model file of the robot.
    model: str = "package://multisupport_models/talos/talos.sdf"
    # Initial (and reset) joint positions in rad; joints not named start at 0.
    initial_posture: typing.Dict[str, float] = dc.field(default_factory=lambda: dict(HALF_SITTING))
    # Floating-base placement on the floor: x, y (m) and yaw (deg); height puts soles at z=0.
    base_xy_yaw: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])


@dc.dataclass
class TagConfig:
    """An AprilTag (36h11) attached to a frame of the scene."""

    # Tag id in the 36h11 family.
    id: int = 0
    # Scoped frame name the tag lies on, e.g. "reach_platforms::tag_site".
    frame: str = ""
    # Edge length of the black square (m).
    size: float = 0.10


@dc.dataclass
class DrawerDisturbance:
    """A scripted pull that reopens a closed drawer once (systems/drawer_disturbance.py)."""

    # Scoped name of the drawer's slide joint, e.g. "dishwasher::upper_drawer_slide".
    joint: str = ""
    # m: at or below this opening the drawer counts as closed; by default the task's own
    # threshold, so a drawer the trial counts as closed is one the pull reopens.
    closed_below: float = DRAWER_CLOSED
    # s the drawer stays closed before it is pulled open.
    after_closed_s: float = 3.0
    # s: with a value, the wait is drawn in [after_closed_s, this] per episode from its
    # disturbance stream (common/random_streams.py): recoveries from more states.
    after_closed_max_s: typing.Optional[float] = None
    # m: the opening the pull takes it back to.
    reopen_to: float = 0.15
    # m: with a value, the opening is drawn in [this, reopen_to] per episode from its
    # disturbance stream (after the wait): recoveries from a drawer barely or widely reopened.
    reopen_to_min: typing.Optional[float] = None
    # s the pull lasts before the hand lets go.
    duration_s: float = 1.5
    # N: the pull's largest force along the slide.
    max_force: float = 40.0


@dc.dataclass
class SeikoWeights:
    """SEIKO's cost weights for a task (systems/seiko/params.SeikoParams holds the
    defaults and the meaning of each); a task pins the weights its demonstrations used."""

    # per m^2, a free hand's position error
    w_hand_pos: float = SeikoParams.w_hand_pos
    # per rad^2, a free hand's orientation error
    w_hand_rot: float = SeikoParams.w_hand_rot
    # per rad^2 toward the reset posture: the arms' joints
    w_posture: float = SeikoParams.w_posture
    # ... the legs' joints
    w_posture_legs: float = SeikoParams.w_posture_legs
    # ... the torso's joints
    w_posture_torso: float = SeikoParams.w_posture_torso
    # per rad^2 of one tick's joint displacement
    w_velocity: float = SeikoParams.w_velocity
    # N, the normal force a supporting hand is planned toward
    hand_force_target: float = SeikoParams.hand_force_target


@dc.dataclass
class LcmChannels:
    """The LCM channel names of the hardware-interface station (docs/hardware.md §Channels)."""

    # Robot state estimate in (lcmt_robot_state, q:/v: named coordinates).
    state: str = "TALOS_STATE"
    # Joint position commands out (lcmt_robot_state, the 22 joints).
    command: str = "TALOS_COMMAND"
    # Force-torque sensors in (lcmt_robot_state, <effector>:<tx..fz>).
    wrenches: str = "TALOS_WRENCHES"
    # Head camera colour and depth in (lcmt_image_array; each image carries its capture time).
    camera: str = "HEAD_CAMERA"
    # Head camera intrinsics in (lcmt_robot_state: width, height, fx, fy, cx, cy).
    camera_info: str = "HEAD_CAMERA_INFO"
    # Emergency stop in (lcmt_robot_state, entry "estop" >= 0.5 freezes the command).
    estop: str = "TALOS_ESTOP"


@dc.dataclass
class HardwareConfig:
    """The hardware-interface station's rates and safety limits (docs/hardware.md §Safety)."""

    # LCM channel names.
    channels: LcmChannels = dc.field(default_factory=LcmChannels)
    # s: SEIKO's tick and the command publish period on the robot (500 Hz, paper §III).
    control_period: float = 0.002
    # s: a state older than this (receipt clock, utime) trips the watchdog (the command is held).
    max_state_age: float = 0.05
    # rad/s: the final joint command moves at most this fast, every joint (lower it for bring-up).
    max_joint_speed: float = 2.0
    # Each joint's command speed limit: this fraction of the model's (at most max_joint_speed).
    velocity_scale: float = 0.3
    # Each joint's command acceleration limit: this fraction of what its effort limit gives it
    # at the measured posture, feet on the ground (diagrams/hardware_station.joint_rate_limits).
    acceleration_scale: float = 1.0
    # rad: a command this far from the measured joint ...
    following_error: float = 0.25
    # s: ... for this long trips the command guard.
    following_error_time: float = 0.2
    # s: the simulated driver holds the measured posture after this long without a valid command.
    driver_command_timeout: float = 0.02
    # rad: the final joint command stays this far inside the model's joint limits.
    joint_limit_margin: float = 0.01
    # s (wall clock): how long `run.py hardware` waits for the first state and camera info.
    first_message_timeout: float = 5.0
    # s: the simulated driver's state and wrench publish period (its plant step if 0).
    driver_state_period: float = 0.0


@dc.dataclass
class Scenario:
    """Everything needed to build and run one task's station."""

    # Task name, one of the registry's (diagrams/tasks/).
    task: str = "reach"
    # Seed of the initial-state randomisation (overridden by --seed).
    random_seed: int = 0
    # Which initial-state ranges to draw from: "in" or "out" (of distribution).
    distribution: str = "in"
    # Default length of a run in simulated seconds.
    simulation_duration: float = 10.0
    # Drake's plant settings: time step, contact model and solver. 8 ms holds the stand's and
    # SEIKO's physical figures and halves the loop's cost (docs/performance.md; was 4 ms).
    plant_config: MultibodyPlantConfig = dc.field(default_factory=lambda: MultibodyPlantConfig(
        time_step=0.008, contact_model="hydroelastic_with_fallback",
        discrete_contact_approximation="lagged"))
    # The robot model and its initial state.
    robot: RobotConfig = dc.field(default_factory=RobotConfig)
    # Initial positions of the scene's joints (e.g. how far each drawer is open), by name.
    scene_joint_positions: typing.Dict[str, float] = dc.field(default_factory=dict)
    # Scene models (Drake model directives), added after the robot.
    directives: typing.List[ModelDirective] = dc.field(default_factory=list)
    # Randomised model poses.
    randomization: typing.List[PoseRandomization] = dc.field(default_factory=list)
    # Randomised start of the effector commands.
    effector_start: typing.List[EffectorStart] = dc.field(default_factory=list)
    # Fiducial markers seen by the head camera.
    tags: typing.List[TagConfig] = dc.field(default_factory=list)
    # Cameras by name (the head RGB-D camera).
    cameras: typing.Dict[str, CameraConfig] = dc.field(default_factory=dict)
    # Hz: how often the tag detector reads the head camera, at most the camera's fps (the
    # camera streams on; in simulation it renders only the frames the detector reads). The
    # paper gives no rate; docs/camera.md §Detection rate says why 10 Hz.
    tag_detection_rate: float = 10.0
    # Rasterizer threads of Mesa's llvmpipe (LP_NUM_THREADS) when the cameras render in
    # software: 0 renders in the calling thread, fastest for a tracking window of a few
    # thousand pixels; null keeps Mesa's default (a thread per core), faster for frame-sized
    # windows. A process-wide setting; docs/camera.md §Rendering only what the detector reads.
    software_render_threads: typing.Optional[int] = 0
    # LCM URL of the hardware-interface station (tests use "memq://").
    lcm_url: str = "udpm://239.255.76.67:7667?ttl=0"
    # Channels, rates and safety limits of the hardware-interface station.
    hardware: HardwareConfig = dc.field(default_factory=HardwareConfig)
    # Meshcat visualisation settings.
    visualization: VisualizationConfig = dc.field(default_factory=VisualizationConfig)
    # SEIKO's cost weights.
    seiko: SeikoWeights = dc.field(default_factory=SeikoWeights)
    # Scripted pulls that reopen closed drawers (simulation only; the disturbance trial).
    disturbances: typing.List[DrawerDisturbance] = dc.field(default_factory=list)


def scenario_path(task: str) -> str:
    """The task's own scenario file (diagrams/scenarios/<task>.yaml)."""
    return os.path.join(SCENARIO_DIR, f"{get_task(task).name}.yaml")


def load_scenario(*, task: typing.Optional[str] = None, filename: typing.Optional[str] = None) -> Scenario:
    """Loads a scenario YAML (`filename`, else the task's own); errors name the file and the
    offending field. With both, the file must be a scenario of `task`."""
    filename = filename or scenario_path(task)
    if not os.path.isfile(filename):
        raise UserError(f"scenario file {filename!r} not found")
    try:
        scenario = yaml_load_typed(schema=Scenario, filename=filename)
    except Exception as e:
        msg = " ".join(str(e).split())
        field = _failing_field(filename)
        where = f" (field {field!r})" if field else ""
        raise UserError(f"scenario file {filename!r} is malformed{where}: {msg}") from None
    validate_scenario(scenario, filename)
    if task is not None and scenario.task != get_task(task).name:
        # a variant file (--scenario) is of the task it is run for, never another's
        raise UserError(f"--scenario {filename!r} is a {scenario.task!r} scenario; expected "
                        f"one of task {get_task(task).name!r}")
    return scenario


def _failing_field(filename: str) -> typing.Optional[str]:
    """The top-level field that fails to load on its own (Drake's type errors name no field)."""
    try:
        with open(filename) as f:
            raw = yaml.safe_load(f)
    except Exception:
        return None  # a YAML syntax error: its message already names line and column
    if not isinstance(raw, dict):
        return None
    for key, value in raw.items():
        try:
            yaml_load_typed(schema=Scenario, data=yaml.safe_dump({key: value}))
        except Exception:
            return str(key)
    return None


# A day of simulated time: no run of this project is longer (31 simulated years were once
# accepted), and the per-step limits below keep Drake's plant from being built on nonsense.
MAX_DURATION_S = 86_400.0
MAX_TIME_STEP_S = 0.1
START_EFFECTORS = signals.HANDS   # the effectors whose command start may be drawn


def _finite(where: str, field: str, values) -> None:
    v = np.asarray(values, float)
    if not np.all(np.isfinite(v)):
        raise UserError(f"{where}: {field} holds NaN or inf ({list(np.ravel(v))}): expected finite numbers")


def _check_range(where: str, field: str, rng: Range, *, inner: typing.Optional[Range] = None) -> None:
    """3 finite values in min and max, min ≤ max, and an outer range that holds the inner."""
    if len(rng.min) != 3 or len(rng.max) != 3:
        raise UserError(f"{where}: {field} needs 3 values in min and max, got {len(rng.min)} and {len(rng.max)}")
    _finite(where, f"{field}.min", rng.min)
    _finite(where, f"{field}.max", rng.max)
    lo, hi = np.asarray(rng.min, float), np.asarray(rng.max, float)
    if np.any(lo > hi):
        raise UserError(f"{where}: {field}: min {list(lo)} exceeds max {list(hi)} (expected min ≤ max "
                        "in every coordinate)")
    if inner is not None and (np.any(lo > np.asarray(inner.min, float)) or np.any(hi < np.asarray(inner.max, float))):
        raise UserError(f"{where}: {field} [{list(lo)}, {list(hi)}] does not hold in_distribution "
                        f"[{inner.min}, {inner.max}] (out of distribution widens the range)")


def _validate_ranges(s: Scenario, where: str) -> None:
    for r in s.randomization:
        _check_range(where, f"randomization of {r.model!r}: in_distribution (x, y, yaw_deg)", r.in_distribution)
        if r.out_of_distribution is not None:
            _check_range(where, f"randomization of {r.model!r}: out_of_distribution", r.out_of_distribution,
                         inner=r.in_distribution)
    for e in s.effector_start:
        if e.effector not in START_EFFECTORS:
            raise UserError(f"{where}: effector_start names effector {e.effector!r}: expected one of "
                            f"{', '.join(START_EFFECTORS)}")
        _check_range(where, f"effector_start of {e.effector!r}: in_distribution (dx, dy, dz)", e.in_distribution)
        if e.out_of_distribution is not None:
            _check_range(where, f"effector_start of {e.effector!r}: out_of_distribution", e.out_of_distribution,
                         inner=e.in_distribution)


def _validate_plant_and_robot(s: Scenario, where: str) -> None:
    step = s.plant_config.time_step
    if not (np.isfinite(step) and 0 < step <= MAX_TIME_STEP_S):
        raise UserError(f"{where}: plant_config.time_step must be in (0, {MAX_TIME_STEP_S}] s, got {step}")
    unknown = sorted(set(s.robot.initial_posture) - set(JOINTS))
    if unknown:
        raise UserError(f"{where}: robot.initial_posture names unknown joints {unknown}; "
                        f"expected names among the 22 controlled joints, e.g. {JOINTS[0]!r}")
    _finite(where, "robot.initial_posture", list(s.robot.initial_posture.values()))
    if len(s.robot.base_xy_yaw) != 3:
        raise UserError(f"{where}: robot.base_xy_yaw needs 3 values (x, y, yaw_deg), got "
                        f"{len(s.robot.base_xy_yaw)}")
    _finite(where, "robot.base_xy_yaw", s.robot.base_xy_yaw)
    _finite(where, "scene_joint_positions", list(s.scene_joint_positions.values()))
    for name, value in dc.asdict(s.seiko).items():
        if not (np.isfinite(value) and value >= 0):
            raise UserError(f"{where}: seiko.{name} must be a finite number ≥ 0, got {value}")


def _validate_directives(s: Scenario, where: str) -> None:
    """Every weld's pose finite (Drake aborts on a NaN pose, after the simulation started)."""
    for k, d in enumerate(s.directives):
        if d.add_weld is None or d.add_weld.X_PC is None:
            continue
        X = d.add_weld.X_PC
        values = list(X.translation)
        rot = getattr(X.rotation, "value", None)
        for attr in ("deg", "angle_deg", "axis"):
            values += list(np.ravel(getattr(rot, attr, [])))
        if not np.all(np.isfinite(np.asarray(values, float))):
            raise UserError(f"{where}: directives[{k}] (add_weld {d.add_weld.child!r}): X_PC holds NaN "
                            "or inf: expected a finite pose")


def validate_scenario(s: Scenario, where: str = "scenario") -> None:
    """Every field, before anything is built: a bad value is an error naming the field."""
    if s.task not in task_names():
        raise UserError(f"{where}: task {s.task!r} is not one of {', '.join(task_names())}")
    if s.distribution not in ("in", "out"):
        raise UserError(f"{where}: distribution {s.distribution!r} must be 'in' or 'out'")
    if not (np.isfinite(s.simulation_duration) and 0 < s.simulation_duration <= MAX_DURATION_S):
        raise UserError(f"{where}: simulation_duration must be a number of seconds in (0, "
                        f"{MAX_DURATION_S:.0f}] (a day), got {s.simulation_duration}")
    _validate_plant_and_robot(s, where)
    _validate_directives(s, where)
    check_randomized_models(s, scene_models(s), where)
    _validate_ranges(s, where)
    if s.software_render_threads is not None and s.software_render_threads < 0:
        raise UserError(f"{where}: software_render_threads must be an integer >= 0 or null "
                        f"(Mesa's default), got {s.software_render_threads}")
    if not (np.isfinite(s.tag_detection_rate) and s.tag_detection_rate > 0):
        raise UserError(f"{where}: tag_detection_rate must be a rate in Hz > 0, got "
                        f"{s.tag_detection_rate}")
    fps = s.cameras[HEAD_CAMERA].fps if HEAD_CAMERA in s.cameras else HEAD_CAMERA_FPS
    if not s.tag_detection_rate <= fps:
        raise UserError(f"{where}: tag_detection_rate {s.tag_detection_rate} Hz: expected at most "
                        f"the head camera's fps ({fps} Hz); the detector reads its frames")
    validate_tags(s, where)
    validate_hardware(s.hardware, where)
    validate_disturbances(s.disturbances, where)


def validate_disturbances(pulls: typing.List[DrawerDisturbance], where: str = "scenario") -> None:
    """Scoped joint names; positive, finite times and forces (the joints exist: the station)."""
    for k, d in enumerate(pulls):
        if "::" not in d.joint:
            raise UserError(f"{where}: disturbances[{k}].joint {d.joint!r}: expected a scoped "
                            "slide joint name 'model::joint'")
        for field in ("after_closed_s", "duration_s", "max_force", "reopen_to", "closed_below"):
            value = getattr(d, field)
            if not (np.isfinite(value) and value > 0):
                raise UserError(f"{where}: disturbances[{k}].{field} must be a finite number > 0, got {value}")
        top = d.after_closed_max_s
        if top is not None and not (np.isfinite(top) and top >= d.after_closed_s):
            raise UserError(f"{where}: disturbances[{k}].after_closed_max_s {top}: expected a finite "
                            f"number of seconds ≥ after_closed_s ({d.after_closed_s})")
        low = d.reopen_to_min
        if low is not None and not (np.isfinite(low) and d.closed_below < low <= d.reopen_to):
            raise UserError(f"{where}: disturbances[{k}].reopen_to_min {low}: expected a finite opening in m "
                            f"above closed_below ({d.closed_below}) and at most reopen_to ({d.reopen_to})")


def validate_hardware(h: HardwareConfig, where: str = "scenario") -> None:
    """Channel names non-empty and distinct, rates and limits positive and finite."""
    names = dc.asdict(h.channels)
    for field, name in names.items():
        if not isinstance(name, str) or not name.strip():
            raise UserError(f"{where}: hardware.channels.{field} must be a non-empty channel name, got {name!r}")
    if len(set(names.values())) != len(names):
        raise UserError(f"{where}: hardware.channels must be distinct, got {names}")
    for field in ("control_period", "max_state_age", "max_joint_speed", "first_message_timeout",
                  "following_error", "following_error_time", "driver_command_timeout"):
        value = getattr(h, field)
        if not (np.isfinite(value) and value > 0):
            raise UserError(f"{where}: hardware.{field} must be a finite number > 0, got {value}")
    for field in ("velocity_scale", "acceleration_scale"):
        if not (np.isfinite(getattr(h, field)) and 0 < getattr(h, field) <= 1):
            raise UserError(f"{where}: hardware.{field} must be in (0, 1], got {getattr(h, field)}")
    if not (np.isfinite(h.joint_limit_margin) and h.joint_limit_margin >= 0):
        raise UserError(f"{where}: hardware.joint_limit_margin must be >= 0 rad, got {h.joint_limit_margin}")
    if not (np.isfinite(h.driver_state_period) and h.driver_state_period >= 0):
        raise UserError(f"{where}: hardware.driver_state_period must be >= 0 s, got {h.driver_state_period}")


def validate_tags(scenario: Scenario, where: str = "scenario") -> None:
    """Tag ids in the 36h11 family and unique, sizes > 0; errors name the scenario field."""
    seen = set()
    for k, tag in enumerate(scenario.tags):
        field = f"{where}: tags[{k}].id"
        try:
            tag_id = check_tag_id(tag.id, field)
        except ValueError as e:
            raise UserError(str(e)) from None
        if tag_id in seen:
            raise UserError(f"{field}: tag id {tag_id} is declared twice (ids must be unique)")
        seen.add(tag_id)
        if not (np.isfinite(tag.size) and tag.size > 0):
            raise UserError(f"{where}: tags[{k}].size must be a finite number > 0 m, got {tag.size}")
        if "::" not in tag.frame:
            raise UserError(f"{where}: tags[{k}].frame {tag.frame!r} must be a scoped frame "
                            "name 'model::frame'")


def tag_ids(scenario: Scenario) -> typing.List[int]:
    """The scenario's tag ids, in its order (the loop, the commanders, collect)."""
    return [t.id for t in scenario.tags]


def scene_models(s: Scenario) -> typing.Optional[typing.Set[str]]:
    """Names of the models the directives add; None when nested directives may add more."""
    if any(d.add_directives is not None for d in s.directives):
        return None
    names = {d.add_model.name for d in s.directives if d.add_model is not None}
    return names | {d.add_model_instance.name for d in s.directives
                    if d.add_model_instance is not None}


def check_randomized_models(s: Scenario, models: typing.Optional[typing.Collection[str]],
                            where: str = "scenario") -> None:
    """A randomised model that is not in the scene would be ignored: refuse it instead."""
    if models is None:
        return
    for r in s.randomization:
        if r.model not in models:
            raise UserError(f"{where}: randomization names model {r.model!r}, which is not in "
                            f"the scene: expected one of {sorted(models)}")


def draw(rng: np.random.Generator, *, inner: Range, outer: typing.Optional[Range], distribution: str) -> np.ndarray:
    """One draw from `inner`, or from `outer` excluding `inner` (out of distribution)."""
    lo, hi = np.asarray(inner.min, float), np.asarray(inner.max, float)
    if distribution == "in" or outer is None:
        return rng.uniform(lo, hi)
    olo, ohi = np.asarray(outer.min, float), np.asarray(outer.max, float)
    for _ in range(10000):
        x = rng.uniform(olo, ohi)
        if np.any((x < lo) | (x > hi)):
            return x
    raise UserError("out_of_distribution range does not extend beyond in_distribution")


def apply_planar_offset(X: RigidTransform, xy_yaw) -> RigidTransform:
    """X moved by (dx, dy) in the world and turned by yaw about its own vertical axis."""
    R = RollPitchYaw(0, 0, np.deg2rad(xy_yaw[2])).ToRotationMatrix()
    return RigidTransform(R @ X.rotation(), X.translation() + [xy_yaw[0], xy_yaw[1], 0.0])

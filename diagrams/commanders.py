"""Commanders: who decides the effector commands of a loop (diagrams/loop_builder.py).

- `velocity_commander(make_source)`: a velocity source (a teleop device, `device_source`, or
  the scripted demonstrator) integrated into pose commands — teleoperation and demonstrations;
- `policy_commander(policy)`: the policy runner and the stitcher — autonomous mode;
- `shared_commander(policy, make_source)`: both, the operator's effectors from the source,
  the others (contacts included) from the policy — shared autonomy;
- `pose_commander()`: held pose and contact commands that a script sets between steps
  (`Commands.systems["source"].set_pose`): scripted checks and environments stepped from
  outside.
"""
from __future__ import annotations

from common import signals
from common.errors import UserError
from diagrams.loop_builder import Commands, LoopParts
from diagrams.scenario import tag_ids
from policies import stitching as S
from systems.policy_runner import PolicyRunner
from systems.pose_command_source import PoseCommandSource
from systems.robot_model import CONTACT_EFFECTORS, HAND_EFFECTORS
from systems.shared_autonomy_mixer import SharedAutonomyMixer
from systems.trajectory_stitcher import TrajectoryStitcher
from systems.velocity_integrator import VelocityCommandIntegrator, pose_to_vector

# The teleop devices of `run.py sim --device` (docs/architecture.md §Data flow, step 1).
DEVICES = ("keyboard", "gamepad", "spacemouse")


def device_reader(device: str, meshcat=None):
    """The raw reading of a teleop device, made once per run (it adds the Meshcat buttons,
    opens the SpaceMice): the `reader` that device_source's systems call every tick."""
    if device == "keyboard":
        from systems.meshcat_teleop import meshcat_clicks

        return meshcat_clicks(meshcat)
    if device == "gamepad":
        return meshcat.GetGamepad
    if device == "spacemouse":
        from systems.spacemouse_teleop import open_devices

        return open_devices()
    raise UserError(f"--device {device!r}: expected one of {', '.join(DEVICES)}")


def device_source(device: str, reader):
    """make_source for velocity_commander / shared_commander: the LeafSystem of `device`
    (systems/meshcat_teleop.py, gamepad_teleop.py, spacemouse_teleop.py) reading `reader`
    (device_reader, or synthetic readings in tests). Every device has the same ports."""
    from systems.gamepad_teleop import GamepadTeleop
    from systems.meshcat_teleop import MeshcatTeleop
    from systems.spacemouse_teleop import SpaceMouseTeleop

    make = {"keyboard": lambda: MeshcatTeleop(read_clicks=reader),
            "gamepad": lambda: GamepadTeleop(reader),
            "spacemouse": lambda: SpaceMouseTeleop(reader)}
    if device not in make:
        raise UserError(f"--device {device!r}: expected one of {', '.join(DEVICES)}")

    def add(builder, parts, integrator):
        return builder.AddNamedSystem("teleop_device", make[device]())
    return add


def velocity_signals() -> list:
    """The signals a velocity source adds to the record (every velocity commander's)."""
    return ([signals.velocity_command(h) for h in HAND_EFFECTORS]
            + [signals.contact_request(e) for e in CONTACT_EFFECTORS])


def _add_velocity_source(builder, parts: LoopParts, make_source):
    integ = builder.AddNamedSystem("command_integrator", VelocityCommandIntegrator(
        initial_poses=parts.start_poses, contact_effectors=CONTACT_EFFECTORS))
    source = make_source(builder, parts, integ)
    for hand in HAND_EFFECTORS:
        builder.Connect(source.GetOutputPort(signals.velocity_command(hand)), integ.GetInputPort(signals.velocity_command(hand)))
    for eff in CONTACT_EFFECTORS:
        builder.Connect(source.GetOutputPort(signals.contact_request(eff)), integ.GetInputPort(signals.contact_request(eff)))
    record = {name: source.GetOutputPort(name) for name in velocity_signals()}
    return source, integ, record


def velocity_commander(make_source):
    """`make_source(builder, parts, integrator)` adds a system with <hand>.velocity_command
    and <eff>.contact_request outputs (and optionally `done`); it may read the integrator's
    pose commands, as an operator sees where the hand is told to go."""

    def add(builder, parts: LoopParts) -> Commands:
        source, integ, record = _add_velocity_source(builder, parts, make_source)
        done = source.GetOutputPort("done") if source.HasOutputPort("done") else None
        return Commands(pose={h: integ.GetOutputPort(signals.pose_command(h)) for h in HAND_EFFECTORS},
                        contact={e: integ.GetOutputPort(signals.contact_command(e)) for e in CONTACT_EFFECTORS},
                        record=record, done=done, systems={"source": source, "integrator": integ})
    return add


def pose_commander():
    """Held commands, starting at the loop's start poses with every contact off; a script
    sets them in the root context between simulation steps."""

    def add(builder, parts: LoopParts) -> Commands:
        source = builder.AddNamedSystem("pose_source", PoseCommandSource(
            {h: pose_to_vector(X) for h, X in parts.start_poses.items()}))
        return Commands(pose={h: source.GetOutputPort(signals.pose_command(h)) for h in HAND_EFFECTORS},
                        contact={e: source.GetOutputPort(signals.contact_command(e)) for e in CONTACT_EFFECTORS},
                        systems={"source": source})
    return add


def _add_policy(builder, parts: LoopParts, policy, *, hysteresis, realtime, latency=None):
    runner = builder.AddNamedSystem("policy", PolicyRunner(policy, tag_ids=tag_ids(parts.scenario),
                                                           realtime=realtime, latency=latency))
    stitcher = builder.AddNamedSystem("stitcher", TrajectoryStitcher(
        initial_poses={h: pose_to_vector(X) for h, X in parts.start_poses.items()}, hysteresis=hysteresis))
    builder.Connect(runner.GetOutputPort("trajectory"), stitcher.GetInputPort("trajectory"))
    for tid in tag_ids(parts.scenario):
        for sig in ("pose", "tau"):
            builder.Connect(parts.detector.GetOutputPort(f"tag_{tid}.{sig}"), runner.GetInputPort(f"tag_{tid}.{sig}"))
    for eff in CONTACT_EFFECTORS:
        builder.Connect(parts.timers[eff].get_output_port(), runner.GetInputPort(signals.tau(eff)))
        builder.Connect(parts.timers[eff].get_output_port(), stitcher.GetInputPort(signals.tau(eff)))
    record = {f"{e}.gamma": stitcher.GetOutputPort(f"{e}.gamma") for e in CONTACT_EFFECTORS}
    record["policy.inference_ms"] = runner.GetOutputPort("inference_ms")
    record["policy.rejected_trajectories"] = stitcher.GetOutputPort("rejected_trajectories")
    return runner, stitcher, record


def _feed_back(builder, runner, pose: dict, contact: dict):
    """The policy's state is built from the commands actually sent (paper §III-A)."""
    for hand in HAND_EFFECTORS:
        builder.Connect(pose[hand], runner.GetInputPort(signals.pose_command(hand)))
    for eff in CONTACT_EFFECTORS:
        builder.Connect(contact[eff], runner.GetInputPort(signals.contact_command(eff)))


def policy_commander(policy, *, hysteresis: S.ContactHysteresis | None = None, realtime: bool = False,
                     latency: float | None = None):
    """`latency`: a fixed simulated inference latency (s), for exactly repeatable trials;
    None takes the measured compute time (systems/policy_runner.py)."""
    def add(builder, parts: LoopParts) -> Commands:
        runner, stitcher, record = _add_policy(builder, parts, policy, hysteresis=hysteresis,
                                               realtime=realtime, latency=latency)
        pose = {h: stitcher.GetOutputPort(signals.pose_command(h)) for h in HAND_EFFECTORS}
        contact = {e: stitcher.GetOutputPort(signals.contact_command(e)) for e in CONTACT_EFFECTORS}
        _feed_back(builder, runner, pose, contact)
        return Commands(pose=pose, contact=contact, record=record,
                        systems={"policy": runner, "stitcher": stitcher})
    return add


def shared_commander(policy, make_source, *, operator_effectors=signals.OPERATOR_HANDS,
                     hysteresis: S.ContactHysteresis | None = None, realtime: bool = False,
                     latency: float | None = None):
    def add(builder, parts: LoopParts) -> Commands:
        runner, stitcher, record = _add_policy(builder, parts, policy, hysteresis=hysteresis, realtime=realtime,
                                               latency=latency)
        source, integ, rec2 = _add_velocity_source(builder, parts, make_source)
        mixer = builder.AddNamedSystem("shared_autonomy_mixer", SharedAutonomyMixer(operator_effectors=operator_effectors))
        for hand in HAND_EFFECTORS:
            builder.Connect(stitcher.GetOutputPort(signals.pose_command(hand)), mixer.GetInputPort(f"policy.{signals.pose_command(hand)}"))
            builder.Connect(integ.GetOutputPort(signals.pose_command(hand)), mixer.GetInputPort(f"operator.{signals.pose_command(hand)}"))
        for eff in CONTACT_EFFECTORS:
            builder.Connect(stitcher.GetOutputPort(signals.contact_command(eff)), mixer.GetInputPort(f"policy.{signals.contact_command(eff)}"))
            builder.Connect(integ.GetOutputPort(signals.contact_command(eff)), mixer.GetInputPort(f"operator.{signals.contact_command(eff)}"))
        pose = {h: mixer.GetOutputPort(signals.pose_command(h)) for h in HAND_EFFECTORS}
        contact = {e: mixer.GetOutputPort(signals.contact_command(e)) for e in CONTACT_EFFECTORS}
        _feed_back(builder, runner, pose, contact)
        return Commands(pose=pose, contact=contact, record=record | rec2,
                        systems={"policy": runner, "stitcher": stitcher, "source": source,
                                 "integrator": integ, "mixer": mixer})
    return add


def scripted_operator(task, scenario, seed: int):
    """The operator of shared autonomy without a person (`run.py eval --mode shared`): the
    task's scripted shared operator (Task.shared_operator, or its demonstrator), as a
    `make_source` for shared_commander.

    It runs on its own command integrator, and the mixer takes only the operator's effectors
    from it (the left hand, paper §III-A); the policy decides the rest. The push tasks'
    operator knows that it drives the left hand only: it plans no push and no support of the
    right hand's (docs/evaluation.md §Shared autonomy)."""
    if task.demonstrator is None:
        from common.errors import UserError
        from diagrams.tasks import get_task, task_names

        names = ", ".join(n for n in task_names() if get_task(n).demonstrator is not None)
        raise UserError(f"--mode shared --task {task.name}: the scripted operator is the task's "
                        f"demonstrator, and {task.name} has none; the tasks with one are {names}")
    return task.shared_operator_source(scenario, seed)

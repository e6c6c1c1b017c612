"""What `run.py sim` and `run.py hardware` share: the modes (stand, teleop, auto, shared;
apps/sim.py), the operator's device, the commander of each closed-loop mode, the command view
in Meshcat and the shipped policies."""
from __future__ import annotations

import os

import numpy as np

from common import random_streams, signals
from apps.teleop_record import meshcat_episode_presses
from common.errors import UserError
from diagrams.commanders import (device_reader, device_source, policy_commander, shared_commander,
                                 velocity_commander)
from diagrams.tasks import get_task
from systems.command_visualizer import SELECTED_HAND, CommandVisualizer
from systems.robot_model import CONTACT_EFFECTORS, HAND_EFFECTORS
from systems.spacemouse_teleop import import_pyspacemouse

MODES = ("stand", "teleop", "auto", "shared")
OPERATOR_MODES = ("teleop", "shared")  # a person drives some effectors with a device
# The policies the project ships, one checkpoint directory per task (models/policies/README.md).
SHIPPED_POLICIES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "models", "policies")


def make_operator(mode: str, device: str, meshcat, readers: dict, *, record: bool):
    """The operator's device source and, when recording, episode buttons (None outside the
    operator modes), made once per run: the SpaceMice are opened, the Meshcat buttons added."""
    if mode not in OPERATOR_MODES:
        return None
    if device == "spacemouse" and "device" not in readers:
        import_pyspacemouse()   # a missing extra is the first thing to say
    if meshcat is None and not ({"device", "episode"} if record else {"device"}) <= set(readers):
        raise UserError(f"--mode {mode} needs Meshcat for the operator: drop --no-meshcat")
    reader = readers["device"] if "device" in readers else device_reader(device, meshcat)
    presses = readers.get("episode") or (meshcat_episode_presses(meshcat) if record else None)
    return {"source": device_source(device, reader), "presses": presses}


def shipped_policy(task: str, mode: str) -> str:
    """The policy shipped for `task` (models/policies/<task>_flow, or that of the task whose
    policy it runs: Task.policy_of), the default of --policy."""
    owner = get_task(task).policy_of or task
    path = os.path.join(SHIPPED_POLICIES, f"{owner}_flow")
    if not os.path.isfile(os.path.join(path, "config.json")):
        raise UserError(f"--mode {mode} needs --policy CKPT: no policy is shipped for task "
                        f"{task!r} (expected {path}); train one with run.py train")
    return path


def load_policy(path: str, sampler: str | None):
    from policies.inference import load_policy  # torch only when a policy is used

    return load_policy(path, sampler=sampler)


def mode_commander(mode: str, operator, *, policy, sampler, hysteresis, realtime,
                   trial_seed: int | None = None, latency_s: float | None = None):
    """The commander of a closed-loop mode (diagrams/commanders.py); `operator` as
    make_operator made it.

    `trial_seed` (simulation): the policy acts as in eval's trial of that seed
    (prepare_trial_policy), so `sim --mode auto --seed S` is trial S, paced to real time or
    not. None (the robot, `realtime`): each inference runs in a background thread and its
    trajectory takes effect when it is ready."""
    if mode in ("auto", "shared") and not policy:
        raise UserError(f"--mode {mode} needs --policy CKPT (a checkpoint written by run.py train)")
    if mode == "teleop":
        return velocity_commander(operator["source"])
    pol = load_policy(policy, sampler)
    timing = {"realtime": bool(realtime)}
    if trial_seed is not None:
        timing = {"realtime": False, "latency": prepare_trial_policy(pol, trial_seed, latency_s)}
    if mode == "auto":
        return policy_commander(pol, hysteresis=hysteresis, **timing)
    return shared_commander(pol, operator["source"], hysteresis=hysteresis, **timing)


def prepare_trial_policy(pol, seed: int, latency_s: float | None = None) -> float:
    """Makes `pol` the policy of the trial of `seed`, as `eval` runs it and `sim` reruns it:
    its sampling noise drawn from the seed's own stream (common/random_streams.py). Returns
    the trial's simulated inference latency (s): `latency_s`, else the paper's inference time
    of its sampler (policies.methods.paper_latency_s, docs/evaluation.md §Latency)."""
    from policies.methods import paper_latency_s

    pol.reseed(random_streams.integer_seed(seed, random_streams.POLICY_SAMPLING))
    if latency_s is None:
        return paper_latency_s(pol.latency_sampler)
    check_latency_s(latency_s)
    return float(latency_s)


def check_latency_s(latency_s: float) -> None:
    """--latency-ms: a simulated inference latency below the policy's inference period (a
    later trajectory would never take effect)."""
    from systems.policy_runner import INFERENCE_PERIOD_S

    if not (np.isfinite(latency_s) and 0.0 <= latency_s < INFERENCE_PERIOD_S):
        raise UserError(f"--latency-ms: expected a number of milliseconds in [0, "
                        f"{INFERENCE_PERIOD_S * 1e3:.0f}) (below the policy's inference period), "
                        f"got {latency_s * 1e3:g}")


def with_command_view(commander, meshcat):
    """The commander plus, with Meshcat, the command visualiser of its commands."""
    def add(builder, parts):
        commands = commander(builder, parts)
        if meshcat is not None:
            view = builder.AddNamedSystem("command_visualizer", CommandVisualizer(meshcat))
            for h in HAND_EFFECTORS:
                builder.Connect(commands.pose[h], view.GetInputPort(signals.pose_command(h)))
            for e in CONTACT_EFFECTORS:
                builder.Connect(parts.whole_body.retargeting.GetOutputPort(signals.contact_state(e)),
                                view.GetInputPort(signals.contact_state(e)))
                builder.Connect(commands.contact[e], view.GetInputPort(signals.contact_command(e)))
            source = commands.systems.get("source")
            if source is not None and source.HasOutputPort(SELECTED_HAND):   # the keyboard's one hand
                builder.Connect(source.GetOutputPort(SELECTED_HAND), view.GetInputPort(SELECTED_HAND))
        return commands
    return add

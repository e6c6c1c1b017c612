"""`run.py sim --mode teleop|auto|shared`: a task's closed loop, live or as fast as it goes.

teleop: a person drives the hands from the Meshcat page (keyboard or gamepad), paced at
        real time; auto: the policy drives everything; shared: the person drives the left
        hand, the policy the right hand and its contact.
The figures come from the recorded signals (common/metrics.py), as for any other run.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator

from common.errors import UserError
from common import metrics
from diagrams.commanders import policy_commander, shared_commander, velocity_commander
from diagrams.loop import build_loop
from diagrams.simulate import simulate_for
from policies import stitching as S
from systems.command_visualizer import CommandVisualizer
from systems.meshcat_teleop import MeshcatTeleop
from systems.robot_model import CONTACT_EFFECTORS, HAND_EFFECTORS


def _meshcat_source(meshcat):
    def make(builder, parts, integrator):
        return builder.AddNamedSystem("meshcat_teleop", MeshcatTeleop(meshcat))
    return make


def load_policy(path: str, sampler: str | None):
    from policies.inference import Policy  # torch only when a policy is used

    return Policy.load(path, sampler=sampler)


def task_figures(task: str, frames: dict) -> dict:
    state = frames["robot.state"]
    figures = {"fell": metrics.fell(state[:, 4:7], state[:, 0:4])}
    if task == "reach":
        out = metrics.reach_outcome(frames)
        figures.update(contact_enabled=out["contact_enabled"], success=out["success"],
                       placement_error_m=round(out["placement_error_m"], 4), platform=out["platform"])
    elif task in ("tbox", "ubox") and "truth.box.pose" in frames:
        best = metrics.best_overlap_distance(task, frames["truth.box.pose"], frames["truth.target.pose"][0])
        figures.update(overlap_distance_best=round(float(best[-1]), 4),
                       success=bool(best[-1] < metrics.PUSH_SUCCESS_DISTANCE))
    return figures


def run_closed_loop(*, scenario, mode: str, duration: float, seed: int, meshcat=None,
                    realtime: float | None = None, policy: str | None = None, sampler: str | None = None,
                    hysteresis: S.ContactHysteresis | None = None, record_html: str | None = None) -> dict:
    if mode in ("auto", "shared") and not policy:
        raise UserError(f"--mode {mode} needs --policy CKPT (a checkpoint written by run.py train)")
    if mode in ("teleop", "shared") and meshcat is None:
        raise UserError(f"--mode {mode} needs Meshcat for the operator: drop --no-meshcat")
    if mode == "teleop":
        commander = velocity_commander(_meshcat_source(meshcat))
        realtime = 1.0 if realtime is None else realtime
    else:
        pol = load_policy(policy, sampler)
        if mode == "auto":
            commander = policy_commander(pol, hysteresis=hysteresis, realtime=bool(realtime))
        else:
            commander = shared_commander(pol, _meshcat_source(meshcat), hysteresis=hysteresis,
                                         realtime=bool(realtime))
            realtime = 1.0 if realtime is None else realtime

    def add_commander_with_view(builder, parts):
        commands = commander(builder, parts)
        if meshcat is not None:
            view = builder.AddNamedSystem("command_visualizer", CommandVisualizer(meshcat))
            for h in HAND_EFFECTORS:
                builder.Connect(commands.pose[h], view.GetInputPort(f"{h}.pose_command"))
            for e in CONTACT_EFFECTORS:
                builder.Connect(parts.whole_body.retargeting.GetOutputPort(f"{e}.contact_state"),
                                view.GetInputPort(f"{e}.contact_state"))
        return commands

    loop = build_loop(scenario, seed=seed, add_commander=add_commander_with_view, meshcat=meshcat)
    simulator = Simulator(loop.diagram)
    wall = simulate_for(simulator, duration, realtime=realtime, desc=f"sim {scenario.task} {mode}",
                        meshcat=meshcat, record_html=record_html)
    root = simulator.get_context()
    frames = loop.recorder.frames(root)
    figures = {"task": scenario.task, "mode": mode, "seed": seed,
               "sim_time_s": round(float(root.get_time()), 3),
               "real_time_factor": round(float(root.get_time()) / wall, 3)}
    figures |= task_figures(scenario.task, frames)
    runner = loop.commands.systems.get("policy")
    if runner is not None:
        ms = runner.inference_ms(runner.GetMyContextFromRoot(root))
        figures |= {"inference_ms_median": round(float(np.median(ms)), 2) if ms else None,
                    "inferences": len(ms),
                    "rejected_trajectories": int(frames["policy.rejected_trajectories"][-1, 0])}
    status = loop.parts.whole_body.retargeting.GetOutputPort("status").Eval(
        loop.parts.whole_body.retargeting.GetMyContextFromRoot(root))
    figures["seiko_status"] = [float(v) for v in status]
    return figures

"""`run.py sim`: build one task's diagram, simulate it, report figures."""
from __future__ import annotations

import sys
import time

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput
from tqdm import tqdm

from common.errors import UserError
from common.io import check_output_file
from common import metrics
from diagrams.scenario import load_scenario
from diagrams.station import MakeControllerPlant, MakeStation, station_plant
from systems.robot_model import EFFECTORS, JOINTS, STIFFNESS
from systems.static_equilibrium import static_joint_torques

LOG_PERIOD = 0.01  # s: the high-level rate (100 Hz) of every recorded signal


def make_meshcat() -> Meshcat:
    """Drake's Meshcat, bound to localhost only (Drake's default is every interface)."""
    return Meshcat(MeshcatParams(host="localhost"))


def holding_command(station_plant_, scenario) -> np.ndarray:
    """Joint commands that hold the initial posture against gravity (flexibility offset).

    Computed on the robot-only model (as a controller would), feet as the only contacts."""
    plant = MakeControllerPlant(scenario)
    context = plant.CreateDefaultContext()
    robot = plant.GetModelInstanceByName("talos")
    q_station = station_plant_.GetPositions(station_plant_.CreateDefaultContext(),
                                            station_plant_.GetModelInstanceByName("talos"))
    plant.SetPositions(context, robot, q_station)
    frames = [plant.GetFrameByName(EFFECTORS[e][0], robot) for e in ("left_foot", "right_foot")]
    v_index = [plant.GetJointByName(j, robot).velocity_start() for j in JOINTS]
    q = np.array([plant.GetJointByName(j, robot).get_angle(context) for j in JOINTS])
    return q + static_joint_torques(plant, context, frames, v_index) / STIFFNESS


def simulate_for(simulator: Simulator, duration: float, *, realtime=None, desc="sim",
                 meshcat=None, record_html=None, show=True) -> float:
    """Advances `duration` simulated seconds with a progress bar; records a Meshcat replay to
    `record_html` if asked. Returns the wall-clock seconds of the simulation itself."""
    if realtime:
        simulator.set_target_realtime_rate(realtime)
    simulator.Initialize()
    if record_html:
        meshcat.StartRecording(set_visualizations_while_recording=show)
    wall0 = time.perf_counter()
    steps = max(1, int(np.ceil(duration / 0.1)))
    for k in tqdm(range(1, steps + 1), desc=desc, unit="×0.1s", file=sys.stderr,
                  disable=not sys.stderr.isatty()):
        simulator.AdvanceTo(min(duration, k * 0.1))
    wall = time.perf_counter() - wall0
    if record_html:
        meshcat.StopRecording()
        meshcat.PublishRecording()
        with open(record_html, "w") as f:
            f.write(meshcat.StaticHtml())
    return wall


def build_stand(scenario, *, meshcat=None, seed=None):
    """Station + a posture hold: the stand mode, also the base of the other modes' tests."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat=meshcat, seed=seed))
    plant = station_plant(station)
    hold = builder.AddNamedSystem("posture_hold", ConstantVectorSource(holding_command(plant, scenario)))
    builder.Connect(hold.get_output_port(), station.GetInputPort("robot.joint_position_command"))
    logs = {"state": LogVectorOutput(station.GetOutputPort("robot.state_estimated"), builder, LOG_PERIOD)}
    for eff in ("left_foot", "right_foot", "right_hand", "left_hand"):
        logs[f"{eff}.wrench"] = LogVectorOutput(station.GetOutputPort(f"{eff}.wrench_measured"), builder, LOG_PERIOD)
    return builder.Build(), logs


def run_sim(*, task: str, mode: str = "stand", duration: float | None = None, seed: int = 0,
            scenario_file: str | None = None, meshcat: bool = True, realtime: float | None = None,
            record_html: str | None = None, policy: str | None = None, sampler: str | None = None,
            distribution: str = "in") -> dict:
    if mode in ("stand", "teleop") and (policy or sampler):
        given = " and ".join(n for n, v in (("--policy", policy), ("--sampler", sampler)) if v)
        raise UserError(f"{given}: used by --mode auto and shared only, not --mode {mode}")
    if duration is not None and not (np.isfinite(duration) and duration > 0):
        raise UserError(f"--duration: expected a finite number of seconds > 0, got {duration}")
    if record_html:
        check_output_file(record_html, "--record-html")
    scenario = load_scenario(task=task, filename=scenario_file)
    if scenario_file is not None and scenario.task != task:
        raise UserError(f"--task {task} does not match the scenario file's task {scenario.task!r}")
    scenario.distribution = distribution
    # the scenario says how long its task takes; --duration overrides it
    duration = scenario.simulation_duration if duration is None else duration
    mc = make_meshcat() if (meshcat or record_html) else None
    if mc is not None and meshcat:
        print(f"Meshcat: {mc.web_url()}", file=sys.stderr)
    if mode != "stand":
        from diagrams.closed_loop import run_closed_loop

        if realtime is None and meshcat and mode in ("teleop", "shared"):
            realtime = 1.0  # a person is driving: never faster than the wall clock

        return run_closed_loop(scenario=scenario, mode=mode, duration=duration, seed=seed,
                               meshcat=mc if meshcat or record_html else None, realtime=realtime,
                               policy=policy, sampler=sampler, record_html=record_html)
    diagram, logs = build_stand(scenario, meshcat=mc, seed=seed)
    simulator = Simulator(diagram)
    wall = simulate_for(simulator, duration, realtime=realtime, desc=f"sim {task}",
                        meshcat=mc, record_html=record_html, show=meshcat)
    context = simulator.get_mutable_context()

    station = diagram.GetSubsystemByName("station")
    plant = station_plant(station)
    robot = plant.GetModelInstanceByName("talos")
    pc = plant.GetMyContextFromRoot(context)
    state = logs["state"].FindLog(context).data().T  # (T, nq + nv)
    base_quat, base_pos = state[:, 0:4], state[:, 4:7]
    cr = station.GetOutputPort("contact_results").Eval(station.GetMyContextFromRoot(context))
    t = logs["left_foot.wrench"].FindLog(context).sample_times()
    last = t >= t[-1] - 1.0
    fz = sum(logs[f"{s}.wrench"].FindLog(context).data()[5, last] for s in ("left_foot", "right_foot"))
    weight = plant.CalcTotalMass(pc, [robot]) * 9.81
    return {
        "task": task,
        "mode": mode,
        "seed": seed,
        "sim_time_s": round(float(context.get_time()), 3),
        "fell": metrics.fell(base_pos, base_quat),
        "base_drift_m": round(metrics.base_drift(base_pos), 5),
        "real_time_factor": round(float(context.get_time()) / wall, 2),
        "hydroelastic_contacts": cr.num_hydroelastic_contacts(),
        "foot_force_over_weight": round(float(np.mean(fz)) / weight, 4),
        **({"record_html": record_html} if record_html else {}),
    }

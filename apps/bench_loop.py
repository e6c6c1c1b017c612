"""`run.py bench loop`: how fast one closed-loop process runs, and where its wall time goes.

The scripted demonstrator's closed loop of a task (the diagram `collect` records), with the
head camera at the scenario's rate, SEIKO at its tick and the recorder on, simulated for
`duration` seconds (the episode is not cut short when the demonstrator is done). Every part
is timed by its own system (common/timing.py): the camera's rendering, the tag detection,
SEIKO's retargeting and controller; the recorder's logging is timed on the final context
(its sinks are Drake's C++ loggers: each sample is forced `RECORDER_SAMPLES` times and
scaled to the 100 Hz rate). `plant_and_rest` is the rest of the wall time: the plant's step,
the demonstrator, the command integrator, the input evaluations and Drake's dispatch.
Figures are wall seconds per simulated second; see docs/performance.md.

The same process simulates the same scene's plant alone (the stand: the station holding
its posture, no camera, no SEIKO, diagrams/loop_builder.build_stand) for the same duration,
in turns of CHUNK_S simulated seconds alternating with the loop's, so that the machine's
drift within the run falls on both: `plant_only_s_per_sim_s`, and `overhead_over_plant`,
the loop's s/s over the plant's, a ratio that machines of different speed can compare.

A standing plant is not the plant the loop drives: in the loop the robot moves, reaches and
pushes, and its contacts change. So the loop's joint commands are logged at the controller's
tick (a C++ log sink) and replayed into the same stand (`command_replay`), alternating with a
second stand: `plant_replayed_over_stand` is what the plant alone costs under the loop's
motion over what it costs standing, and `overhead_over_replayed_plant` the loop over that
plant. The replay feeds the plant the commands it read in the loop at the same steps, so it
repeats the loop's motion (`replay_state_max_abs_diff`, the robot's final state in the replay
against the loop's). `rest_beyond_plant` is `plant_and_rest` less that plant (scaled to
the first stand): the loop's other Python systems, their input evaluations and Drake's
dispatch. A short profiled run of the loop (`profile_s`) splits its time by where Python
spends it: each project module's own time (`python_own_s_per_sim_s`, the functions of
systems/, policies/, common/, diagrams/, apps/, profiled and so inflated) and the rest
(Drake's C++ and the libraries).
"""
from __future__ import annotations

import os
import time

import cProfile
import pstats

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import LogVectorOutput
from pydrake.trajectories import PiecewisePolynomial

from apps.collect import demonstration_commander, demonstration_loop, episode_seed
from diagrams.loop_builder import build_loop
from apps.simulator_tools import release_diagram
from common import timing
from common.errors import UserError
from diagrams.loop_builder import build_stand
from diagrams.scenario import load_scenario
from systems.recorder import RECORD_PERIOD

PARTS = ("camera_render", "tag_detection", "seiko_retargeting", "seiko_controller")
RECORDER_SAMPLES = 20


def _recorder_seconds_per_sample(loop, root) -> float:
    """Wall time of one 100 Hz sample of every recorder sink (inputs already computed)."""
    sinks = [loop.diagram.GetSubsystemByName(f"log[{name}]") for name in loop.recorder.names]
    contexts = [s.GetMyContextFromRoot(root) for s in sinks]
    for s, c in zip(sinks, contexts):  # the inputs' values are cached from here on
        s.ForcedPublish(c)
    t0 = time.perf_counter()
    for _ in range(RECORDER_SAMPLES):
        for s, c in zip(sinks, contexts):
            s.ForcedPublish(c)
    return (time.perf_counter() - t0) / RECORDER_SAMPLES


PROFILE_S = 4.0   # simulated seconds of the profiled run
PROJECT = ("systems", "policies", "common", "diagrams", "apps")


CHUNK_S = 5.0     # simulated seconds per turn when the loop and its plant alternate


def _stand_simulator(scenario, seed: int, command_replay=None):
    """The scene's plant alone (the stand, or with `command_replay` the plant under those
    joint commands), initialised; and its diagram."""
    diagram, _ = build_stand(scenario, seed=seed, command_replay=command_replay)
    simulator = Simulator(diagram)
    simulator.Initialize()
    return simulator, diagram


def _alternate(simulators, duration: float) -> list:
    """Advances every simulator to `duration` in turns of CHUNK_S simulated seconds, the
    order reversed at each turn, so that the machine's drift (docs/performance.md) falls on
    all of them alike. Returns [(wall s, CPU s)] per simulator."""
    spent = [[0.0, 0.0] for _ in simulators]
    order = list(range(len(simulators)))
    t = 0.0
    while t < duration - 1e-9:
        t = min(duration, t + CHUNK_S)
        for i in order:
            c0, w0 = time.process_time(), time.perf_counter()
            simulators[i].AdvanceTo(t)
            spent[i][0] += time.perf_counter() - w0
            spent[i][1] += time.process_time() - c0
        order.reverse()
    return [tuple(x) for x in spent]


def logged_demonstration_loop(scenario, seed: int):
    """demonstration_loop's diagram plus a log sink of its joint commands at the controller's
    tick; returns (loop, sink, tick)."""
    logged = {}

    def add(builder, parts):
        commands = demonstration_commander(scenario, seed)(builder, parts)
        controller = parts.whole_body.controller
        logged["tick"] = controller.params.dt
        logged["sink"] = LogVectorOutput(controller.GetOutputPort("robot.joint_position_command"),
                                         builder, logged["tick"])
        return commands

    loop = build_loop(scenario, seed=seed, add_commander=add)
    return loop, logged["sink"], logged["tick"]


def command_trajectory(times, values, tick: float) -> PiecewisePolynomial:
    """The joint commands the plant read in the loop, as a zero-order hold. Drake's simulator
    handles a step's publish events at its end and its update events at the next step's
    start, so the sample logged at t is the command before the controller's update at t, the
    one the plant's step at t reads (discrete updates at one time are simultaneous). Each
    sample holds from half a tick before its time, clear of rounding at the step."""
    times = np.asarray(times, float)
    keep = np.concatenate([[True], np.diff(times) > 1e-9])
    times, values = times[keep], np.asarray(values, float)[:, keep]
    breaks = np.concatenate([times - tick / 2, [times[-1] + tick / 2]])
    return PiecewisePolynomial.ZeroOrderHold(breaks, np.hstack([values, values[:, -1:]]))


def _robot_state(diagram, root) -> np.ndarray:
    station = diagram.GetSubsystemByName("station")
    return station.GetOutputPort("robot.state_estimated").Eval(station.GetMyContextFromRoot(root)).copy()


def python_split(scenario, seed: int, duration: float) -> dict:
    """{module: own s per simulated s} of a profiled run of the loop, the project's modules
    by name and everything else as `other` (Drake's C++ calls, numpy, the interpreter)."""
    loop = demonstration_loop(scenario, seed)
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    prof = cProfile.Profile()
    prof.enable()
    simulator.AdvanceTo(duration)
    prof.disable()
    release_diagram(loop.diagram)
    own: dict[str, float] = {}
    for (path, _, _), (_, _, tottime, _, _) in pstats.Stats(prof).stats.items():
        parts = os.path.normpath(path).split(os.sep)
        hit = next((i for i, p in enumerate(parts) if p in PROJECT), None)
        key = "/".join(parts[hit:]) if hit is not None else "other"
        own[key] = own.get(key, 0.0) + tottime
    top = dict(sorted(((k, v / duration) for k, v in own.items()), key=lambda kv: -kv[1])[:12])
    return {k: round(v, 4) for k, v in top.items()}


def _replay_figures(scenario, seed: int, trajectory, loop_state, duration: float, overhead: float) -> dict:
    """The plant alone under the loop's commands, alternating with a second stand."""
    replay, replay_diagram = _stand_simulator(scenario, seed, command_replay=trajectory)
    stand, stand_diagram = _stand_simulator(scenario, seed)
    (replay_wall, replay_cpu), (stand_wall, stand_cpu) = _alternate([replay, stand], duration)
    diff = float(np.max(np.abs(_robot_state(replay_diagram, replay.get_context()) - loop_state)))
    release_diagram(replay_diagram)
    release_diagram(stand_diagram)
    ratio = replay_wall / stand_wall
    return {"plant_replayed_s_per_sim_s": round(replay_wall / duration, 4),
            "plant_replayed_over_stand": round(ratio, 3),
            "plant_replayed_over_stand_cpu": round(replay_cpu / stand_cpu, 3),
            "overhead_over_replayed_plant": round(overhead / ratio, 3),
            "replay_state_max_abs_diff": float(f"{diff:.3g}")}


def bench_loop(*, task: str = "reach", duration: float = 20.0, seed: int = 1) -> dict:
    if not duration > 0:
        raise UserError(f"--duration: expected a number of seconds > 0, got {duration}")
    scenario = load_scenario(task=task)
    ep_seed = episode_seed(seed, 0)
    scenario.random_seed = ep_seed
    loop, command_log, tick = logged_demonstration_loop(scenario, ep_seed)
    simulator = Simulator(loop.diagram)
    root = simulator.get_mutable_context()
    simulator.Initialize()
    stand, stand_diagram = _stand_simulator(scenario, ep_seed)
    timing.reset()   # only the loop's systems time themselves; the stand has none of them
    (wall, cpu), (plant_wall, plant_cpu) = _alternate([simulator, stand], duration)
    release_diagram(stand_diagram)
    log = command_log.FindLog(root)
    replay_trajectory = command_trajectory(log.sample_times(), log.data(), tick)
    loop_state = _robot_state(loop.diagram, root)
    sim_s = root.get_time()
    totals = timing.totals()
    per_s = {p: totals.get(p, (0.0, 0))[0] / sim_s for p in PARTS}
    per_s["recorder"] = _recorder_seconds_per_sample(loop, root) / RECORD_PERIOD
    per_s["plant_and_rest"] = max(0.0, wall / sim_s - sum(per_s.values()))
    calls = {p: totals.get(p, (0.0, 0))[1] for p in PARTS}
    figs = {"task": task, "sim_s": round(sim_s, 3), "wall_s": round(wall, 2),
            "real_time_factor": round(sim_s / wall, 3),
            "cpu_s_per_sim_s": round(cpu / sim_s, 3)}
    figs.update({p: round(v, 4) for p, v in per_s.items()})
    figs["camera_and_detection"] = round(per_s["camera_render"] + per_s["tag_detection"], 4)
    figs["seiko"] = round(per_s["seiko_retargeting"] + per_s["seiko_controller"], 4)
    figs["camera_renders_per_sim_s"] = round(calls["camera_render"] / sim_s, 1)
    figs["seiko_ticks_per_sim_s"] = round(calls["seiko_retargeting"] / sim_s, 1)
    figs["retarget_ms_mean"] = round(1e3 * totals.get("seiko_retargeting", (0, 1))[0] /
                                     max(1, calls["seiko_retargeting"]), 3)
    release_diagram(loop.diagram)
    plant = plant_wall / duration
    figs["plant_only_s_per_sim_s"] = round(plant, 4)
    figs["overhead_over_plant"] = round((wall / sim_s) / plant, 3)
    # the same ratio in CPU time: steadier when other processes share the cores
    figs["overhead_over_plant_cpu"] = round(cpu / plant_cpu, 3)
    figs.update(_replay_figures(scenario, ep_seed, replay_trajectory, loop_state, duration,
                                figs["overhead_over_plant"]))
    # plant_and_rest less the plant under the loop's motion (on the first stand's footing):
    # the loop's other Python systems, the input evaluations and Drake's dispatch
    figs["rest_beyond_plant"] = round(max(0.0, per_s["plant_and_rest"] - plant * figs["plant_replayed_over_stand"]), 4)
    figs["python_own_s_per_sim_s"] = python_split(scenario, ep_seed, min(PROFILE_S, duration))
    figs["profile_s"] = min(PROFILE_S, duration)
    figs["load_average_1min"] = round(os.getloadavg()[0], 2)
    return figs

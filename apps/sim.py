"""`run.py sim`: build one task's diagram, simulate it, report figures.

stand:  the station holds the initial posture (diagrams/loop_builder.build_stand);
teleop: a person drives the hands with a device (`device`: the Meshcat page's keyboard, a
        gamepad through Meshcat, or two SpaceMice; diagrams/commanders.device_source);
auto:   the policy drives everything;
shared: the person drives the left hand, the policy the right hand and its contact.
With `record`, teleop and shared run a recording session instead of one run: each episode
the operator ends is appended to that dataset (apps/teleop_record.py).
The closed-loop modes' figures come from the recorded signals through the task's own
figures (diagrams/tasks), as for any other run.
"""
from __future__ import annotations

import sys

import numpy as np
from pydrake.systems.analysis import Simulator

from apps.modes import OPERATOR_MODES, make_operator, mode_commander, shipped_policy, with_command_view
from apps.simulator_tools import simulate_for
from apps.teleop_record import record_teleop
from common import metrics, signals
from common.errors import UserError
from common.io import check_output_dir, check_output_file
from diagrams.commanders import DEVICES
from diagrams.loop_builder import build_loop, build_stand
from diagrams.scenario import load_scenario
from diagrams.station import station_plant
from diagrams.tasks import get_task
from policies import stitching as S


def default_realtime(realtime: float | None, *, live: bool) -> float | None:
    """The real-time rate of a run: the asked one, else 1.0 whenever someone watches it live
    in Meshcat (a person sees the robot move at its real speed), else None (as fast as it goes)."""
    if realtime is None and live:
        return 1.0
    return realtime


def run_sim(*, task: str, mode: str = "stand", duration: float | None = None, seed: int = 0,
            scenario_file: str | None = None, meshcat=None, live: bool = True,
            realtime: float | None = None, record_html: str | None = None, policy: str | None = None,
            sampler: str | None = None, distribution: str = "in", device: str | None = None,
            record: str | None = None, readers: dict | None = None, record_camera: bool = False,
            latency_s: float | None = None) -> dict:
    """Simulates `task` in `mode` for `duration` s (default: the scenario's); returns the
    run's figures.

    meshcat: a Meshcat (apps/simulator_tools.make_meshcat) or None; live: whether someone
    watches it now (else it only records `record_html`). A live run is recorded, so its page
    offers the run as a replay afterwards (simulator_tools.serve_replay). device: the
    operator's (DEVICES, default keyboard); record: the dataset directory of a recording
    session (duration: the session's, default until quit or Ctrl-C), with the head camera's
    video if `record_camera`; readers: injected raw
    readings instead of Meshcat's (tests): {"device": …, "episode": …}. In auto and shared the
    policy acts as in eval's trial of `seed` (apps/modes.prepare_trial_policy): its noise from
    the seed, each inference taking effect after the paper's latency or `latency_s`."""
    if mode in ("stand", "teleop") and (policy or sampler or latency_s is not None):
        given = " and ".join(n for n, v in (("--policy", policy), ("--sampler", sampler),
                                            ("--latency-ms", latency_s is not None)) if v)
        raise UserError(f"{given}: used by --mode auto and shared only, not --mode {mode}")
    _check_operator_options(mode, device=device, record=record, record_html=record_html,
                            record_camera=record_camera)
    if duration is not None and not (np.isfinite(duration) and duration > 0):
        raise UserError(f"--duration: expected a finite number of seconds > 0, got {duration}")
    if record_html:
        check_output_file(record_html, "--record-html")
    if record_html and meshcat is None:
        raise UserError("--record-html needs a Meshcat to record into (internal: pass meshcat)")
    live = live and meshcat is not None
    scenario = load_scenario(task=task, filename=scenario_file)
    scenario.distribution = distribution
    # the scenario says how long its task takes; --duration overrides it (a session: until quit)
    if record is None and duration is None:
        duration = scenario.simulation_duration
    if live:
        print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
    if mode in ("auto", "shared") and not policy:
        policy = shipped_policy(task, mode)
    realtime = default_realtime(realtime, live=live)
    view = meshcat if live else None  # a recording-only Meshcat draws nothing live
    run = dict(duration=duration, seed=seed, meshcat=meshcat, live=live, realtime=realtime,
               record_html=record_html)
    operator = make_operator(mode, device or "keyboard", view, readers or {}, record=bool(record))
    if mode != "stand":
        return run_closed_loop(scenario=scenario, mode=mode, policy=policy, sampler=sampler,
                               operator=operator, record=record, record_camera=record_camera,
                               latency_s=latency_s, **run)
    return run_stand(scenario, **run)


def _check_operator_options(mode: str, *, device, record, record_html, record_camera=False) -> None:
    given = [n for n, v in (("--device", device), ("--record", record)) if v]
    if given and mode not in OPERATOR_MODES:
        raise UserError(f"{' and '.join(given)}: used by --mode teleop and shared only, not --mode {mode}")
    if device is not None and device not in DEVICES:
        raise UserError(f"--device {device!r}: expected one of {', '.join(DEVICES)}")
    if record and record_html:
        raise UserError("--record-html: not with --record (a session is one simulation per scene)")
    if record_camera and not record:
        raise UserError("--record-camera: used with --record only (the video of recorded episodes)")
    if record_camera:
        from policies.dataset.video import require_av
        require_av("--record-camera")
    if record:
        check_output_dir(record, "--record")


def run_stand(scenario, *, duration: float, seed: int, meshcat=None, live: bool = False,
              realtime: float | None = None, record_html: str | None = None) -> dict:
    """The stand mode: the posture hold's fall, drift and foot-force figures."""
    diagram, logs = build_stand(scenario, meshcat=meshcat, seed=seed)
    simulator = Simulator(diagram)
    wall = simulate_for(simulator, duration, realtime=realtime, desc=f"sim {scenario.task}",
                        meshcat=meshcat, live=live, record_html=record_html)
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
    fz = sum(logs[f"{s}.wrench"].FindLog(context).data()[5, last] for s in signals.FEET)
    weight = plant.CalcTotalMass(pc, [robot]) * 9.81
    return {
        "task": scenario.task,
        "mode": "stand",
        "seed": seed,
        "sim_time_s": round(float(context.get_time()), 3),
        "fell": metrics.fell(base_pos, base_quat),
        "base_drift_m": round(metrics.base_drift(base_pos), 5),
        "real_time_factor": round(float(context.get_time()) / wall, 2),
        "hydroelastic_contacts": cr.num_hydroelastic_contacts(),
        "foot_force_over_weight": round(float(np.mean(fz)) / weight, 4),
        **({"record_html": record_html} if record_html else {}),
    }


def run_closed_loop(*, scenario, mode: str, duration: float | None, seed: int, meshcat=None,
                    live: bool = False, operator=None, realtime: float | None = None,
                    policy: str | None = None, sampler: str | None = None,
                    hysteresis: S.ContactHysteresis | None = None, record_html: str | None = None,
                    record: str | None = None, record_camera: bool = False,
                    latency_s: float | None = None) -> dict:
    """The teleop, auto and shared modes; `realtime` as run_sim decided it; `operator` the
    device source and episode buttons of a person (teleop, shared: make_operator); `record` a
    dataset directory: a recording session (apps/teleop_record.py) instead of one run."""
    commander = mode_commander(mode, operator, policy=policy, sampler=sampler, hysteresis=hysteresis,
                               realtime=realtime, trial_seed=seed, latency_s=latency_s)
    if record:
        return record_teleop(scenario=scenario, commander=with_command_view(commander, meshcat), out=record,
                             seed=seed, presses=operator["presses"], duration=duration,
                             realtime=realtime, mode=mode, meshcat=meshcat, record_camera=record_camera)
    loop = build_loop(scenario, seed=seed, add_commander=with_command_view(commander, meshcat), meshcat=meshcat)
    simulator = Simulator(loop.diagram)
    wall = simulate_for(simulator, duration, realtime=realtime, desc=f"sim {scenario.task} {mode}",
                        meshcat=meshcat, live=live, record_html=record_html)
    root = simulator.get_context()
    frames = loop.recorder.frames(root)
    figures = {"task": scenario.task, "mode": mode, "seed": seed,
               "sim_time_s": round(float(root.get_time()), 3),
               "real_time_factor": round(float(root.get_time()) / wall, 3),
               "fell": metrics.fell_recorded(frames)}
    figures |= get_task(scenario.task).figures(frames)
    runner = loop.commands.systems.get("policy")
    if runner is not None:
        ms = runner.inference_ms(runner.GetMyContextFromRoot(root))
        figures |= {"policy": policy, "sampler": runner.sampler, "latency_s": runner.latency_s,
                    "inference_ms_median": round(float(np.median(ms)), 2) if ms else None,
                    "inferences": len(ms),
                    "rejected_trajectories": int(frames["policy.rejected_trajectories"][-1, 0])}
    retarget = loop.parts.whole_body.retargeting
    status = retarget.GetOutputPort("status").Eval(retarget.GetMyContextFromRoot(root))
    figures["seiko_status"] = [float(v) for v in status]
    return figures

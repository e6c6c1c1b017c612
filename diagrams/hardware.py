"""`run.py hardware`: the controller diagram on the hardware-interface station, over LCM.

    controller process:  commander ─► SEIKO ─► hardware station (watchdog, guard) ─┐ LCM
    robot (or --sim-robot, diagrams/robot_driver.py) ◄──────────────────────────────┘

The controller is built from the first valid state message (its start poses) and, except in
stand mode, the camera-info message (the detector's intrinsics); it starts from the latest
state (SEIKO's initial posture; its clock: the controller's time starts at that state's
utime, so a state's age is its utime against the controller's clock). With --sim-robot on memq:// the simulated driver runs in
this process: its Simulator and the controller's advance in lockstep, one control period at
a time, LCM handled inside each step, paced at real time unless `realtime` is None; the
driver's ground truth then gives the task's figures. On a robot (or a driver in another
process, `driver_only`), the controller's Simulator is paced at real time by its own clock.
docs/hardware.md.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
from drake import lcmt_robot_state
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator

from common import metrics
from common.errors import UserError
from diagrams.hardware_station import HardwareLink
from diagrams.loop_builder import build_hardware_stand, build_loop
from diagrams.robot_driver import MakeRobotDriver
from diagrams.scenario import load_scenario
from diagrams.tasks import get_task
from systems.command_guard import GUARD_FIELDS
from systems.lcm_robot_interface import check_state, decode_camera_info
from systems.state_watchdog import WATCHDOG_FIELDS

MODES = ("stand", "teleop", "auto", "shared")
RUN_PY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "run.py")
DRIVER_MAX_DURATION = 3600.0  # s: a spawned driver runs until the controller stops it
DRIVER_STARTUP_S = 60.0  # s (wall): a spawned driver's imports and build, before its first state


class Listener:
    """The runner's own LCM subscriptions: the first valid state, the camera intrinsics and
    the commands really on the wire (counted, the first one kept)."""

    def __init__(self, lcm: DrakeLcm, channels):
        self.first_state, self.latest_state, self.camera_info = None, None, None
        self.commands, self.first_command = 0, None
        self.watch_states = True  # until the controller starts (then its watchdog reads them)
        self.info_error = ""
        lcm.Subscribe(channels.state, self._on_state)
        lcm.Subscribe(channels.camera_info, self._on_info)
        lcm.Subscribe(channels.command, self._on_command)

    def _on_state(self, data):
        if not self.watch_states:
            return
        msg = lcmt_robot_state.decode(data)
        x, _ = check_state(msg)
        if x is not None:
            self.latest_state = (x, int(msg.utime))
            self.first_state = self.first_state or self.latest_state

    def _on_info(self, data):
        try:
            self.camera_info = decode_camera_info(lcmt_robot_state.decode(data))
        except ValueError as e:
            self.info_error = str(e)

    def _on_command(self, data):
        self.commands += 1
        if self.first_command is None:
            self.first_command = np.array(lcmt_robot_state.decode(data).joint_position)


def _check_arguments(mode, lcm_url, sim_robot, duration, drop_state_after, policy):
    if mode not in MODES:
        raise UserError(f"--mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if not (np.isfinite(duration) and duration > 0):
        raise UserError(f"--duration: expected a finite number of seconds > 0, got {duration}")
    if drop_state_after is not None and not sim_robot:
        raise UserError("--drop-state-after: silences the simulated driver, so it needs --sim-robot")
    if drop_state_after is not None and not (np.isfinite(drop_state_after) and drop_state_after >= 0):
        raise UserError(f"--drop-state-after: expected seconds >= 0, got {drop_state_after}")
    if lcm_url.startswith("memq://") and not sim_robot:
        raise UserError("--lcm-url memq:// reaches only this process: use it with --sim-robot, "
                        "or give the robot's udpm:// URL")
    if mode in ("stand", "teleop") and policy:
        raise UserError(f"--policy: used by --mode auto and shared only, not --mode {mode}")


def make_lcm(url: str) -> DrakeLcm:
    try:
        return DrakeLcm(url)
    except Exception as e:
        raise UserError(f"--lcm-url {url!r}: {' '.join(str(e).split())} (expected memq:// or "
                        "udpm://GROUP:PORT?ttl=N)") from None


def wait_for_first_messages(lcm, listener: Listener, scenario, *, need_camera: bool, step=None,
                            process=None) -> None:
    """Until the first valid state (and the camera info) arrived: `step()` advances the
    simulated driver; else LCM is polled for hardware.first_message_timeout wall seconds
    (plus DRIVER_STARTUP_S for a driver `process` this runner started)."""
    ch, timeout = scenario.hardware.channels, scenario.hardware.first_message_timeout
    timeout += DRIVER_STARTUP_S if process is not None else 0.0
    deadline = time.monotonic() + timeout
    while listener.first_state is None or (need_camera and listener.camera_info is None):
        if time.monotonic() > deadline:
            missing = ch.state if listener.first_state is None else ch.camera_info
            why = f" ({listener.info_error})" if listener.info_error else ""
            raise UserError(f"no valid {missing} message within {timeout:g} s on the LCM URL{why}: "
                            "is the robot (or the simulated driver, --sim-robot) running?")
        if process is not None and process.poll() is not None:
            raise UserError(f"the simulated driver process ended (exit code {process.returncode}) "
                            "before sending a state")
        if step is not None:
            step()
        else:
            lcm.HandleSubscriptions(10)


def build_controller(scenario, link: HardwareLink, *, mode, seed, policy, sampler, meshcat, realtime):
    """(diagram, recorder, loop or None): the stand's posture hold, else the task's loop
    with the commander `run.py sim` uses for the mode (paced: the policy in a thread)."""
    if mode == "stand":
        diagram, rec = build_hardware_stand(scenario, hardware=link)
        return diagram, rec, None
    from diagrams.sim import make_operator, mode_commander, shipped_policy, with_command_view

    policy = policy or (shipped_policy(scenario.task, mode) if mode in ("auto", "shared") else None)
    operator = make_operator(mode, "keyboard", meshcat, {}, record=False)  # the page's keys
    commander = mode_commander(mode, operator, policy=policy, sampler=sampler, hysteresis=None, realtime=realtime)
    loop = build_loop(scenario, seed=seed, add_commander=with_command_view(commander, meshcat), hardware=link)
    return loop.diagram, loop.recorder, loop


def run_hardware(*, task: str, mode: str = "stand", lcm_url: str, sim_robot: bool = False,
                 duration: float = 10.0, seed: int = 0, policy: str | None = None,
                 sampler: str | None = None, drop_state_after: float | None = None,
                 scenario_file: str | None = None, realtime: float | None = 1.0, meshcat=None) -> dict:
    """Runs the controller for `duration` s against the robot at `lcm_url` (or the simulated
    driver, `sim_robot`: in this process on memq://, else in a process of its own); returns
    the run's figures (docs/hardware.md §Figures)."""
    _check_arguments(mode, lcm_url, sim_robot, duration, drop_state_after, policy)
    scenario = load_scenario(task=task, filename=scenario_file)
    lcm = make_lcm(lcm_url)
    listener = Listener(lcm, scenario.hardware.channels)
    driver = driver_sim = process = None
    dt = scenario.hardware.control_period
    if sim_robot and not lcm_url.startswith("memq://"):  # the driver in a process of its own
        process = spawn_driver(task=task, mode=mode, lcm_url=lcm_url, seed=seed, scenario_file=scenario_file,
                               drop_state_after=drop_state_after)
    elif sim_robot:
        driver = MakeRobotDriver(scenario, lcm=lcm, seed=seed, drop_state_after=drop_state_after,
                                 camera=mode != "stand", meshcat=meshcat)
        driver_sim = Simulator(driver.diagram)
        driver_sim.Initialize()
    step = None if driver_sim is None else (lambda: driver_sim.AdvanceTo(driver_sim.get_context().get_time() + dt))
    try:
        wait_for_first_messages(lcm, listener, scenario, need_camera=mode != "stand", step=step, process=process)
        link = HardwareLink(lcm, listener.first_state, listener.camera_info)
        diagram, rec, loop = build_controller(scenario, link, mode=mode, seed=seed, policy=policy,
                                              sampler=sampler, meshcat=meshcat,
                                              realtime=bool(realtime) or driver_sim is None)
        controller = Simulator(diagram)
        t0 = start_at_latest_state(controller, lcm, listener)
        controller.Initialize()
        wall = _advance(controller, driver_sim, t0, duration, dt, realtime)
    finally:
        driver_figures = stop_driver(process)
    figures = _figures(scenario, mode, controller, rec, loop, driver, driver_sim, listener, wall,
                       sim_robot=sim_robot, lcm_url=lcm_url, t0=t0)
    if driver_figures:  # the driver process's own truth
        figures["fell"] = driver_figures.get("fell", figures["fell"])
    return figures


def spawn_driver(*, task, mode, lcm_url, seed, scenario_file, drop_state_after) -> subprocess.Popen:
    """`run.py hardware --driver-only` in a process of its own (udpm://), until stop_driver."""
    argv = [sys.executable, RUN_PY, "hardware", "--driver-only", "--lcm-url", lcm_url, "--task", task,
            "--mode", mode, "--seed", str(seed), "--duration", str(DRIVER_MAX_DURATION), "--json"]
    argv += ["--scenario", scenario_file] if scenario_file else []
    argv += ["--drop-state-after", str(drop_state_after)] if drop_state_after is not None else []
    return subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)


def stop_driver(process) -> dict:
    """Interrupts the driver process (it reports its figures on Ctrl-C); its figures or {}."""
    if process is None:
        return {}
    process.send_signal(signal.SIGINT)
    try:
        out, _ = process.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        out, _ = process.communicate()
    lines = (out or "").strip().splitlines()
    try:
        return json.loads(lines[-1]) if lines else {}
    except json.JSONDecodeError:
        return {}


def start_at_latest_state(controller, lcm, listener: Listener) -> float:
    """The controller's clock set to the latest state's utime (the robot's clock) and that
    state held as measured: the robot ran on while the controller was built. Returns t0."""
    while lcm.HandleSubscriptions(0) > 0:
        pass
    state, utime = listener.latest_state
    listener.watch_states = False
    context = controller.get_mutable_context()
    context.SetTime(utime * 1e-6)
    watchdog = controller.get_system().GetSubsystemByName("station").GetSubsystemByName("state_watchdog")
    watchdog.set_measured(watchdog.GetMyMutableContextFromRoot(context), state, utime)
    return utime * 1e-6


def _advance(controller, driver_sim, t0, duration, dt, realtime) -> float:
    """Advances to t0 + duration: in lockstep with the driver (one period each in turn,
    paced at `realtime`), else the controller alone at real time. Returns the wall seconds."""
    wall0 = time.perf_counter()
    if driver_sim is None:
        controller.set_target_realtime_rate(realtime or 1.0)
        controller.AdvanceTo(t0 + duration)
        return time.perf_counter() - wall0
    steps = int(round(duration / dt))
    for k in range(1, steps + 1):
        t = t0 + k * dt
        driver_sim.AdvanceTo(t)
        controller.AdvanceTo(t)
        if realtime:
            ahead = wall0 + k * dt / realtime - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
    return time.perf_counter() - wall0


def _status(diagram, context, port: str, fields) -> dict:
    station = diagram.GetSubsystemByName("station")
    value = station.GetOutputPort(port).Eval(station.GetMyContextFromRoot(context))
    return dict(zip(fields, (float(v) for v in value)))


def _figures(scenario, mode, controller, rec, loop, driver, driver_sim, listener, wall, *,
             sim_robot, lcm_url, t0) -> dict:
    root = controller.get_context()
    diagram = controller.get_system()
    watchdog = _status(diagram, root, "watchdog.status", WATCHDOG_FIELDS)
    guard = _status(diagram, root, "command_guard.status", GUARD_FIELDS)
    frames = rec.frames(root)
    sim_time = root.get_time() - t0
    figures = {"task": scenario.task, "mode": mode, "lcm_url": lcm_url, "sim_robot": sim_robot,
               "sim_time_s": round(float(sim_time), 3), "wall_s": round(wall, 2),
               "real_time_factor": round(float(sim_time) / wall, 3),
               "commands_sent": listener.commands, "states_received": int(watchdog["states_received"]),
               "states_rejected": int(watchdog["states_rejected"]),
               "max_state_age_ms": round(watchdog["max_age_ms"], 2),
               "first_command_step_rad": round(guard["first_command_step_rad"], 5),
               "watchdog_tripped": bool(watchdog["tripped"] > 0.5), "estop": bool(guard["estop"] > 0.5),
               "commands_rejected": int(guard["commands_rejected"])}
    if driver is not None:
        truth = driver.recorder.frames(driver_sim.get_context())
        figures["fell"] = metrics.fell_recorded({"robot.state": truth["sim.robot.state"]})
        if loop is not None:  # the task's figures: the controller's signals, the driver's truth
            figures |= get_task(scenario.task).figures(frames | {k: v for k, v in truth.items() if k != "timestamp"})
    else:
        figures["fell"] = metrics.fell_recorded(frames)  # from the estimate: no truth on a robot
    if loop is not None:
        retarget = loop.parts.whole_body.retargeting
        status = retarget.GetOutputPort("status").Eval(retarget.GetMyContextFromRoot(root))
        figures["seiko_status"] = [float(v) for v in status]
    return figures


def run_driver(*, task: str, lcm_url: str, duration: float, seed: int = 0,
               drop_state_after: float | None = None, scenario_file: str | None = None,
               meshcat=None, camera: bool = True) -> dict:
    """The simulated robot driver alone, paced at real time (a second process on udpm://);
    `camera` False sends no images (the stand reads none: 2.4 MB frames at 30 Hz crowd UDP)."""
    if not (np.isfinite(duration) and duration > 0):
        raise UserError(f"--duration: expected a finite number of seconds > 0, got {duration}")
    scenario = load_scenario(task=task, filename=scenario_file)
    driver = MakeRobotDriver(scenario, lcm=make_lcm(lcm_url), seed=seed,
                             drop_state_after=drop_state_after, meshcat=meshcat, camera=camera)
    sim = Simulator(driver.diagram)
    sim.set_target_realtime_rate(1.0)
    print(f"robot driver: simulating {task} on {lcm_url} for {duration:g} s (Ctrl-C ends it)",
          file=sys.stderr, flush=True)
    try:
        while sim.get_context().get_time() < duration - 1e-9:
            sim.AdvanceTo(min(duration, sim.get_context().get_time() + 0.1))
    except KeyboardInterrupt:  # the controller's runner (or a person) ends the driver
        pass
    truth = driver.recorder.frames(sim.get_context())
    return {"task": task, "driver": True, "sim_time_s": round(sim.get_context().get_time(), 3),
            "fell": metrics.fell_recorded({"robot.state": truth["sim.robot.state"]})}

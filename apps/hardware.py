"""`run.py hardware`: the controller diagram on the hardware-interface station, over LCM.

    controller process:  commander ─► SEIKO ─► hardware station (watchdog, guard) ─┐ LCM
    robot (or --sim-robot, diagrams/robot_driver.py) ◄──────────────────────────────┘

The controller is built from the first valid state message (its start poses, the robot
side's boot id) and, except in stand mode, the camera-info message (the detector's
intrinsics); it starts from the latest state (SEIKO's initial posture; the controller's
simulated clock starts at that state's utime). With --sim-robot on memq:// the simulated
driver runs in this process: its Simulator and the controller's advance in lockstep, one
control period at a time (Lockstep), paced at real time unless `realtime` is None; the
receipt clock the watchdog measures ages on is then the lockstep's (the simulated robot
waits for the controller: no time passes for it between steps), and the driver's ground
truth gives the task's figures. On a robot, or with the driver in a process of its own
(udpm://, spawned here or started with `driver_only`), the controller's Simulator is paced at
real time by its own clock and the receipt clock is the monotonic clock. A driver that dies
is reported (DriverDied: one `error:` line, exit code 2). docs/hardware.md.
"""
from __future__ import annotations

import ipaddress
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.parse

import numpy as np
from drake import lcmt_robot_state
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator

from apps.modes import MODES, make_operator, mode_commander, shipped_policy, with_command_view
from common import metrics
from common.errors import UserError
from diagrams.hardware_station import HardwareLink
from diagrams.loop_builder import build_hardware_stand, build_loop
from diagrams.robot_driver import MakeRobotDriver
from diagrams.scenario import load_scenario
from diagrams.tasks import get_task
from systems.command_guard import GUARD_FIELDS
from systems.lcm_robot_interface import check_state, decode_camera_info, state_boot
from systems.lcm_wire import UNDECODABLE_LOG_PERIOD
from systems.command_receiver import DRIVER_FIELDS
from systems.state_watchdog import REJECT_REASONS, WATCHDOG_FIELDS

log = logging.getLogger(__name__)

RUN_PY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "run.py")
DRIVER_MAX_DURATION = 3600.0  # s: a spawned driver runs until the controller stops it
DRIVER_STARTUP_S = 60.0  # s (wall): how long a driver that shows life may take to send the rest
WAIT_REPORT_PERIOD = 2.0  # s (wall): how often the wait for the first messages says what it waits for
LIVENESS_CHUNK = 0.05  # s: a spawned driver is checked alive at least this often (simulated)


class DriverDied(UserError):
    """The simulated robot driver stopped during the run (run.py: one `error:` line, exit 2)."""


def check_lcm_url(url: str) -> str:
    """`url` when it is memq:// or udpm://GROUP:PORT[?ttl=N][&recv_buf_size=B] with GROUP an
    IPv4 multicast address, PORT in 1..65535 and N in 0..255; else UserError, before any work."""
    expected = ("expected memq:// or udpm://GROUP:PORT?ttl=N (GROUP a multicast address "
                "224.0.0.0-239.255.255.255, PORT 1-65535, N 0-255)")
    if url == "memq://":
        return url
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "udpm" or parts.path not in ("", "/") or parts.fragment or parts.username:
        raise UserError(f"--lcm-url {url!r}: {expected}")
    try:
        group, port = ipaddress.IPv4Address(parts.hostname or ""), parts.port
        options = urllib.parse.parse_qs(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
    except ValueError as e:
        raise UserError(f"--lcm-url {url!r}: {e}; {expected}") from None
    if not group.is_multicast:
        raise UserError(f"--lcm-url {url!r}: {group} is not a multicast address; {expected}")
    if port is None or not 1 <= port <= 65535:
        raise UserError(f"--lcm-url {url!r}: no port in 1-65535; {expected}")
    for key, values in options.items():
        ok = len(values) == 1 and values[0].isdigit()
        if key == "ttl" and not (ok and int(values[0]) <= 255) or key == "recv_buf_size" and not ok \
                or key not in ("ttl", "recv_buf_size"):
            raise UserError(f"--lcm-url {url!r}: option {key}={values}; {expected}")
    return url


class LockstepClock:
    """The receipt clock of the in-process lockstep: the time the lockstep has reached (s)."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Listener:
    """The runner's own LCM subscriptions: the first and latest valid states (with their
    receipt time and the robot side's boot id), the camera intrinsics and the commands really
    on the wire (counted, the first one kept, the largest gap between two on `clock`). A
    message that does not decode is counted per channel, never raised."""

    def __init__(self, lcm: DrakeLcm, channels, clock=time.monotonic):
        self.first_state, self.latest_state, self.camera_info = None, None, None
        self.commands, self.first_command, self.last_command_at, self.max_command_gap = 0, None, None, 0.0
        self.watch_states = True  # until the controller starts (then its watchdog reads them)
        self.info_error, self.undecodable, self._logged, self.clock = "", {}, {}, clock
        self._channels = channels
        lcm.Subscribe(channels.state, self._on_state)
        lcm.Subscribe(channels.camera_info, self._on_info)
        lcm.Subscribe(channels.command, self._on_command)

    def _decode(self, channel: str, data: bytes):
        try:
            return lcmt_robot_state.decode(data)
        except Exception:  # garbage on the wire: counted, logged once a second, never raised
            self.undecodable[channel] = self.undecodable.get(channel, 0) + 1
            now = time.monotonic()
            if now - self._logged.get(channel, -np.inf) >= UNDECODABLE_LOG_PERIOD:
                self._logged[channel] = now
                log.warning("hardware: %s: a message that does not decode as lcmt_robot_state was ignored "
                            "(%d so far)", channel, self.undecodable[channel])
            return None

    def _on_state(self, data):
        if not self.watch_states:
            return
        msg = self._decode(self._channels.state, data)
        x, _ = check_state(msg) if msg is not None else (None, "")
        if x is not None:
            self.latest_state = (x, int(msg.utime), self.clock(), state_boot(msg))
            self.first_state = self.first_state or self.latest_state

    def _on_info(self, data):
        msg = self._decode(self._channels.camera_info, data)
        try:
            if msg is not None:
                self.camera_info = decode_camera_info(msg)
        except ValueError as e:
            self.info_error = str(e)

    def _on_command(self, data):
        now = self.clock()
        self.commands += 1
        if self.last_command_at is not None:
            self.max_command_gap = max(self.max_command_gap, now - self.last_command_at)
        self.last_command_at = now
        if self.first_command is None:  # the robot side reads (and counts) every command itself
            msg = self._decode(self._channels.command, data)
            self.first_command = None if msg is None else np.array(msg.joint_position)


def _check_arguments(mode, lcm_url, sim_robot, duration, drop_state_after, policy):
    check_lcm_url(lcm_url)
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
    check_lcm_url(url)
    try:
        return DrakeLcm(url)
    except Exception as e:
        raise UserError(f"--lcm-url {url!r}: {' '.join(str(e).split())} (expected memq:// or "
                        "udpm://GROUP:PORT?ttl=N)") from None


def check_driver(process, when: str) -> None:
    """DriverDied when the driver `process` (started by spawn_driver) has ended."""
    if process is not None and process.poll() is not None:
        raise DriverDied(f"the simulated robot driver process ended (exit code {process.returncode}) "
                         f"{when}{_driver_last_words(process)}")


def _driver_last_words(process) -> str:
    try:
        with open(process.stderr_path, errors="replace") as f:
            lines = [line.strip() for line in f if line.strip()]
        return f": {lines[-1]}" if lines else ""
    except (OSError, AttributeError):
        return ""


def wait_for_first_messages(lcm, listener: Listener, scenario, *, need_camera: bool, step=None,
                            process=None) -> None:
    """Until the first valid state (and the camera info) arrived: `step()` advances the
    simulated driver; else LCM is polled. Nothing for hardware.first_message_timeout wall
    seconds (plus DRIVER_STARTUP_S for a driver `process` this runner started) is an error;
    once the driver shows life (a state or the camera info came), it may take DRIVER_STARTUP_S
    to send the rest, and the wait says what it waits for every WAIT_REPORT_PERIOD."""
    ch, timeout = scenario.hardware.channels, scenario.hardware.first_message_timeout
    start = time.monotonic()
    timeout += DRIVER_STARTUP_S if process is not None else 0.0
    said = start
    while listener.first_state is None or (need_camera and listener.camera_info is None):
        now = time.monotonic()
        alive = listener.first_state is not None or listener.camera_info is not None
        missing = ch.state if listener.first_state is None else ch.camera_info
        if now - start > (max(timeout, DRIVER_STARTUP_S) if alive else timeout):
            why = f" ({listener.info_error})" if listener.info_error else ""
            raise UserError(f"no valid {missing} message within {now - start:.0f} s on the LCM URL{why}: "
                            "is the robot (or the simulated driver, --sim-robot) running?")
        if now - said >= WAIT_REPORT_PERIOD:
            what = "the robot side is starting: " if alive else ""
            print(f"hardware: waiting for {missing} ({what}{now - start:.0f} s)", file=sys.stderr, flush=True)
            said = now
        check_driver(process, "before sending its first messages")
        if step is not None:
            step()
        else:
            lcm.HandleSubscriptions(10)


def build_controller(scenario, link: HardwareLink, *, mode, seed, policy, sampler, meshcat, realtime):
    """(diagram, recorder, loop or None): the stand's posture hold, else the task's loop
    with the mode's commander, as `run.py sim` builds it (apps/modes.py; paced: the policy
    in a thread)."""
    if mode == "stand":
        diagram, rec = build_hardware_stand(scenario, hardware=link)
        return diagram, rec, None
    policy = policy or (shipped_policy(scenario.task, mode) if mode in ("auto", "shared") else None)
    operator = make_operator(mode, "keyboard", meshcat, {}, record=False)  # the page's keys
    commander = mode_commander(mode, operator, policy=policy, sampler=sampler, hysteresis=None, realtime=realtime)
    loop = build_loop(scenario, seed=seed, add_commander=with_command_view(commander, meshcat), hardware=link)
    return loop.diagram, loop.recorder, loop


class Lockstep:
    """The simulated driver in this process (memq://), advanced in turn with the controller
    one control period `dt` at a time; a driver that raises is a DriverDied."""

    def __init__(self, driver, dt: float, clock: LockstepClock):
        self.driver, self.dt, self.clock = driver, dt, clock
        self.sim = Simulator(driver.diagram)
        self._advance_driver(0.0, initialize=True)

    def _advance_driver(self, t: float, initialize: bool = False) -> None:
        try:
            if initialize:
                self.sim.Initialize()
            else:
                self.sim.AdvanceTo(max(t, self.sim.get_context().get_time()))
        except Exception as e:  # the driver's bug, not the controller's: report it, stop the run
            raise DriverDied(f"the simulated robot driver died at t={self.sim.get_context().get_time():.3f} s: "
                             f"{type(e).__name__}: {' '.join(str(e).split())}") from e

    def step_driver(self) -> None:
        """One period of the driver alone (the wait for its first messages)."""
        t = self.sim.get_context().get_time() + self.dt
        self.clock.now = t
        self._advance_driver(t)

    def run(self, controller, t0: float, duration: float, realtime, between=None) -> float:
        """Advances both to t0 + duration, paced at `realtime` (None: as fast as they go);
        `between(t)` is called after each step (a test's second publisher). Wall seconds."""
        wall0 = time.perf_counter()
        first = int(round(t0 / self.dt))
        for k in range(1, int(round(duration / self.dt)) + 1):
            t = (first + k) * self.dt  # as Drake times a periodic event: t0 + k·dt may fall just short of it
            self.clock.now = t
            self._advance_driver(t)
            controller.AdvanceTo(t)
            if between is not None:
                between(t)
            if realtime:
                ahead = wall0 + k * self.dt / realtime - time.perf_counter()
                if ahead > 0:
                    time.sleep(ahead)
        return time.perf_counter() - wall0


def _advance_alone(controller, t0: float, duration: float, realtime, process) -> float:
    """The controller alone, paced at real time by its own clock, the driver `process` (if
    this runner started one) checked alive every LIVENESS_CHUNK. Returns the wall seconds."""
    wall0 = time.perf_counter()
    controller.set_target_realtime_rate(realtime or 1.0)
    end = t0 + duration
    while controller.get_context().get_time() < end - 1e-9:
        controller.AdvanceTo(min(end, controller.get_context().get_time() + LIVENESS_CHUNK))
        check_driver(process, f"during the run, at t={controller.get_context().get_time() - t0:.3f} s")
    return time.perf_counter() - wall0


def run_hardware(*, task: str, mode: str = "stand", lcm_url: str, sim_robot: bool = False,
                 duration: float = 10.0, seed: int = 0, policy: str | None = None,
                 sampler: str | None = None, drop_state_after: float | None = None,
                 scenario_file: str | None = None, realtime: float | None = 1.0, meshcat=None,
                 camera: bool | None = None, lcm: DrakeLcm | None = None, between=None) -> dict:
    """Runs the controller for `duration` s against the robot at `lcm_url` (or the simulated
    driver, `sim_robot`: in this process on memq://, else in a process of its own); returns
    the run's figures (docs/hardware.md §Figures). camera: whether the simulated driver
    publishes the head camera (None: outside stand mode). lcm, between: the memq:// LCM to
    talk on and a callback between two lockstep steps (a test's hostile peer on it)."""
    _check_arguments(mode, lcm_url, sim_robot, duration, drop_state_after, policy)
    scenario = load_scenario(task=task, filename=scenario_file)
    camera = mode != "stand" if camera is None else bool(camera)
    lcm = lcm or make_lcm(lcm_url)
    lockstep = None
    clock = LockstepClock() if sim_robot and lcm_url.startswith("memq://") else time.monotonic
    listener = Listener(lcm, scenario.hardware.channels, clock)
    dt, process = scenario.hardware.control_period, None
    if sim_robot and isinstance(clock, LockstepClock):
        lockstep = Lockstep(MakeRobotDriver(scenario, lcm=lcm, seed=seed, drop_state_after=drop_state_after,
                                            camera=camera, meshcat=meshcat, clock=clock), dt, clock)
    elif sim_robot:  # the driver in a process of its own
        process = spawn_driver(task=task, lcm_url=lcm_url, seed=seed, scenario_file=scenario_file,
                               drop_state_after=drop_state_after, camera=camera)
    try:
        wait_for_first_messages(lcm, listener, scenario, need_camera=mode != "stand",
                                step=lockstep.step_driver if lockstep else None, process=process)
        state, utime, receipt, boot = listener.first_state
        link = HardwareLink(lcm, (state, utime, receipt), listener.camera_info, clock=clock, boot=boot)
        diagram, rec, loop = build_controller(scenario, link, mode=mode, seed=seed, policy=policy,
                                              sampler=sampler, meshcat=meshcat,
                                              realtime=bool(realtime) or lockstep is None)
        controller = Simulator(diagram)
        t0 = start_at_latest_state(controller, lcm, listener, scenario,
                                   step=lockstep.step_driver if lockstep else None, process=process)
        controller.Initialize()
        cpu0 = time.process_time()
        wall = (lockstep.run(controller, t0, duration, realtime, between) if lockstep
                else _advance_alone(controller, t0, duration, realtime, process))
        cpu = time.process_time() - cpu0
    except BaseException:
        stop_driver(process, quiet=True)  # what went wrong first is what is reported
        raise
    driver_figures = stop_driver(process)
    figures = _figures(scenario, mode, controller, rec, loop, lockstep, listener, wall, cpu,
                       sim_robot=sim_robot, lcm_url=lcm_url, t0=t0)
    if process is not None:  # the driver process's own figures and truth
        figures["driver"] = driver_figures
        figures["fell"] = driver_figures["fell"]
        figures["max_command_gap_at_controller_ms"] = figures["max_command_gap_ms"]
        figures["max_command_gap_ms"] = driver_figures["max_command_gap_ms"]  # as the robot side saw them
    return figures


def spawn_driver(*, task, lcm_url, seed, scenario_file, drop_state_after, camera: bool) -> subprocess.Popen:
    """`run.py hardware --driver-only` in a process of its own (udpm://), until stop_driver;
    its stderr goes to a file (the last line names why it died; stop_driver relays it)."""
    argv = [sys.executable, RUN_PY, "hardware", "--driver-only", "--lcm-url", lcm_url, "--task", task,
            "--seed", str(seed), "--duration", str(DRIVER_MAX_DURATION), "--camera", "on" if camera else "off",
            "--json"]
    argv += ["--scenario", scenario_file] if scenario_file else []
    argv += ["--drop-state-after", str(drop_state_after)] if drop_state_after is not None else []
    stderr = tempfile.NamedTemporaryFile("w+", prefix="talos-driver-", suffix=".log", delete=False)
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=stderr, text=True)
    process.stderr_path = stderr.name
    stderr.close()
    return process


def stop_driver(process, quiet: bool = False) -> dict:
    """Interrupts the driver process (it reports its figures on Ctrl-C) and relays its stderr;
    its figures, or DriverDied when it had ended or prints none (unless `quiet`: {})."""
    if process is None:
        return {}
    alive = process.poll() is None
    if alive:
        process.send_signal(signal.SIGINT)
    try:
        out, _ = process.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        out, _ = process.communicate()
    last_words = _driver_last_words(process)
    try:
        with open(process.stderr_path, errors="replace") as f:
            lines = f.read().splitlines()
        os.unlink(process.stderr_path)
        for line in lines[-20:]:
            print(f"driver: {line}", file=sys.stderr)
    except OSError:
        pass
    lines = (out or "").strip().splitlines()
    try:
        figures = json.loads(lines[-1]) if lines else None
    except json.JSONDecodeError:
        figures = None
    if quiet:
        return {}
    if not alive or not isinstance(figures, dict) or "fell" not in figures:
        raise DriverDied(f"the simulated robot driver process ended (exit code {process.returncode}) "
                         f"without its figures{last_words}")
    return figures


def start_at_latest_state(controller, lcm, listener: Listener, scenario, *, step=None, process=None) -> float:
    """The controller's clock set to the utime (the robot's clock) of the first state that
    arrives once the controller is built, and that state held as measured: the robot ran on
    meanwhile, and what waited in the queue was received late (its receipt time would tie
    the receipt clock to the robot's clock wrongly). `step` advances the simulated driver.
    Returns t0."""
    while lcm.HandleSubscriptions(0) > 0:
        pass
    listener.latest_state = None
    timeout = scenario.hardware.first_message_timeout
    deadline = time.monotonic() + timeout
    while listener.latest_state is None:
        if time.monotonic() > deadline:
            raise UserError(f"no valid {scenario.hardware.channels.state} message within {timeout:g} s once "
                            "the controller was built: the robot side stopped sending")
        check_driver(process, "while the controller was built")
        if step is not None:
            step()
        else:
            lcm.HandleSubscriptions(10)
    state, utime, receipt, boot = listener.latest_state
    listener.watch_states = False
    context = controller.get_mutable_context()
    context.SetTime(utime * 1e-6)
    watchdog = controller.get_system().GetSubsystemByName("station").GetSubsystemByName("state_watchdog")
    watchdog.set_measured(watchdog.GetMyMutableContextFromRoot(context), state, utime, receipt, boot)
    return utime * 1e-6


def _status(system, context, port: str, fields) -> dict:
    value = system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(context))
    return dict(zip(fields, (float(v) for v in value)))


def _safety_figures(station, root, listener: Listener, wall: float) -> dict:
    """The watchdog's, the guard's and the decoders' figures (docs/hardware.md §Figures)."""
    w = _status(station, root, "watchdog.status", WATCHDOG_FIELDS)
    g = _status(station, root, "command_guard.status", GUARD_FIELDS)
    wrenches = station.GetOutputPort("wrenches.status").Eval(station.GetMyContextFromRoot(root))
    camera = station.GetSubsystemByName("camera_decoder")
    cam = camera.GetOutputPort("camera.status").Eval(camera.GetMyContextFromRoot(root))
    ch = listener._channels
    undecodable = {ch.state: int(w["rejected_undecodable"]), ch.estop: int(g["undecodable"]),
                   ch.wrenches: int(wrenches[2]), ch.camera: int(cam[1])}
    for channel, n in listener.undecodable.items():  # the runner's own subscriptions
        undecodable[channel] = undecodable.get(channel, 0) + n
    return {"commands_sent": listener.commands, "commands_per_s": round(listener.commands / wall, 1),
            "max_command_gap_ms": round(listener.max_command_gap * 1e3, 2),
            "states_received": int(w["states_received"]), "rejected_states": int(w["states_rejected"]),
            "rejected_states_by_reason": {r: int(w[f"rejected_{r}"]) for r in REJECT_REASONS if w[f"rejected_{r}"]},
            "undecodable_messages": sum(undecodable.values()),
            "undecodable_by_channel": {c: n for c, n in undecodable.items() if n},
            "max_state_age_ms": round(w["max_age_ms"], 2), "max_age_at_receipt_ms": round(w["max_age_at_receipt_ms"], 2),
            "watchdog_tripped": bool(w["tripped"] > 0.5), "watchdog_trips": int(w["trips"]),
            "overruns": int(w["overruns"]), "max_tick_gap_ms": round(w["max_tick_gap_ms"], 2),
            "first_command_step_rad": round(g["first_command_step_rad"], 5),
            "max_command_step_rad": round(g["max_step_rad"], 5),
            "estop": bool(g["estop"] > 0.5), "following_error_tripped": bool(g["following_error_tripped"] > 0.5),
            "max_following_error_rad": round(g["max_following_error_rad"], 4),
            "commands_rejected": int(g["commands_rejected"]),
            "image_frames": int(cam[0]), "image_bytes_per_frame": round(float(cam[2]) / max(cam[0], 1)),
            "image_bytes_per_s": round(float(cam[2]) / wall, 1)}


def _figures(scenario, mode, controller, rec, loop, lockstep, listener, wall, cpu, *, sim_robot, lcm_url, t0) -> dict:
    root = controller.get_context()
    diagram = controller.get_system()
    station = diagram.GetSubsystemByName("station")
    frames = rec.frames(root)
    sim_time = root.get_time() - t0
    figures = {"task": scenario.task, "mode": mode, "lcm_url": lcm_url, "sim_robot": sim_robot,
               "receipt_clock": "lockstep" if lockstep else "monotonic",
               "sim_time_s": round(float(sim_time), 3), "wall_s": round(wall, 2),
               "real_time_factor": round(float(sim_time) / wall, 3),
               "cpu_s_per_sim_s": round(cpu / max(float(sim_time), 1e-9), 3),
               "cpu_of": "controller and driver" if lockstep else "controller"}
    figures |= _safety_figures(station, root, listener, wall)
    if lockstep is not None:
        driver_context = lockstep.sim.get_context()
        receiver = lockstep.driver.diagram.GetSubsystemByName("command_receiver")
        figures["driver"] = {k: (round(v, 2) if k == "max_command_gap_ms" else int(v)) for k, v in
                             _status(receiver, driver_context, "driver.status", DRIVER_FIELDS).items()}
        truth = lockstep.driver.recorder.frames(driver_context)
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
    `camera` False sends no images. Its camera info goes out as soon as it is built (a
    controller waiting for it knows the driver is up while the renderer starts)."""
    check_lcm_url(lcm_url)
    if not (np.isfinite(duration) and duration > 0):
        raise UserError(f"--duration: expected a finite number of seconds > 0, got {duration}")
    scenario = load_scenario(task=task, filename=scenario_file)
    driver = MakeRobotDriver(scenario, lcm=make_lcm(lcm_url), seed=seed,
                             drop_state_after=drop_state_after, meshcat=meshcat, camera=camera)
    sim = Simulator(driver.diagram)
    if camera:
        info = driver.diagram.GetSubsystemByName("camera_info_publisher")
        info.ForcedPublish(info.GetMyContextFromRoot(sim.get_context()))
    sim.set_target_realtime_rate(1.0)
    print(f"robot driver: simulating {task} on {lcm_url} for {duration:g} s (Ctrl-C ends it)",
          file=sys.stderr, flush=True)
    wall0 = time.perf_counter()
    try:
        while sim.get_context().get_time() < duration - 1e-9:
            sim.AdvanceTo(min(duration, sim.get_context().get_time() + 0.1))
    except KeyboardInterrupt:  # the controller's runner (or a person) ends the driver
        pass
    wall = time.perf_counter() - wall0
    truth = driver.recorder.frames(sim.get_context())
    receiver = driver.diagram.GetSubsystemByName("command_receiver")
    status = _status(receiver, sim.get_context(), "driver.status", DRIVER_FIELDS)
    return {"task": task, "driver": True, "boot": driver.boot, "sim_time_s": round(sim.get_context().get_time(), 3),
            "wall_s": round(wall, 2), "real_time_factor": round(sim.get_context().get_time() / max(wall, 1e-9), 3),
            "fell": metrics.fell_recorded({"robot.state": truth["sim.robot.state"]})} | \
        {k: (round(v, 2) if k == "max_command_gap_ms" else int(v)) for k, v in status.items()}

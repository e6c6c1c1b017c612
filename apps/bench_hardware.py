"""`run.py bench hardware`: the controller and the simulated driver in two processes over
udpm://, as on the robot, inside a network namespace of the benchmark's own.

Its traffic never leaves this machine: the benchmark makes a network namespace (`ip netns`)
with only the loopback interface up and a multicast route on it, runs the controller there
(`run.py hardware --sim-robot` on udpm://, which spawns the driver, also there), and removes
the namespace afterwards, whatever happened. That needs root; without it the benchmark
refuses with one error line. It reports what the controller saw (docs/hardware.md §Bench):
commands per second and the largest gap between two commands at the robot side, the largest
state age at receipt, watchdog trips and overruns, the controller's CPU per simulated second
and the image bandwidth. On a machine that cannot hold real time with both processes, the
figures say so and the watchdog trips: the bench checks that every state older than
hardware.max_state_age at receipt tripped it.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

from apps.hardware import RUN_PY
from apps.modes import MODES
from common.errors import UserError
from diagrams.scenario import load_scenario

BENCH_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"  # ttl 0: not even routed off the host
MULTICAST = "224.0.0.0/4"
RUN_SLACK_S = 300.0  # s (wall) beyond the duration: imports, builds, a machine far below real time


def _ip(*args: str) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise UserError(f"bench hardware: `ip {' '.join(args)}` failed: {result.stderr.strip() or result.returncode}")


def _namespace_links(namespace: str) -> list:
    out = subprocess.run(["ip", "-n", namespace, "-o", "link", "show"], capture_output=True, text=True, check=True)
    return [line.split(":")[1].strip().split("@")[0] for line in out.stdout.splitlines() if line.strip()]


def check_can_bench() -> None:
    """UserError unless a network namespace can be made here (root and iproute2)."""
    if shutil.which("ip") is None:
        raise UserError("bench hardware: needs `ip` (iproute2) to make its own network namespace, so that its "
                        "udpm:// traffic never leaves this machine")
    if os.geteuid() != 0:
        raise UserError("bench hardware: needs root to make its own network namespace (ip netns), so that its "
                        "udpm:// traffic never leaves this machine; run it as root, or run "
                        "`run.py hardware --lcm-url memq:// --sim-robot` (one process, no network)")


def bench_hardware(*, task: str, mode: str = "stand", duration: float = 10.0, seed: int = 0,
                   sim_robot: bool = False, camera: bool = True) -> dict:
    """Runs `run.py hardware --sim-robot` on udpm:// for `duration` s inside a network
    namespace with loopback alone; returns its figures and the bench's. camera: whether the
    simulated driver renders and sends the head camera (the image bandwidth; the rendering
    costs the driver most of its time on a CPU)."""
    if not sim_robot:
        raise UserError("bench hardware: expected --sim-robot (the benchmark runs the simulated driver in a "
                        "second process; it never talks to a robot)")
    if mode not in MODES:
        raise UserError(f"--mode: expected one of {', '.join(MODES)}, got {mode!r}")
    scenario = load_scenario(task=task)  # bad input fails here, before any namespace exists
    check_can_bench()
    namespace = f"talos-bench-{os.getpid()}"
    _ip("netns", "add", namespace)
    try:
        _ip("-n", namespace, "link", "set", "lo", "up")
        _ip("-n", namespace, "route", "add", MULTICAST, "dev", "lo")
        links = _namespace_links(namespace)
        if links != ["lo"]:
            raise UserError(f"bench hardware: namespace {namespace} has interfaces {links}, expected lo alone")
        argv = ["ip", "netns", "exec", namespace, sys.executable, RUN_PY, "hardware", "--lcm-url", BENCH_LCM_URL,
                "--sim-robot", "--task", task, "--mode", mode, "--duration", str(duration), "--seed", str(seed),
                "--camera", "on" if camera else "off", "--json"]
        print(f"bench hardware: {task} {mode} for {duration:g} s over {BENCH_LCM_URL} in network namespace "
              f"{namespace} (interfaces: {', '.join(links)})", file=sys.stderr, flush=True)
        try:
            run = subprocess.run(argv, stdout=subprocess.PIPE, text=True, timeout=duration + RUN_SLACK_S)
        except subprocess.TimeoutExpired:
            raise UserError(f"bench hardware: the run did not end within {duration + RUN_SLACK_S:g} s") from None
    finally:
        subprocess.run(["ip", "netns", "del", namespace], capture_output=True)
    lines = run.stdout.strip().splitlines()
    if run.returncode != 0 or not lines:
        raise UserError(f"bench hardware: the run ended with exit code {run.returncode} (its error is above)")
    figures = json.loads(lines[-1])
    return _bench_figures(figures, scenario, namespace, links)


def _bench_figures(f: dict, scenario, namespace: str, links: list) -> dict:
    from diagrams.camera import head_camera_config

    fps = head_camera_config(scenario).fps
    limit_ms = scenario.hardware.max_state_age * 1e3
    stale = max(f["max_age_at_receipt_ms"], f["max_state_age_ms"]) > limit_ms
    driver = f.get("driver", {})
    return {"bench": "hardware", "namespace": namespace, "namespace_interfaces": links,
            "lcm_url": f["lcm_url"], "task": f["task"], "mode": f["mode"],
            "sim_time_s": f["sim_time_s"], "wall_s": f["wall_s"], "real_time_factor": f["real_time_factor"],
            "commands_per_s": f["commands_per_s"], "max_command_gap_ms": f["max_command_gap_ms"],
            "max_command_gap_at_controller_ms": f.get("max_command_gap_at_controller_ms"),
            "max_age_at_receipt_ms": f["max_age_at_receipt_ms"], "max_state_age_ms": f["max_state_age_ms"],
            "watchdog_tripped": f["watchdog_tripped"], "watchdog_trips": f["watchdog_trips"],
            "overruns": f["overruns"], "max_tick_gap_ms": f["max_tick_gap_ms"],
            "controller_cpu_s_per_sim_s": f["cpu_s_per_sim_s"],
            "image_frames": f["image_frames"], "image_bytes_per_frame": f["image_bytes_per_frame"],
            "image_bytes_per_s": f["image_bytes_per_s"],
            "image_mbit_per_s_at_camera_rate": round(f["image_bytes_per_frame"] * fps * 8e-6, 3),
            "states_received": f["states_received"], "rejected_states": f["rejected_states"],
            "rejected_states_by_reason": f["rejected_states_by_reason"],
            "undecodable_messages": f["undecodable_messages"],
            "driver_timeouts": driver.get("timeouts"), "driver_real_time_factor": driver.get("real_time_factor"),
            "driver_commands_rejected": driver.get("commands_rejected"),
            "fell": f["fell"], "first_command_step_rad": f["first_command_step_rad"],
            "max_command_step_rad": f["max_command_step_rad"],
            "every_stale_state_tripped_the_watchdog": (not stale) or f["watchdog_tripped"]}

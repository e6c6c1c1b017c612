"""`run.py bench seiko`: SEIKO's compute time and a physical benchmark in the simulated
reach station (docs/seiko.md), with SEIKO's default weights.

Script (one simulation, seed 0, in-distribution platforms):
 1. double support: the left hand, at a pose forward and 0.4 m down (the trunk must lean),
    is pushed forward (command far ahead, SEIKO clamps it) until the retargeting saturates
    (the feet's CoP bound and the torso's torque limit); its measured x is the
    double-support reach;
 2. the left hand returns to its start; the right hand goes over the left reach platform,
    down onto its centre, and the contact is enabled; the planned support force ramps up
    (10 N/s); the steady measured normal force is compared with the planned one;
 3. the left hand is pushed forward again: the supported reach (the support carries the
    CoM past the feet); reach_gain_m = difference;
 4. the left hand returns; the contact is disabled (and the hand command lifted 3 cm, which
    takes effect only at the release): the force is driven to zero at the rate limit and
    released; the measured normal force is sampled every 10 ms for the release step figure.
"""
from __future__ import annotations

import dataclasses as dc
import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from common import signals, timing
from common import metrics
from diagrams.scenario import SeikoWeights, load_scenario
from diagrams.station import station_plant
from diagrams.whole_body import build_whole_body
from systems.robot_model import BALL_RADIUS

SAMPLE = 0.01  # s


class SeikoRun:
    """A whole-body simulation with helpers to script the hand commands."""

    def __init__(self, scenario, seed=0, retarget_params=None, controller_params=None):
        self.diagram, parts = build_whole_body(scenario, seed=seed, retarget_params=retarget_params,
                                               controller_params=controller_params, log_period=SAMPLE)
        self.station, self.wb, self.src, self.logs = parts["station"], parts["whole_body"], parts["source"], parts["logs"]
        self.sim = Simulator(self.diagram)
        self.ctx = self.sim.get_mutable_context()
        self.sim.Initialize()
        self.plant = station_plant(self.station)
        self.robot = self.plant.GetModelInstanceByName("talos")
        self.pc = self.plant.GetMyContextFromRoot(self.ctx)
        self.sc = self.src.GetMyContextFromRoot(self.ctx)
        self.rc = self.wb.retargeting.GetMyContextFromRoot(self.ctx)
        self.stc = self.station.GetMyContextFromRoot(self.ctx)
        self.start = {h: self.src.pose(self.sc, h) for h in signals.HANDS}
        self.wall = 0.0

    def advance(self, dt):
        w = time.perf_counter()
        self.sim.AdvanceTo(self.ctx.get_time() + dt)
        self.wall += time.perf_counter() - w

    def command(self, hand, xyz=None, contact=None):
        if xyz is not None:
            pose = self.start[hand].copy()
            pose[:3] = xyz
            self.src.set_pose(self.sc, hand, pose)
        if contact is not None:
            self.src.set_contact(self.sc, hand, contact)

    def hand_position(self, e):
        frame = self.wb.retargeting.core.frames[e]
        return self.plant.CalcRelativeTransform(self.pc, self.plant.world_frame(),
                                                self.plant.GetFrameByName(frame.name(), self.robot)).translation()

    def retargeted_position(self, e):
        return self.wb.retargeting.GetOutputPort(signals.pose_retargeted(e)).Eval(self.rc)[:3]

    def measured_wrench(self, e):
        return self.station.GetOutputPort(signals.wrench_measured(e)).Eval(self.stc)

    def seiko_state(self):
        return self.wb.retargeting.state(self.rc)

    def log(self, name):
        lg = self.logs[name].FindLog(self.ctx)
        return lg.sample_times(), lg.data()

    def fell(self) -> bool:
        _, x = self.log("state")
        return metrics.fell(x[4:7].T, x[0:4].T)

    def push_forward(self, hand_xyz, seconds=8.0, reach=0.6):
        """Pushes the left hand command far forward; returns the measured hand x when
        the retargeting has saturated (mean over the last 0.5 s)."""
        self.command("left_hand", hand_xyz + np.array([reach, 0.0, 0.0]))
        xs = []
        t_end = self.ctx.get_time() + seconds
        while self.ctx.get_time() < t_end - 1e-9:
            self.advance(0.1)
            xs.append(self.hand_position("left_hand")[0])
        return float(np.mean(xs[-5:]))


def _double_support_reach(run: SeikoRun, reach_pose, lh0, say) -> float:
    """Step 1: the double-support reach, then the left hand back to its start."""
    run.command("left_hand", reach_pose)
    run.advance(2.0)
    x_double = run.push_forward(reach_pose)
    say(f"double support: left hand x = {x_double:.3f}")
    run.command("left_hand", lh0)  # back to the start pose: the support is placed standing upright
    run.advance(3.0)
    return x_double


def _place_support(run: SeikoRun, top, contact_xy, say) -> tuple[float, float]:
    """Step 2: the right hand onto the platform (up, over, down, enable) and the force ramp;
    returns the steady measured and planned normal forces (N)."""
    rh0 = run.start["right_hand"][:3]
    run.command("right_hand", np.array([rh0[0], rh0[1], top[2] + 0.2]))
    run.advance(1.5)
    run.command("right_hand", np.r_[contact_xy, top[2] + BALL_RADIUS + 0.04])
    run.advance(2.5)
    run.command("right_hand", np.r_[contact_xy, top[2] + BALL_RADIUS])  # on the surface
    run.advance(1.5)
    run.command("right_hand", contact=1.0)
    target = run.wb.retargeting.params.hand_force_target
    for _ in range(int(target / run.wb.retargeting.params.hand_wrench_rate) + 3):
        run.advance(1.0)
    run.advance(2.0)
    t, meas = run.log("right_hand.wrench")
    _, plan = run.log("right_hand.wrench_planned")
    last = t >= t[-1] - 1.0
    f_meas, f_plan = float(np.mean(meas[5, last])), float(np.mean(plan[5, last]))
    say(f"support: measured {f_meas:.1f} N, planned {f_plan:.1f} N, controller "
        f"offsets {run.wb.controller.GetMyContextFromRoot(run.ctx).get_discrete_state(0).value()[18:24].round(1)}")
    return f_meas, f_plan


def _supported_reach(run: SeikoRun, reach_pose, lh0, say) -> float:
    """Step 3: the supported reach, then the left hand back upright before the release."""
    run.command("left_hand", reach_pose)
    run.advance(3.0)
    x_support = run.push_forward(reach_pose)
    say(f"supported: left hand x = {x_support:.3f}")
    run.command("left_hand", reach_pose)
    run.advance(3.0)
    run.command("left_hand", lh0)  # upright again before the release
    run.advance(5.0)
    return x_support


def _release(run: SeikoRun, top, contact_xy, say) -> tuple[float | None, float]:
    """Step 4: disable the contact; returns (seconds to the release or None, the largest
    10 ms step of the measured normal force from the request on)."""
    t_dis = run.ctx.get_time()
    # disable and lift: the pose command is ignored until the release, then the hand rises
    run.command("right_hand", np.r_[contact_xy, top[2] + BALL_RADIUS + 0.03], contact=0.0)
    t_rel = None
    for _ in range(400):
        run.advance(0.1)
        if run.seiko_state().effectors["right_hand"].phase == 0:
            t_rel = run.ctx.get_time()
            break
    run.advance(0.5)
    t, meas = run.log("right_hand.wrench")
    window = t >= t_dis
    fz = meas[5, window]
    release_step = float(np.max(np.abs(np.diff(fz)))) if fz.size > 1 else float("nan")
    if fz.size > 1:
        i = int(np.argmax(np.abs(np.diff(fz))))
        say(f"release: largest step {release_step:.1f} N at {t[window][i + 1] - t_dis:.2f} s after the "
            f"request (released after {None if t_rel is None else round(t_rel - t_dis, 2)} s); "
            f"measured normal force around it: {np.round(fz[max(0, i - 8):i + 6], 1).tolist()}")
    run.command("right_hand", np.r_[contact_xy, top[2] + 0.2])
    run.advance(1.5)
    return (None if t_rel is None else t_rel - t_dis), release_step


def bench_seiko(seed: int = 0, verbose: bool = True, reach_offset=(0.0, -0.1, -0.4),
                retarget_params=None, controller_params=None) -> dict:
    scenario = load_scenario(task="reach")
    scenario.seiko = SeikoWeights()  # SEIKO's defaults, not the weights the reach task pins
    run = SeikoRun(scenario, seed=seed, retarget_params=retarget_params, controller_params=controller_params)
    timing.reset()
    say = (lambda *a: print(*a, file=sys.stderr, flush=True)) if verbose else (lambda *a: None)
    top = run.plant.GetFrameByName("left_top").CalcPoseInWorld(run.pc).translation()
    contact_xy = top[:2].copy()  # the platform's centre
    lh0 = run.start["left_hand"][:3]
    reach_pose = lh0 + np.asarray(reach_offset, float)  # forward and down: the torso must lean
    x_double = _double_support_reach(run, reach_pose, lh0, say)
    f_meas, f_plan = _place_support(run, top, contact_xy, say)
    x_support = _supported_reach(run, reach_pose, lh0, say)
    release_s, release_step = _release(run, top, contact_xy, say)
    ret_ms = np.array(timing.recent_ms("seiko_retargeting"))
    ctl_ms = np.array(timing.recent_ms("seiko_controller"))
    n = min(len(ret_ms), len(ctl_ms))
    s = run.seiko_state()
    sim_time = run.ctx.get_time()
    return {
        "retarget_ms_median": round(float(np.median(ret_ms)), 3),
        "controller_ms_median": round(float(np.median(ctl_ms)), 3),
        "tick_ms_p99": round(float(np.percentile(ret_ms[:n] + ctl_ms[:n], 99)), 3),
        "tick_hz": round(1.0 / run.wb.retargeting.params.dt, 1),
        "reach_double_support_x_m": round(x_double, 4),
        "reach_supported_x_m": round(x_support, 4),
        "reach_gain_m": round(x_support - x_double, 4),
        "support_force_n": round(f_meas, 2),
        "support_force_planned_n": round(f_plan, 2),
        "force_tracking_rel_err": round(abs(f_meas - f_plan) / max(f_plan, 1e-9), 4),
        "release_s": round(release_s, 2) if release_s is not None else None,
        "release_max_step_n": round(release_step, 3),
        "qp_failures": int(s.qp_failures),
        "rejected_commands": int(s.rejected_commands),
        "fell": run.fell(),
        "base_tilt_max_deg": round(float(metrics.base_tilt_deg(run.log("state")[1][0:4].T).max()), 1),
        "sim_time_s": round(sim_time, 2),
        "seiko_weights": dc.asdict(scenario.seiko) if retarget_params is None else "custom",
        "sim_real_time_factor": round(sim_time / run.wall, 3),
    }

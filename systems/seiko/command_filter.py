"""SEIKO's command pipeline of a free hand (docs/seiko.md §Command filtering): an invalid
command (NaN/inf, zero quaternion) is rejected and the last valid one held; a valid one is
clamped into a sphere around the retargeted pose, low-passed at 2 Hz, then approached with
per-axis bang-bang velocity and acceleration limits. Plain floats (seiko_math's 9-tuple
forms): some twenty 3-vector and 3x3 operations per hand, where numpy's per-call overhead
would dominate."""
from __future__ import annotations

import dataclasses as dc
import logging
import math
import typing

import numpy as np

from systems.robot_model import HAND_EFFECTORS
from systems.seiko.params import FREE
from systems.seiko_math import clamp3, exp9, log9, mat9, mul9, mul9t, quat9

if typing.TYPE_CHECKING:
    from systems.seiko.kinematics import Kinematics
    from systems.seiko.params import SeikoParams, SeikoState

log = logging.getLogger("seiko")


@dc.dataclass
class CommandFilter:
    """Per-effector command pipeline: sphere clamp -> 2 Hz low-pass -> bang-bang limits."""

    p_lp: np.ndarray  # low-passed position (3)
    R_lp: np.ndarray  # low-passed orientation (3 x 3)
    p: np.ndarray  # filtered position, what the QP tracks (3)
    R: np.ndarray  # filtered orientation (3 x 3)
    v: np.ndarray = dc.field(default_factory=lambda: np.zeros(3))  # its linear velocity
    w: np.ndarray = dc.field(default_factory=lambda: np.zeros(3))  # its angular velocity

    @staticmethod
    def at(p, R) -> "CommandFilter":
        return CommandFilter(p.copy(), R.copy(), p.copy(), R.copy())

    def copy(self) -> "CommandFilter":
        return CommandFilter(self.p_lp.copy(), self.R_lp.copy(), self.p.copy(), self.R.copy(),
                             self.v.copy(), self.w.copy())


def bang_bang(err, vel, vmax: float, amax: float, dt: float):
    """Per-axis time-optimal approach of an error to zero: returns (step, new velocity), as
    lists. (Plain floats: three axes, where numpy's per-call overhead would dominate.)"""
    out = []
    da = amax * dt
    for e, v in zip(err, vel):
        a = abs(e)
        v_des = math.copysign(min(vmax, math.sqrt(2.0 * amax * a)), e) if e != 0.0 else 0.0
        if abs(v_des) * dt > a:  # never overshoot within one tick
            v_des = e / dt
        out.append(v + min(da, max(-da, v_des - v)))
    return [v * dt for v in out], out


def filter_command(p: SeikoParams, state: SeikoState, e: str, cmd: np.ndarray, X_ret) -> None:
    """Runs effector e's command pipeline in place (the command is valid); X_ret: the
    effector's retargeted (position, rotation)."""
    dt = p.dt
    f = state.filters[e]
    p_ret, R_ret = X_ret[0].tolist(), mat9(X_ret[1])
    c = cmd.tolist()
    dc_, clamped_p = clamp3((c[0] - p_ret[0], c[1] - p_ret[1], c[2] - p_ret[2]), p.clamp_radius_pos)
    rc, clamped_r = clamp3(log9(mul9t(quat9(c[3:7]), R_ret)), p.clamp_radius_rot)
    state.command_clamped = state.command_clamped or clamped_p or clamped_r
    R_c = mul9(exp9(rc), R_ret)
    a = 1.0 - math.exp(-2.0 * math.pi * p.lowpass_hz * dt)
    p_lp = [lp + a * (pr + d - lp) for lp, pr, d in zip(f.p_lp.tolist(), p_ret, dc_)]
    R_lp0 = mat9(f.R_lp)
    R_lp = mul9(exp9([a * x for x in log9(mul9t(R_c, R_lp0))]), R_lp0)
    p_f = f.p.tolist()
    step, v = bang_bang([x - y for x, y in zip(p_lp, p_f)], f.v.tolist(), p.max_lin_vel, p.max_lin_acc, dt)
    R_f = mat9(f.R)
    rstep, w = bang_bang(log9(mul9t(R_lp, R_f)), f.w.tolist(), p.max_ang_vel, p.max_ang_acc, dt)
    f.p_lp, f.R_lp = np.array(p_lp), np.array(R_lp).reshape(3, 3)
    f.p, f.v = np.array([x + s for x, s in zip(p_f, step)]), np.array(v)
    f.R, f.w = np.array(mul9(exp9(rstep), R_f)).reshape(3, 3), np.array(w)


def valid_pose_command(cmd) -> bool:
    """A 7-vector of finite numbers whose quaternion is not zero."""
    cmd = np.asarray(cmd, float)
    if cmd.shape != (7,) or not np.isfinite(cmd).all():
        return False
    w, x, y, z = cmd[3:7].tolist()
    return math.sqrt(w * w + x * x + y * y + z * z) > 1e-6


def take_pose_commands(s: SeikoState, pose_commands: dict) -> None:
    """Input validation: a NaN/inf/degenerate command is rejected, the last valid held."""
    for e in HAND_EFFECTORS:
        cmd = pose_commands.get(e)
        if cmd is None:
            continue
        if valid_pose_command(cmd):
            s.last_command[e] = np.array(cmd, float)
        else:
            s.rejected_commands += 1
            s.last_rejected = True
            if s.rejected_commands <= 5 or s.rejected_commands % 500 == 0:
                log.warning("SEIKO: rejected %s.pose_command %s (not finite or zero quaternion); "
                            "holding the last valid command (%d rejected so far)",
                            e, np.asarray(cmd).tolist(), s.rejected_commands)


def filter_free_hands(p: SeikoParams, s: SeikoState, kin: Kinematics) -> None:
    """A free hand's command through its filter; a hand in contact resets its filter."""
    for e in HAND_EFFECTORS:
        if s.effectors[e].phase == FREE:
            filter_command(p, s, e, s.last_command[e], kin.poses[e])
        else:
            pe, Re = kin.poses[e]
            s.filters[e] = CommandFilter.at(pe, Re)

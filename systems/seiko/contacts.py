"""SEIKO's contacts (docs/seiko.md §Contact switching): the phase machine of each effector,
FREE -> ENABLED (normal-force minimum ramping up) -> DISABLING (force driven to zero at the
rate limit) -> FREE, the wrench target each phase pulls toward, and the contact wrench
cone's rows."""
from __future__ import annotations

import logging
import math

import numpy as np

from systems.robot_model import CONTACT_EFFECTORS, EFFECTORS
from systems.seiko.command_filter import CommandFilter
from systems.seiko.kinematics import Kinematics
from systems.seiko.params import DISABLING, ENABLED, FREE, EffectorState, SeikoParams, SeikoState
from systems.seiko_math import R_to_quat_wxyz

log = logging.getLogger("seiko")


def force_range(kind: str, p: SeikoParams) -> tuple:
    """(min, max) normal force of an enabled contact: a foot ("plane") or a hand ("point")."""
    return p.foot_force if kind == "plane" else p.hand_force


def wrench_rate(kind: str, p: SeikoParams) -> float:
    """Wrench-rate limit (N/s, Nm/s) of a contact."""
    return p.foot_wrench_rate if kind == "plane" else p.hand_wrench_rate


def wrench_layout(effectors: dict, kinds: dict, nv: int):
    """[(effector, first variable index, size)] of the enabled contacts, after dv, and the
    number of variables."""
    out, k = [], nv
    for e in EFFECTORS:
        if effectors[e].phase != FREE:
            n = 6 if kinds[e] == "plane" else 3
            out.append((e, k, n))
            k += n
    return out, k


def contact_rows(kind: str, p: SeikoParams):
    """Inequality rows C w <= 0 on the local wrench [tau; f] (plane) or force f (point),
    without the normal-force bounds (those are separate rows n^T f in [fmin, fmax])."""
    mu = p.friction
    if kind == "point":
        return np.array([[1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu]], float)
    X, Y = p.cop_x, p.cop_y
    rows = []
    # friction pyramid on forces (columns 3..5)
    for r in ([0, 0, 0, 1, 0, -mu], [0, 0, 0, -1, 0, -mu], [0, 0, 0, 0, 1, -mu], [0, 0, 0, 0, -1, -mu]):
        rows.append(r)
    # CoP: |tau_x| <= Y fz, |tau_y| <= X fz
    rows += [[1, 0, 0, 0, 0, -Y], [-1, 0, 0, 0, 0, -Y], [0, 1, 0, 0, 0, -X], [0, -1, 0, 0, 0, -X]]
    # yaw rows of the rectangular contact wrench cone (Caron et al. 2015)
    for s1 in (1, -1):
        for s2 in (1, -1):
            # tau_z >= -mu(X+Y) fz + |Y fx - mu tau_x| + |X fy - mu tau_y|
            rows.append([-s1 * mu, -s2 * mu, -1, s1 * Y, s2 * X, -mu * (X + Y)])
            # tau_z <= mu(X+Y) fz - |Y fx + mu tau_x| - |X fy + mu tau_y|
            rows.append([s1 * mu, s2 * mu, 1, s1 * Y, s2 * X, -mu * (X + Y)])
    return np.array(rows, float)


def held_contact(kind: str, p: SeikoParams, pose, time: float) -> EffectorState:
    """An effector in contact where it is (the initial state's feet): enabled, its
    normal-force minimum at the nominal one (a point contact's orientation is free)."""
    pe, Re = pose
    return EffectorState(phase=ENABLED, p_contact=pe.copy(), R_contact=(Re.copy() if kind == "plane" else np.eye(3)),
                         fmin=force_range(kind, p)[0], switch_time=time)


def take_contact_commands(s: SeikoState, contact_commands: dict) -> None:
    """A non-finite contact command is rejected and the last one held; else >= 0.5 is on."""
    for e in CONTACT_EFFECTORS:
        c = contact_commands.get(e)
        if c is None:
            continue
        c = float(np.asarray(c).reshape(-1)[0]) if np.size(c) else math.nan
        if not math.isfinite(c):
            s.rejected_commands += 1
            s.last_rejected = True
            log.warning("SEIKO: rejected %s.contact_command %r; holding %s", e, c,
                        s.last_contact_command[e])
        else:
            s.last_contact_command[e] = 1.0 if c >= 0.5 else 0.0


def switch_contact(s: SeikoState, e: str, kind: str, kin: Kinematics, wrench_measured, p: SeikoParams) -> None:
    """Effector e's contact phase after its command (FREE -> ENABLED -> DISABLING -> FREE)."""
    dt = p.dt
    st = s.effectors[e]
    want = s.last_contact_command[e] >= 0.5
    if want and st.phase == FREE:
        pe, Re = kin.poses[e]
        st.phase, st.p_contact, st.R_contact = ENABLED, pe.copy(), np.eye(3)
        st.wrench, st.fmin, st.switch_time = np.zeros(6), 0.0, s.time
        log.info("SEIKO: %s contact enabled at %s", e, np.round(pe, 3).tolist())
    elif want and st.phase == DISABLING:
        st.phase = ENABLED  # disable withdrawn: ramp the minimum up again
    elif not want and st.phase == ENABLED:
        st.phase, st.fmin = DISABLING, 0.0
        log.info("SEIKO: %s contact disabling (normal force %.1f N)", e,
                 float(st.R_contact[:, 2] @ st.wrench[3:]))
    elif st.phase == DISABLING:
        fn = float(st.R_contact[:, 2] @ st.wrench[3:])
        meas = None if wrench_measured is None else wrench_measured.get(e)
        unloaded = meas is None or kind == "plane" or \
            float(st.R_contact[:, 2] @ np.asarray(meas)[3:]) <= p.hand_release_force
        if fn <= dt * wrench_rate(kind, p) + 1e-9 and unloaded:
            st.phase, st.wrench, st.switch_time = FREE, np.zeros(6), s.time
            pe, Re = kin.poses[e]
            s.filters[e] = CommandFilter.at(pe, Re)
            s.last_command[e] = np.concatenate([pe, R_to_quat_wxyz(Re)])
            log.info("SEIKO: %s contact released", e)
    if st.phase == ENABLED:
        nominal = force_range(kind, p)[0]
        st.fmin = min(nominal, st.fmin + dt * wrench_rate(kind, p))


def wrench_target(st: EffectorState, e: str, kind: str, w_cur: np.ndarray, wrench_measured,
                  p: SeikoParams) -> tuple:
    """(weight, target) of the wrench cost of a contact being released or an enabled hand
    (an enabled foot's cost is the centred-CoP one of the QP assembly)."""
    if st.phase == DISABLING:
        # one rate-limited step toward zero per tick (no sudden urge to unload)
        nrm = float(np.linalg.norm(w_cur))
        target = w_cur * max(0.0, 1.0 - p.dt * wrench_rate(kind, p) / nrm) if nrm > 0 else np.zeros(len(w_cur))
        return p.w_wrench_disable, target
    # an enabled hand: its normal force toward the target
    fn_target = p.hand_force_target
    if wrench_measured is not None and e in wrench_measured:
        fn_meas = float(st.R_contact[:, 2] @ np.asarray(wrench_measured[e])[3:])
        fn_plan = float(st.R_contact[:, 2] @ st.wrench[3:])
        if fn_meas < 0.5 * fn_plan - p.hand_force_gate:
            # the measured force does not follow (hand in the air?): no more load
            fn_target = min(fn_target, fn_plan)
    return p.w_wrench_hand, st.R_contact[:, 2] * fn_target

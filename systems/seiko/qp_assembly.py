"""SEIKO's QP of one tick (docs/seiko.md §Retargeting QP): its costs, constraints and
bounds, built as matrices, scaled, and solved on MathematicalProgram by the hot-started
active set of systems/seiko_qp.py; and the one-off QP of the initial contact wrenches.

Variables: x = [dv (28: floating base [w, v] + 22 joints, one tick's displacement),
                dλ (6 per enabled foot, 3 per enabled point contact)].
Joint torques are eliminated: tau = -(g(q) + sum J_i^T w_i)[joints]; the six floating-base
rows of the equilibrium are equality constraints (written as the net wrench about the world
origin, with the current residual so drift is corrected).
"""
from __future__ import annotations

import numpy as np
from pydrake.solvers import MathematicalProgram

from systems.robot_model import CONTACT_EFFECTORS, EFFECTORS, HALF_SITTING, HAND_EFFECTORS, JOINTS
from systems.seiko.contacts import contact_rows, force_range, wrench_layout, wrench_rate, wrench_target
from systems.seiko.kinematics import Kinematics, SeikoRobot
from systems.seiko.params import DISABLING, FREE, SeikoParams, SeikoState
from systems.seiko.torque_jacobian import TorqueJacobian
from systems.seiko_math import clamp3, clamped_pose_error, cross, log9, mat9, mul9t, quat9, skew
from systems.seiko_qp import EMPTY, SeikoQpSolver, make_qp_solver


class QpAssembly:
    """The tick's QP on one robot with one set of parameters.

    Scratch, not state: the per-shape solvers and scales and the contact-frame memo are set
    before they are read (or are pure functions of their key); whatever a tick hands to the
    next, the warm start included, is in SeikoState.
    """

    def __init__(self, robot: SeikoRobot, p: SeikoParams, fd: TorqueJacobian, reset_posture: dict | None = None):
        self.robot, self.p, self.fd = robot, p, fd
        nv = robot.nv
        posture = dict(HALF_SITTING if reset_posture is None else reset_posture)
        self.q_reset = np.array([posture.get(j, 0.0) for j in JOINTS])
        self._w_post = np.array([p.w_posture_torso if j.startswith("torso") else
                                 p.w_posture_legs if j.startswith("leg") else p.w_posture
                                 for j in JOINTS])
        self._solvers = {}  # enabled contacts -> SeikoQpSolver (warm-start data is in the state)
        self._frame_memo = {}  # (effector, R_contact bytes) -> contact_frame's matrices
        self._D = {}  # enabled contacts -> the variables' scale
        # constant parts of the QP
        self._cone = {kind: contact_rows(kind, p) for kind in ("plane", "point")}
        self._diag_v = (np.arange(nv), np.arange(nv))
        self._H_diag_v = np.full(nv, p.w_velocity + p.w_acceleration)
        self._H_diag_v[robot.jv] += self._w_post
        self._H_diag_v[0:3] += p.w_base_rot
        self._foot_target = np.array([0, 0, 0, 0, 0, -robot.mg[2] / 2.0])
        self._foot_wrench_weights = p.w_wrench * np.array([1, 1, 1, 1, 1, 0.01])
        self._vel_step = p.velocity_scale * robot.v_max * p.dt
        self._q_lo_m = robot.q_lo + p.joint_limit_margin
        self._q_hi_m = robot.q_hi - p.joint_limit_margin
        self._torque_lim = p.torque_scale * robot.effort
        self._skew_mg = skew(robot.mg)
        self._eye3 = np.eye(3)
        self._w_com_torque = np.concatenate([np.full(3, p.w_momentum), np.full(len(JOINTS), p.w_torque)])
        # the one-off QP of the initial wrenches; each tick's QP has its SeikoQpSolver
        self.solver, self.options = make_qp_solver(p.solver, osqp_eps=p.osqp_eps, osqp_max_iter=p.osqp_max_iter)

    # ------------------------------------------------------------------ the tick's QP
    def solve(self, s: SeikoState, kin: Kinematics, wrench_measured):
        """(the tick's x = [dv, dλ] or None on failure, the predicted joint torques)."""
        layout, n = wrench_layout(s.effectors, self.robot.kind, self.robot.nv)
        tau = self.robot.joint_torques(kin, s.effectors)
        T = self._torque_rows(s, kin, layout, n, tau)
        local = {e: self.contact_frame(e, s.effectors[e]) for e, _, _ in layout}
        H, g = self._costs(s, kin, layout, n, T, tau, local, wrench_measured)
        A, lb, ub = self._constraints(s, kin, layout, n, T, tau, local)
        lo, hi = self._bounds(s, layout, n)
        y, key = self._solve_scaled(s, layout, H, g, A, lb, ub, lo, hi)
        if y is None:
            return None, tau
        x = self._D[key] * y
        return x, tau + T @ x

    def _torque_rows(self, s, kin, layout, n, tau) -> np.ndarray:
        """T with tau' = tau + T x: d tau / dv (finite differences, a few columns refreshed
        per tick) on dv and -(J_i^T)[joints] on each dλ_i."""
        nv, jv = self.robot.nv, self.robot.jv
        T = np.zeros((len(JOINTS), n))
        if self.fd.slots:
            self.fd.refresh_tick(s, tau, kin)
            T[:, :nv] = s.dtau
        for e, k, m in layout:
            Jt = kin.jacobians[e].T[jv]
            T[:, k:k + m] = -Jt if m == 6 else -Jt[:, 3:]
        return T

    def _costs(self, s, kin, layout, n, T, tau, local, wrench_measured):
        """H, g of sum_i w_i ||A_i x - r_i||^2 (times 2, OSQP's ½ xᵀHx + gᵀx). The
        least-squares terms on dv (free effectors, CoM) and on x (next-step torques) are
        stacked into one weighted system: H = Aᵀ W A, g = -Aᵀ W r in one product each."""
        p, nv, kind = self.p, self.robot.nv, self.robot.kind
        blocks, weights, targets = [], [], []
        # free effectors track their filtered commands (a free foot its frozen pose)
        for e in EFFECTORS:
            st = s.effectors[e]
            if st.phase != FREE:
                continue
            pe, Re = kin.poses_floats[e]
            if e in HAND_EFFECTORS:
                f = s.filters[e]
                err = clamped_pose_error(f.p.tolist(), mat9(f.R), pe, Re, p.pose_clamp_rot, p.pose_clamp_pos)
                wr, wp = (p.w_ball_rot if kind[e] == "point" else p.w_hand_rot), p.w_hand_pos
                if e in CONTACT_EFFECTORS and st.switch_time > 0.0 and s.time - st.switch_time < p.release_hold:
                    wp = p.w_hand_pos_released
            else:
                err = clamped_pose_error(st.p_contact.tolist(), mat9(st.R_contact), pe, Re,
                                         p.pose_clamp_rot, p.pose_clamp_pos)
                wr, wp = p.w_foot_rot, p.w_foot_pos
            blocks.append(kin.jacobians[e]); weights.append(np.array((wr, wr, wr, wp, wp, wp))); targets.append(err)
        nf = 6 * len(blocks)
        # CoM displacement ("momentum") and the next-step joint torques (small)
        A = np.zeros((nf + 3 + T.shape[0], n))
        if blocks:
            A[:nf, :nv] = np.concatenate(blocks)
        A[nf:nf + 3, :nv] = kin.com_jacobian
        A[nf + 3:] = T
        w = np.concatenate(weights + [self._w_com_torque])
        r = np.concatenate(targets + [np.zeros(3), -tau])
        WA = w[:, None] * A
        H = A.T @ WA
        g = -(WA.T @ r)
        # posture (joints toward the reset posture, pelvis upright), velocity, acceleration
        jv = self.robot.jv
        post = np.minimum(np.maximum(self.q_reset - s.q[self.robot.jq], -p.posture_clamp), p.posture_clamp)
        e_base, _ = clamp3(log9(mul9t(mat9(s.R_base_reset), quat9(s.q[:4].tolist()))), p.posture_clamp)
        H[self._diag_v] += self._H_diag_v
        g[jv] -= self._w_post * post
        g[0:3] -= p.w_base_rot * np.array(e_base)
        g[:nv] -= p.w_acceleration * s.dv_prev
        # wrenches toward their targets
        for e, k, m in layout:
            self._wrench_cost(s, e, k, m, H, g, local[e], wrench_measured)
        H *= 2.0
        g *= 2.0
        return H, g

    def _wrench_cost(self, s, e, k, m, H, g, frame, wrench_measured) -> None:
        st = s.effectors[e]
        kind = self.robot.kind[e]
        w_cur = st.wrench if m == 6 else st.wrench[3:]
        sl = slice(k, k + m)
        if kind == "plane" and st.phase != DISABLING:
            # feet: tangential forces and torques toward zero (centred CoP); the normal
            # force is left to the equilibrium (a tiny pull toward an even split)
            H[sl, sl] += frame["LWL"]
            g[sl] -= frame["LW"] @ (frame["L"] @ (frame["target"] - w_cur))
            return
        weight, target = wrench_target(st, e, kind, w_cur, wrench_measured, self.p)
        H[sl, sl] += weight * np.eye(m)
        g[sl] -= weight * (target - w_cur)

    def _constraints(self, s, kin, layout, n, T, tau, local):
        """lb <= A x <= ub: the equilibrium, the contacts held where they are, the contact
        wrench cones on λ + dλ, the joint torque limits (one preallocated matrix, in that
        row order)."""
        p, dt, nv = self.p, self.p.dt, self.robot.nv
        kinds = self.robot.kind
        cones = [self._cone[kinds[e]] for e, _, _ in layout]
        nrows = 6 + sum(m + C.shape[0] + 1 for (_, _, m), C in zip(layout, cones)) + T.shape[0]
        A = np.zeros((nrows, n))
        lb, ub = np.empty(nrows), np.empty(nrows)
        lb[:6] = ub[:6] = self.equilibrium_rows(kin, s.effectors, layout, A[:6])
        r = 6
        for (e, k, m), cone in zip(layout, cones):
            st = s.effectors[e]
            pe, Re = kin.poses_floats[e]
            err = clamped_pose_error(st.p_contact.tolist(), mat9(st.R_contact), pe, Re,
                                     p.pose_clamp_rot, p.pose_clamp_pos)
            A[r:r + m, :nv] = kin.jacobians[e][6 - m:]
            lb[r:r + m] = ub[r:r + m] = err[6 - m:]
            r += m
            # contact wrench cone on λ + dλ, and the normal force range
            frame = local[e]
            c = cone.shape[0]
            blk = A[r:r + c + 1, k:k + m]  # a view
            blk[:c] = frame["C"]
            blk[c] = frame["L"][-1]
            cur = blk @ (st.wrench[6 - m:])
            fn = float(cur[-1])
            rate = dt * wrench_rate(kinds[e], p)
            lo_n = 0.0 if st.phase == DISABLING else min(st.fmin, fn + rate)
            hi_n = max(force_range(kinds[e], p)[1], fn - rate)
            # C (w + dw) <= 0; a row already violated (solver tolerance) may not get worse
            lb[r:r + c] = -np.inf
            lb[r + c] = lo_n - fn
            np.maximum(-cur[:c], 0.0, out=ub[r:r + c])
            ub[r + c] = hi_n - fn
            r += c + 1
        lim = self._torque_lim
        A[r:] = T
        lb[r:] = np.minimum(-lim, tau) - tau
        ub[r:] = np.maximum(lim, tau) - tau
        return A, lb, ub

    def _bounds(self, s, layout, n):
        """lo <= x <= hi: base and joint velocities, joint limits, wrench rates."""
        p, dt, robot = self.p, self.p.dt, self.robot
        lo = np.empty(n)
        hi = np.empty(n)
        bv = p.base_velocity_limit * dt
        lo[:6], hi[:6] = -bv, bv
        qj = s.q[robot.jq]
        lo[robot.jv] = np.minimum(np.maximum(self._q_lo_m - qj, -self._vel_step), 0.0)
        hi[robot.jv] = np.maximum(np.minimum(self._q_hi_m - qj, self._vel_step), 0.0)
        for e, k, m in layout:
            r = wrench_rate(robot.kind[e], p) * dt
            lo[k:k + m], hi[k:k + m] = -r, r
        return lo, hi

    def _solve_scaled(self, s, layout, H, g, A, lb, ub, lo, hi):
        """Solves the QP in the variables y = x / D (wrench rates in units of wrench_scale N
        per tick: both blocks of similar magnitude, which the solvers converge on faster),
        warm-started from this state's last active set; returns (y or None, the key)."""
        key = tuple(e for e, _, _ in layout)
        n = H.shape[0]
        D = self._D.get(key)
        if D is None:
            D = self._D[key] = np.ones(n)
            D[self.robot.nv:] = self.p.wrench_scale
        solver = self._solvers.get(key)
        if solver is None:
            p = self.p
            solver = self._solvers[key] = SeikoQpSolver(
                n, fallback=p.solver, osqp_eps=p.osqp_eps, osqp_max_iter=p.osqp_max_iter,
                osqp_accept_primal_res=p.osqp_accept_primal_res)
        warm = s.qp_warm_start.get(key)
        sol = solver.solve(H * np.outer(D, D), g * D, A * D, lb, ub, lo / D, hi / D,
                           active_set=warm[0] if warm else EMPTY, guess=warm[1] if warm else None)
        s.qp_method = sol.method
        if sol.y is None:
            s.qp_failure = sol.failure
            s.qp_warm_start.pop(key, None)
            return None, key
        s.qp_warm_start = {key: (sol.active_set, sol.y)}
        return sol.y, key

    # ------------------------------------------------------------------ shared rows
    def contact_frame(self, e, st) -> dict:
        """Matrices of a contact that depend only on its frozen orientation R_contact: L
        (to_local), its cone rows C L, and for a foot the wrench cost's Lᵀ W, Lᵀ W L and
        target. A memo of a pure function of (e, R_contact), not state: the same inputs
        give the same numbers (a contact's orientation is fixed from its enable on)."""
        key = (e, st.R_contact.tobytes())
        out = self._frame_memo.get(key)
        if out is None:
            if len(self._frame_memo) > 64:
                self._frame_memo.clear()
            kind = self.robot.kind[e]
            L = self.to_local(kind, st)
            out = {"L": L, "C": self._cone[kind] @ L}
            if kind == "plane":
                LW = L.T * self._foot_wrench_weights
                out.update(LW=LW, LWL=LW @ L, target=L.T @ self._foot_target)
            self._frame_memo[key] = out
        return out

    @staticmethod
    def to_local(kind: str, st):
        """Matrix mapping the contact's world wrench variables to its local [tau; f] or f."""
        RT = st.R_contact.T
        if kind == "plane":
            M = np.zeros((6, 6))
            M[:3, :3] = RT
            M[3:, 3:] = RT
            return M
        return RT

    def equilibrium_rows(self, kin: Kinematics, effs, layout, A):
        """Net wrench about the world origin = 0, linearised in (dv, dλ): A x = b, written
        into the 6 rows A (zero on entry); returns b."""
        nv = self.robot.nv
        com = kin.com.tolist()
        mg = self.robot.mg.tolist()
        M0 = list(cross(com, mg).tolist())
        F0 = list(mg)
        # CoM displacement: d(p_com x mg) = -[mg]x Jcom dv; lever-arm change of each contact
        # point: d(p_i x f_i) = -[f_i]x J_i,v dv (one product over the stacked Jacobians)
        levers, jacs = [self._skew_mg], [kin.com_jacobian]
        for e, k, m in layout:
            w = effs[e].wrench
            wl = w.tolist()
            p_i = kin.poses_floats[e][0]
            t = cross(p_i, wl[3:])
            for a in range(3):
                M0[a] += wl[a] + t[a]
                F0[a] += wl[3 + a]
            levers.append(skew(wl[3:]))
            jacs.append(kin.jacobians[e][3:])
            S = skew(p_i)
            if m == 6:
                A[:3, k:k + 3] = self._eye3
                A[:3, k + 3:k + 6] = S
                A[3:, k + 3:k + 6] = self._eye3
            else:
                A[:3, k:k + 3] = S
                A[3:, k:k + 3] = self._eye3
        A[:3, :nv] = -(np.concatenate(levers, axis=1) @ np.concatenate(jacs))
        return -np.array(M0 + F0)

    def initial_wrenches(self, kin: Kinematics, effs) -> dict:
        """Contact wrenches of the initial state: the equilibrium and the contact cones,
        least norm (a one-off QP on MathematicalProgram)."""
        nv, kinds = self.robot.nv, self.robot.kind
        layout, n = wrench_layout(effs, kinds, nv)
        nl = n - nv
        Aeq = np.zeros((6, n))
        beq = self.equilibrium_rows(kin, effs, layout, Aeq)
        Aeq = Aeq[:, nv:]
        A_in, lb_in, ub_in = [], [], []
        for e, k, m in layout:
            st = effs[e]
            L = self.to_local(kinds[e], st)
            C = contact_rows(kinds[e], self.p) @ L
            row = np.zeros((C.shape[0], nl))
            row[:, k - nv:k - nv + m] = C
            A_in.append(row); lb_in.append(np.full(C.shape[0], -np.inf)); ub_in.append(np.zeros(C.shape[0]))
            nrow = np.zeros((1, nl))
            nrow[0, k - nv:k - nv + m] = L[-1]
            fmin, fmax = force_range(kinds[e], self.p)
            A_in.append(nrow); lb_in.append([fmin if st.fmin > 0 else 0.0]); ub_in.append([fmax])
        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(nl, "lambda")
        prog.AddLinearEqualityConstraint(Aeq, beq, x)
        prog.AddLinearConstraint(np.vstack(A_in), np.concatenate(lb_in), np.concatenate(ub_in), x)
        prog.AddQuadraticCost(2e-4 * np.eye(nl), np.zeros(nl), x, is_convex=True)
        res = self.solver.Solve(prog, None, self.options)
        if not res.is_success():
            raise RuntimeError("SEIKO: no feasible contact wrenches in the initial posture")
        lam = res.GetSolution(x)
        out = {}
        for e, k, m in layout:
            w = np.zeros(6)
            if m == 6:
                w[:] = lam[k - nv:k - nv + 6]
            else:
                w[3:] = lam[k - nv:k - nv + 3]
            out[e] = w
        return out

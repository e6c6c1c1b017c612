"""d tau / dv of SEIKO's torque-limit rows (docs/seiko.md §Retargeting QP), by finite
differences on a scratch context: a few columns refreshed per tick on a fixed schedule
(`slots`), a full refresh every len(slots) ticks. The columns live in SeikoState.dtau."""
from __future__ import annotations

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from systems.robot_model import JOINTS
from systems.seiko.kinematics import Kinematics, SeikoRobot
from systems.seiko.params import FREE, SeikoState


class TorqueJacobian:
    """The finite-difference schedule and its evaluations.

    Scratch, not state: the plant context `ctx` is fully set by every evaluation.
    """

    def __init__(self, robot: SeikoRobot, columns_per_tick: int):
        self.robot = robot
        plant = robot.plant
        self.ctx = plant.CreateDefaultContext()
        # columns of d tau / dv that matter: base rotation (gravity direction) and joints;
        # a base translation changes no joint torque
        self.columns = [0, 1, 2] + list(range(6, robot.nv))
        joints = [plant.GetJointByName(j, robot.robot) for j in JOINTS]
        # joint velocity index -> the effectors its coordinate moves (downstream of it)
        self._moves = {}
        for joint in joints:
            moved = set(plant.GetBodiesKinematicallyAffectedBy([joint.index()]))
            self._moves[joint.velocity_start()] = {e for e, f in robot.frames.items() if f.body().index() in moved}
        self._rows_of = self._branch_rows(plant, joints)
        self.slots = self._schedule(max(columns_per_tick, 0))

    @staticmethod
    def _branch_rows(plant, joints) -> dict:
        """Joint column -> its rows of d tau / dv (bool over JOINTS): a joint's coordinate
        changes only the torques of the joints upstream and downstream of it (its branch: a
        leg joint its leg's, an arm joint its arm's and the torso's)."""
        moved = {j.velocity_start(): set(plant.GetBodiesKinematicallyAffectedBy([j.index()])) for j in joints}
        rows = {}
        for j in joints:
            c = j.velocity_start()
            rows[c] = np.array([k.child_body().index() in moved[c] or j.child_body().index() in
                                moved[k.velocity_start()] for k in joints])
        return rows

    def _schedule(self, per_tick: int) -> list:
        """The ticks' finite-difference evaluations: [[group of columns, ...] per tick].
        Columns with disjoint branch rows share one evaluation, each taking its own rows
        (Curtis-Powell-Reid grouping of a sparse Jacobian): a left-leg, a right-leg and an
        upper-body column per evaluation. A base rotation column moves every row (alone).
        Each tick refreshes `per_tick` columns or more."""
        groups = []
        for c in (self.columns if per_tick > 0 else []):
            for grp in groups:
                if c >= 6 and len(grp) < per_tick and all(
                        o >= 6 and not np.any(self._rows_of[o] & self._rows_of[c]) for o in grp):
                    grp.append(c)
                    break
            else:
                groups.append([c])
        slots, cur = [], []
        for grp in groups:
            cur.append(grp)
            if sum(len(g) for g in cur) >= per_tick:
                slots.append(cur)
                cur = []
        return slots + ([cur] if cur else [])

    def refresh(self, s: SeikoState, tau: np.ndarray, columns, kin: Kinematics | None = None) -> None:
        """Finite-difference columns of d tau / dv at s.q with the current wrenches, one
        evaluation per column (refresh_groups shares evaluations)."""
        self.refresh_groups(s, tau, [[c] for c in columns], kin)

    def refresh_tick(self, s: SeikoState, tau: np.ndarray, kin: Kinematics) -> None:
        """This tick's slot of the schedule (by s.ticks)."""
        self.refresh_groups(s, tau, self.slots[s.ticks % len(self.slots)], kin)

    def refresh_groups(self, s: SeikoState, tau: np.ndarray, groups, kin: Kinematics | None = None) -> None:
        """refresh with the columns in groups, one evaluation per group. With `kin` (the
        kinematics at s.q), a contact whose frame a joint's coordinate does not move (not
        downstream of it) keeps kin's Jacobian: the same numbers, one Jacobian call fewer
        (a leg's joint moves one foot, an arm's joint its hand)."""
        robot = self.robot
        plant, ctx, W = robot.plant, self.ctx, robot.W
        eps = 1e-4
        active = [(e, robot.frames[e], st.wrench) for e, st in s.effectors.items() if st.phase != FREE]
        base = {} if kin is None else {e: kin.jacobians[e].T @ w for e, _, w in active}
        for group in groups:
            if group[0] < 6:  # a base rotation (alone in its group)
                dv = np.zeros(robot.nv)
                dv[group[0]] = eps
                q = robot.displaced(s.q, dv)
                moved = None
            else:  # joints: only their coordinates move
                q = s.q.copy()
                moved = set()
                for c in group:
                    q[robot.q_of_v[c]] += eps
                    moved |= self._moves[c]
            plant.SetPositions(ctx, q)
            gen = plant.CalcGravityGeneralizedForces(ctx)
            for e, frame, w in active:
                if e in base and moved is not None and e not in moved:
                    gen = gen + base[e]
                else:
                    gen = gen + plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, frame,
                                                                  robot.zero3, W, W).T @ w
            d = (-gen[robot.jv] - tau) / eps
            if len(group) == 1:
                s.dtau[:, group[0]] = d
            else:
                for c in group:
                    s.dtau[:, c] = np.where(self._rows_of[c], d, 0.0)

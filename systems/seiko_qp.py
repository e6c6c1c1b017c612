"""SEIKO's QP solver: a hot-started active set on Drake's equality-constrained QP solver,
with OSQP behind it.

SEIKO's QP changes little from one tick to the next, and so does the set of its inequality
constraints that hold with equality (the active set). Like the QuadProg solver of SEIKO's
own implementation, an active-set method exploits that: the equality-constrained QP of the
last tick's active set (MathematicalProgram, solved by Drake's EqConstrainedQP solver, one
KKT solve) is solved first; when its solution satisfies every other constraint and every
active constraint's multiplier has the right sign, it is the exact optimum (the KKT
conditions of a convex QP hold). Otherwise the most violated constraint enters the set, or
the constraint with the most wrong-signed multiplier leaves it, and the solve repeats, up to
`max_iterations`. Past that, or when the equality-constrained problem is singular (a
degenerate active set, e.g. a contact whose every friction row is active at zero force),
OSQP (or Clarabel: SeikoParams.solver) solves the QP from scratch and its solution's active set
seeds the next tick.

The QP: min ½ yᵀHy + gᵀy  s.t.  lb ≤ A y ≤ ub (rows with lb = ub are equalities),
lo ≤ y ≤ hi. The active set is returned with the solution, to be kept in the caller's state.
"""
from __future__ import annotations

import dataclasses as dc
import typing

import numpy as np
from pydrake.solvers import (ChooseBestSolver, ClarabelSolver, MakeSolver, MathematicalProgram,
                             OsqpSolver, SolutionResult, SolverOptions)

ActiveSet = typing.Tuple[typing.Tuple[typing.Tuple[int, int], ...], typing.Tuple[typing.Tuple[int, int], ...]]
EMPTY: ActiveSet = ((), ())


@dc.dataclass
class QpSolution:
    y: typing.Optional[np.ndarray]  # None: no solution (the caller holds)
    active_set: ActiveSet  # ((row, side), ...), ((variable, side), ...); side -1 lower, +1 upper
    method: str  # "active_set" (exact), the fallback's name ("osqp", "clarabel") or "failed"
    iterations: int = 0
    failure: object = None


def make_qp_solver(name: str = "osqp", *, osqp_eps: float = 1e-4, osqp_max_iter: int = 1000):
    """(solver, options) for SEIKO's general QPs: "osqp" (with polishing; bounded iterations
    keep a tick's time bounded) or "clarabel" (SeikoParams.solver)."""
    options = SolverOptions()
    if name == "clarabel":
        return ClarabelSolver(), options
    if name != "osqp":
        raise ValueError(f"SeikoParams.solver must be 'osqp' or 'clarabel', got {name!r}")
    solver = OsqpSolver()
    for k, v in (("eps_abs", osqp_eps), ("eps_rel", osqp_eps), ("max_iter", osqp_max_iter),
                 ("polishing", 1), ("verbose", 0)):
        options.SetOption(solver.solver_id(), k, v)
    return solver, options


class SeikoQpSolver:
    """One solver per problem shape (number of variables); see the module docstring.
    `fallback` names the solver behind the active set (make_qp_solver)."""

    def __init__(self, n: int, *, fallback: str = "osqp", osqp_eps: float = 1e-4, osqp_max_iter: int = 1000,
                 osqp_accept_primal_res: float = 1e-3, max_iterations: int = 6,
                 primal_tol: float = 1e-8, dual_tol: float = 1e-9, active_tol: float = 1e-6):
        self.n = n
        self.fallback = fallback
        self.max_iterations = max_iterations
        self.primal_tol, self.dual_tol, self.active_tol = primal_tol, dual_tol, active_tol
        self.accept_primal_res = osqp_accept_primal_res
        # Scratch, not state: the equality-constrained QP of the working set and the
        # fallback's QP are updated in place by every solve before it is solved; the active
        # set a solve starts from is the caller's (in SeikoState, the system's Context).
        self._eqp = MathematicalProgram()
        self._ey = self._eqp.NewContinuousVariables(n, "y")
        self._ecost = self._eqp.AddQuadraticCost(np.eye(n), np.zeros(n), self._ey, is_convex=True)
        self._econ = self._eqp.AddLinearEqualityConstraint(np.eye(1, n), np.zeros(1), self._ey)
        self._ecost_eval, self._econ_eval = self._ecost.evaluator(), self._econ.evaluator()
        self._eqp_solver = MakeSolver(ChooseBestSolver(self._eqp))  # Drake's EqConstrainedQP
        # the full QP for the fallback solver, built on first use and then updated in place
        self._qp = None
        self._solver, self._options = make_qp_solver(fallback, osqp_eps=osqp_eps, osqp_max_iter=osqp_max_iter)
        self._eye = np.eye(n)

    # ------------------------------------------------------------------ active set
    # The constraints in one index space: k < m is row k of A (bounds lb, ub), k >= m the
    # bound of variable k - m (lo, hi); stacked once per solve so a working set's rows and
    # right-hand side are one gather each.
    def _solve_working_set(self, H, g, AI, low, high, eq_idx, rows, bounds, m):
        idx = np.concatenate([eq_idx, np.array([i for i, _ in rows] + [m + j for j, _ in bounds], dtype=np.intp)])
        upper = np.array([False] * len(eq_idx) + [s > 0 for _, s in rows] + [s > 0 for _, s in bounds])
        A_w = AI[idx]
        b_w = np.where(upper, high[idx], low[idx])
        self._econ_eval.UpdateCoefficients(A_w, b_w)
        result = self._eqp_solver.Solve(self._eqp)
        if not result.is_success():
            return None, None
        y = result.get_x_val()  # the program's only variables are y, in order
        if not np.isfinite(y).all():
            return None, None
        return y, A_w

    def _multipliers(self, H, g, y, A_w, n_eq: int) -> np.ndarray:
        """The working set's inequality multipliers from stationarity, H y + g = A_wᵀ λ
        (Drake's sign convention), by the normal equations: several times cheaper here than
        GetDualSolution. Only computed when the working set holds inequalities."""
        r = A_w @ (H @ y + g)
        try:
            lam = np.linalg.solve(A_w @ A_w.T, r)
        except np.linalg.LinAlgError:  # dependent rows: the least-norm multipliers
            lam = np.linalg.lstsq(A_w.T, H @ y + g, rcond=None)[0]
        return lam[n_eq:]

    def _active_set(self, H, g, A, lb, ub, lo, hi, start: ActiveSet):
        m, n = A.shape[0], self.n
        eq = lb == ub
        eq_idx = np.flatnonzero(eq)
        rows = [(i, s) for i, s in start[0] if i < m and not eq[i]]
        bounds = [(j, s) for j, s in start[1] if j < n]
        AI = np.concatenate((A, self._eye))
        low, high = np.concatenate([lb, lo]), np.concatenate([ub, hi])
        tol = np.full(m + n, self.primal_tol)
        tol[:m] *= 1.0 + np.abs(np.where(np.isfinite(lb), lb, 0.0))
        self._ecost_eval.UpdateCoefficients(H, g, 0.0, is_convex=True)
        for it in range(1, self.max_iterations + 1):
            y, A_w = self._solve_working_set(H, g, AI, low, high, eq_idx, rows, bounds, m)
            if y is None:
                return None, it
            # primal: the most violated constraint outside the working set
            z = AI @ y
            v_lo = low - z - tol
            v_hi = z - high - tol
            out = [i for i, _ in rows] + [m + j for j, _ in bounds]
            v_lo[eq_idx] = v_hi[eq_idx] = -np.inf
            v_lo[out] = v_hi[out] = -np.inf
            k_lo, k_hi = int(v_lo.argmax()), int(v_hi.argmax())
            side, k = (-1, k_lo) if v_lo[k_lo] > v_hi[k_hi] else (1, k_hi)
            if max(v_lo[k_lo], v_hi[k_hi]) > 0.0:
                (rows.append((k, side)) if k < m else bounds.append((k - m, side)))
                continue
            # dual: a multiplier of the wrong sign (lower-active must be >= 0, upper <= 0)
            if out:
                lam = self._multipliers(H, g, y, A_w, len(eq_idx))
                wrong = lam * np.array([s for _, s in rows] + [s for _, s in bounds], float)  # > 0: wrong sign
                k = int(wrong.argmax())
                if wrong[k] > self.dual_tol:
                    if k < len(rows):
                        rows.pop(k)
                    else:
                        bounds.pop(k - len(rows))
                    continue
            return y, it, (tuple(sorted(rows)), tuple(sorted(bounds)))
        return None, self.max_iterations

    # ------------------------------------------------------------------ fallback
    def _solve_fallback(self, H, g, A, lb, ub, lo, hi, guess):
        if self._qp is None or self._qp[4] != A.shape:
            prog = MathematicalProgram()
            y = prog.NewContinuousVariables(self.n, "y")
            cost = prog.AddQuadraticCost(H, g, y, is_convex=True)
            lin = prog.AddLinearConstraint(A, lb, ub, y)
            box = prog.AddBoundingBoxConstraint(lo, hi, y)
            self._qp = (prog, y, cost, lin, A.shape, box)
        else:
            prog, y, cost, lin, _, box = self._qp
            cost.evaluator().UpdateCoefficients(H, g, 0.0, is_convex=True)
            lin.evaluator().UpdateCoefficients(A, lb, ub)
            box.evaluator().set_bounds(lo, hi)
        prog, y = self._qp[0], self._qp[1]
        result = self._solver.Solve(prog, guess, self._options)
        if not result.is_success():
            # out of iterations at a nearly feasible point: take the iterate (the residual is
            # corrected on the next tick); anything else is a failure
            failure = result.get_solution_result()
            if not (self.fallback == "osqp" and failure == SolutionResult.kIterationLimit and
                    result.get_solver_details().primal_res < self.accept_primal_res):
                return None, failure
        sol = result.GetSolution(y)
        return (sol, None) if np.all(np.isfinite(sol)) else (None, "non-finite solution")

    def _active_of(self, y, A, lb, ub, lo, hi) -> ActiveSet:
        """The inequalities that hold (within active_tol) at OSQP's solution."""
        Ay = A @ y
        ineq = lb != ub
        with np.errstate(invalid="ignore"):
            at_lo = ineq & np.isfinite(lb) & (Ay - lb <= self.active_tol * (1 + np.abs(lb)))
            at_hi = ineq & np.isfinite(ub) & (ub - Ay <= self.active_tol * (1 + np.abs(ub)))
        rows = [(int(i), -1) for i in np.nonzero(at_lo)[0]] + [(int(i), 1) for i in np.nonzero(at_hi & ~at_lo)[0]]
        b_lo = y - lo <= self.active_tol
        b_hi = (hi - y <= self.active_tol) & ~b_lo
        bounds = [(int(j), -1) for j in np.nonzero(b_lo)[0]] + [(int(j), 1) for j in np.nonzero(b_hi)[0]]
        return tuple(sorted(rows)), tuple(sorted(bounds))

    # ------------------------------------------------------------------ public
    def solve(self, H, g, A, lb, ub, lo, hi, *, active_set: ActiveSet = EMPTY,
              guess: np.ndarray | None = None) -> QpSolution:
        try:
            out = self._active_set(H, g, A, lb, ub, lo, hi, active_set)
            if len(out) == 3:
                y, it, working = out
                return QpSolution(y, working, "active_set", it)
            iterations = out[1]
            y, failure = self._solve_fallback(H, g, A, lb, ub, lo, hi, guess)
        except RuntimeError as err:  # a malformed problem (e.g. crossed bounds) is a failure
            return QpSolution(None, EMPTY, "failed", 0, str(err).splitlines()[0])
        if y is None:
            return QpSolution(None, EMPTY, "failed", iterations, failure)
        # the next tick starts from OSQP's active set (and refines it exactly)
        return QpSolution(y, self._active_of(y, A, lb, ub, lo, hi), self.fallback, iterations)

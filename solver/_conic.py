"""The synthesis subproblem written in the conic standard form and solved: by fjrtune.solver._ipm,
by Clarabel where that does not solve it or the answer must be Clarabel's (:func:`solve`), SCS last.

One iteration of the synthesis (fjrtune.solver.synthesis) solves

    maximize s  over x (n), s
    subject to  |x| <= 1,
                |(re_k @ x, im_k @ x)| <= rhs_k @ x - w_k s      for every cone row k,
                lin_j @ x >= lo_j                                 for every linear row j,
                s <= s_cap.

A search solves it a few hundred times with new numbers and the same form. Built through cvxpy,
its parameter canonicalization and result recovery took more time than Clarabel's own solve of
these small problems (a few variables, a few hundred rows), so the matrix is written here directly, in Clarabel's form: minimize q'z subject to A z + slack = b,
slack in K, with z = [x; s] and K the nonnegative orthant of the linear rows followed by the
second-order cones. tests/test_conic.py checks it against the same problem written in cvxpy.

Tried and not taken: solving in coordinates whose columns are scaled to unit norm over the data
rows, with Clarabel's equilibration off, made each solve faster and ended fewer of them
"AlmostSolved", but the descents then took other paths and reached a lower zeta on several of
benchmarks/bench_ratio.py's cases (by up to half; docs/results.md has the figures' history).
The scaled coordinates are kept as the retry when Clarabel fails (:func:`solve`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace

import clarabel
import numpy as np
import scipy.sparse as sp

# Clarabel's own settings first; on trouble looser ones; SCS as a last resort, capped (it is slow
# to reach the accuracy the synthesis's exact check needs).
_CLARABEL_ATTEMPTS = ({}, {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7, "max_iter": 400})
_SCS_SETTINGS = {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 2000}
# An optimal s this close to s_cap is at the cap (solve)
CAP_TOL = 1e-6

class SolverStatus(str, enum.Enum):
    """How a subproblem's solve ended, in cvxpy's words (which the records used before): the
    solvers' own statuses are mapped to these here, at the solver boundary."""

    OPTIMAL = "optimal"
    OPTIMAL_INACCURATE = "optimal_inaccurate"
    INFEASIBLE = "infeasible"
    INFEASIBLE_INACCURATE = "infeasible_inaccurate"
    UNBOUNDED = "unbounded"
    UNBOUNDED_INACCURATE = "unbounded_inaccurate"
    USER_LIMIT = "user_limit"
    SOLVER_ERROR = "solver_error"
    NON_FINITE = "non-finite data"  # refused before any solver saw it
    # the synthesis' own: a subproblem that was never handed to a solver
    NON_FINITE_LINEARIZATION = "non-finite linearization"
    NOT_SOLVED = "not solved"


@dataclass(frozen=True)
class Solve:
    """What one solve reached: its status, the solver that gave it, whether in the scaled
    coordinates of the retry, and the solver's own words when it failed unexpectedly."""

    status: SolverStatus
    solver: str | None = "CLARABEL"
    scaled: bool = False
    detail: str = ""
    at_cap: bool = False  # the optimal s reached s_cap (a whole face of optima: see solve)

    @property
    def solved(self) -> bool:
        """True when the solve gave a solution (optimal, or optimal but inaccurate)."""
        return self.status in (SolverStatus.OPTIMAL, SolverStatus.OPTIMAL_INACCURATE)

    @property
    def by_scs(self) -> bool:
        """True when SCS, the last resort, gave this status."""
        return self.solver == "SCS"

    def __str__(self) -> str:
        text = self.status.value + (f" ({self.solver}: {self.detail})" if self.detail else "")
        return text + (" (scaled)" if self.scaled else "") + (" (SCS)" if self.by_scs and not self.detail else "")


_CLARABEL_STATUS = {
    "Solved": SolverStatus.OPTIMAL,
    "AlmostSolved": SolverStatus.OPTIMAL_INACCURATE,
    "PrimalInfeasible": SolverStatus.INFEASIBLE,
    "AlmostPrimalInfeasible": SolverStatus.INFEASIBLE_INACCURATE,
    "DualInfeasible": SolverStatus.UNBOUNDED,
    "AlmostDualInfeasible": SolverStatus.UNBOUNDED_INACCURATE,
    "MaxIterations": SolverStatus.USER_LIMIT,
    "MaxTime": SolverStatus.USER_LIMIT,
}
# SCS's status_val codes (its docs, "Exit flags")
_SCS_STATUS = {1: SolverStatus.OPTIMAL, 2: SolverStatus.OPTIMAL_INACCURATE, -2: SolverStatus.INFEASIBLE,
               -7: SolverStatus.INFEASIBLE_INACCURATE, -1: SolverStatus.UNBOUNDED, -6: SolverStatus.UNBOUNDED_INACCURATE}


@dataclass(frozen=True)
class ConeProgram:
    """One subproblem's numbers.

    Attributes
    ----------
    rhs, re, im : ndarray, shape (k, n)
        Per cone row: the right side's row and the left side's real and imaginary rows.
    weight : ndarray, shape (k,)
        The weight of s in each cone row (nonnegative).
    linear : ndarray, shape (p, n)
        Linear rows, ``linear @ x >= lower``.
    lower : ndarray, shape (p,)
    s_cap : float
        Upper bound on s.
    basis : ndarray, shape (n, n), optional
        Solve for y with x = basis @ y (the same problem in other coordinates; see
        :meth:`fjrtune.solver._loop_data.LoopData.solver_basis`).
    """

    rhs: np.ndarray
    re: np.ndarray
    im: np.ndarray
    weight: np.ndarray
    linear: np.ndarray
    lower: np.ndarray
    s_cap: float
    basis: np.ndarray | None = None

    def standard_form(self, coordinates: np.ndarray | None = None) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray, int, list[int]]:
        """(A, b, q, rows of the nonnegative cone, dimensions of the second-order cones) of
        minimize q'z, A z + slack = b, slack in K, z = [y; s], with x = M y for M the
        ``coordinates`` (default: the basis, or the identity)."""
        a, b, q, n_lin, soc = self.dense_form(coordinates)
        return sp.csc_matrix(a), b, q, n_lin, soc

    def dense_form(self, coordinates: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, list[int]]:
        """:meth:`standard_form` with A as a dense array."""
        k, n = self.rhs.shape
        p = self.linear.shape[0]
        m = coordinates if coordinates is not None else np.eye(n) if self.basis is None else self.basis
        if coordinates is None and self.basis is None:
            rhs, re, im, linear = self.rhs, self.re, self.im, self.linear
        else:
            rhs, re, im, linear = (a @ m for a in (self.rhs, self.re, self.im, self.linear))
        a = np.zeros((p + 1 + n + 1 + 3 * k, n + 1))
        # nonnegative rows, slack = b - A z >= 0: linear x - lower, then s_cap - s
        a[:p, :n] = -linear
        a[p, n] = 1.0
        # |x| <= 1: slack = (1, x)
        a[p + 2:p + 2 + n, :n] = -m
        # each cone row: slack = (rhs x - w s, re x, im x), three consecutive rows
        cones = a[p + 1 + n + 1:].reshape(k, 3, n + 1)
        cones[:, 0, :n] = -rhs
        cones[:, 0, n] = self.weight
        cones[:, 1, :n] = -re
        cones[:, 2, :n] = -im
        b = np.zeros(a.shape[0])
        b[:p] = -self.lower
        b[p] = self.s_cap
        b[p + 1] = 1.0
        q = np.zeros(n + 1)
        q[n] = -1.0
        return a, b, q, p + 1, [n + 1] + [3] * k


def solve(program: ConeProgram, clarabel_first: bool = False, any_point_at_cap: bool = False) -> tuple[Solve, np.ndarray | None]:
    """Solve with fjrtune's interior-point method (:mod:`fjrtune.solver._ipm`), or Clarabel
    where that does not solve it or its optimum is at the step cap; Clarabel on trouble retries
    with looser settings, then in scaled coordinates, then SCS.

    At the cap the optimum is not unique: every x that reaches s_cap is optimal, and the one an
    interior-point method returns depends on its path. The synthesis' descents, and so the designs,
    depend on that choice, and they were made with Clarabel's: there Clarabel decides. Elsewhere the
    optimum is unique and both solvers return it (to their tolerances).

    Parameters
    ----------
    program : ConeProgram
    clarabel_first : bool
        Ask Clarabel at once (the caller expects the cap to bind: the last subproblem's did);
        the same answer as asking it after the interior-point method, without that solve.
    any_point_at_cap : bool
        Take the interior-point method's point at the cap too: for a caller with no designs of
        Clarabel's to keep (the gain-scheduled synthesis, fjrtune.solver.scheduled_synthesis,
        whose large subproblems Clarabel took 0.16 s each to solve).

    Returns
    -------
    status : Solve
        Solved (optimal, or optimal but inaccurate) with a solution; otherwise why there is none.
    x : ndarray or None
        The controller coefficients (s dropped).
    """
    dense, b, q, n_lin, soc = program.dense_form()
    if not (np.all(np.isfinite(dense)) and np.all(np.isfinite(b))):
        return Solve(SolverStatus.NON_FINITE, None), None
    from . import _ipm  # here, not at import: numba takes ~0.5 s to import, which a command that designs nothing need not wait for

    if _ipm.available() and (not clarabel_first or any_point_at_cap):
        code, z, _, _ = _ipm.solve_dense(dense, b, q, n_lin, np.array(soc))
        if code == _ipm.SOLVED and (any_point_at_cap or z[-1] < program.s_cap - CAP_TOL):
            at_cap = bool(z[-1] >= program.s_cap - CAP_TOL)
            return Solve(SolverStatus.OPTIMAL, "IPM", at_cap=at_cap), (z[:-1] if program.basis is None else program.basis @ z[:-1])
    a = sp.csc_matrix(dense)
    status, z = _solve_clarabel(a, b, q, n_lin, soc, full=True)
    if z is not None:
        y = z[:-1]
        return replace(status, at_cap=bool(z[-1] >= program.s_cap - CAP_TOL)), (y if program.basis is None else program.basis @ y)
    m = np.eye(program.rhs.shape[1]) if program.basis is None else program.basis
    # Before SCS: the same program in coordinates whose columns have unit norm over the data rows.
    # Where Clarabel stopped with InsufficientProgress (high-order discrete designs) it solved them
    # this way, much faster than SCS and more accurately. Only a retry: as the first attempt it
    # changed every descent's path and lost zeta on benchmarks/bench_ratio.py (module docstring).
    # an infeasibility certificate holds in any coordinates
    if status.status not in (SolverStatus.INFEASIBLE, SolverStatus.INFEASIBLE_INACCURATE):
        scaled = m / _column_norms(program, m)
        a2, b2, q2, _, _ = program.standard_form(scaled)
        status2, y = _solve_clarabel(a2, b2, q2, n_lin, soc, _CLARABEL_ATTEMPTS[:1])
        if y is not None:
            return replace(status2, scaled=True), scaled @ y
    status, y = _solve_scs(a, b, q, n_lin, soc, status)
    return status, (None if y is None else m @ y)


def _column_norms(program: ConeProgram, m: np.ndarray) -> np.ndarray:
    """The norm of each column of the data rows (cones and linear rows) in coordinates ``m``
    (1 for a column no row sees)."""
    norms = np.linalg.norm(np.vstack([program.rhs, program.re, program.im, program.linear]) @ m, axis=0)
    return np.where(norms > 0, norms, 1.0)


def _solve_clarabel(a: sp.csc_matrix, b: np.ndarray, q: np.ndarray, n_lin: int, soc: list[int],
                    attempts: tuple[dict, ...] | None = None, full: bool = False) -> tuple[Solve, np.ndarray | None]:
    """Clarabel with each of ``attempts``' settings in turn (default ``_CLARABEL_ATTEMPTS``):
    (status, y) of the first that solves, or (why the last failed, None); y with s last when
    ``full``."""
    attempts = _CLARABEL_ATTEMPTS if attempts is None else attempts
    n = q.size - 1
    p = sp.csc_matrix((n + 1, n + 1))
    cones = [clarabel.NonnegativeConeT(n_lin)] + [clarabel.SecondOrderConeT(d) for d in soc]
    last = Solve(SolverStatus.SOLVER_ERROR, detail="no attempt made")
    for options in attempts:
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key, value in options.items():
            setattr(settings, key, value)
        try:
            solution = clarabel.DefaultSolver(p, q, a, b, cones, settings).solve()
        except (ValueError, RuntimeError) as exc:  # a rejected problem (bad data)
            last = Solve(SolverStatus.SOLVER_ERROR, detail=str(exc).splitlines()[0][:80])
            continue
        status = _CLARABEL_STATUS.get(str(solution.status))
        last = Solve(SolverStatus.SOLVER_ERROR, detail=str(solution.status)) if status is None else Solve(status)
        if last.solved:
            return last, np.asarray(solution.x[:n + 1] if full else solution.x[:n], dtype=float)
    return last, None


def _solve_scs(a: sp.csc_matrix, b: np.ndarray, q: np.ndarray, n_lin: int, soc: list[int], last: Solve) -> tuple[Solve, np.ndarray | None]:
    try:
        import scs
    except ImportError:
        return last, None
    n = q.size - 1
    try:
        result = scs.SCS({"A": a, "b": b, "c": q}, {"l": n_lin, "q": soc}, verbose=False, **_SCS_SETTINGS).solve()
    except (ValueError, RuntimeError) as exc:
        return Solve(SolverStatus.SOLVER_ERROR, "SCS", detail=str(exc).splitlines()[0][:80]), None
    status = _SCS_STATUS.get(result["info"]["status_val"])
    out = Solve(SolverStatus.SOLVER_ERROR, "SCS", detail=str(result["info"]["status"])) if status is None else Solve(status, "SCS")
    if out.solved and result["x"] is not None and np.all(np.isfinite(result["x"])):
        return out, np.asarray(result["x"][:n], dtype=float)
    return out, None

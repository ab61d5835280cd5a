"""The synthesis subproblem written in the conic standard form and solved by Clarabel (SCS last).

One iteration of the synthesis (fjrtune.solver.synthesis) solves

    maximize s  over x (n), s
    subject to  |x| <= 1,
                |(re_k @ x, im_k @ x)| <= rhs_k @ x - w_k s      for every cone row k,
                lin_j @ x >= lo_j                                 for every linear row j,
                s <= s_cap.

A search solves it about 170 times with new numbers and the same form. Built through cvxpy, its
parameter canonicalization and result recovery took 6.9 of the 12.3 ms of each solve on the
benchmark's subproblem (8 variables, 150 cones, 584 rows; Clarabel itself 5.4 ms), so the matrix
is written here directly, in Clarabel's form: minimize q'z subject to A z + slack = b,
slack in K, with z = [x; s] and K the nonnegative orthant of the linear rows followed by the
second-order cones. tests/test_conic.py checks it against the same problem written in cvxpy.

Tried and not taken: solving in coordinates whose columns are scaled to unit norm over the data
rows, with Clarabel's equilibration off and its iterative refinement stopped at 1e-10, cut a
solve from 6.1 to 3.6 ms on the benchmark's subproblems (19.3 to 11.1 ms on one of the dashboard's
8-configuration joint), ended none of them "AlmostSolved" (26 of 174 before), and would let a
solver set up once take new numbers with the same bits as a new one (with equilibration on, 4 of
174 came out bit-equal). But the descents then took other paths, and on benchmarks/bench_ratio.py
(--cases 6 --n-freq 100) fjrtune's zeta was lower on 7 of 17 cases, by up to half (two_mass seed
105: 11.38 -> 5.83 rad/s; three_mass seed 102: 67.57 -> 32.73), and higher on 3 (by up to 6 %).
The scaled coordinates are kept as the retry when Clarabel fails (:func:`solve`).
"""

from __future__ import annotations

from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp

# Clarabel's own settings first; on trouble looser ones; SCS as a last resort, capped (it is slow
# to reach the accuracy the synthesis's exact check needs).
_CLARABEL_ATTEMPTS = ({}, {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7, "max_iter": 400})
_SCS_SETTINGS = {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 2000}

# Clarabel's statuses in the words the synthesis records (those of cvxpy's mapping, which the
# records used before); a solution is taken from the first two only.
_CLARABEL_WORDS = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
}
# SCS's status_val codes (its docs, "Exit flags")
_SCS_WORDS = {1: "optimal", 2: "optimal_inaccurate", -2: "infeasible", -7: "infeasible_inaccurate", -1: "unbounded",
              -6: "unbounded_inaccurate"}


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
        :meth:`fjrtune.solver.loop_data.LoopData.solver_basis`).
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
        k, n = self.rhs.shape
        p = self.linear.shape[0]
        m = coordinates if coordinates is not None else np.eye(n) if self.basis is None else self.basis
        if coordinates is None and self.basis is None:
            rhs, re, im, linear = self.rhs, self.re, self.im, self.linear
        else:
            rhs, re, im, linear = (a @ m for a in (self.rhs, self.re, self.im, self.linear))
        # nonnegative rows, slack = b - A z >= 0: linear x - lower, then s_cap - s
        lin = np.zeros((p + 1, n + 1))
        lin[:p, :n] = -linear
        lin[p, n] = 1.0
        b_lin = np.r_[-self.lower, self.s_cap]
        # |x| <= 1: slack = (1, x)
        ball = np.zeros((n + 1, n + 1))
        ball[1:, :n] = -m
        b_ball = np.r_[1.0, np.zeros(n)]
        # each cone row: slack = (rhs x - w s, re x, im x), three consecutive rows
        cones = np.zeros((k, 3, n + 1))
        cones[:, 0, :n] = -rhs
        cones[:, 0, n] = self.weight
        cones[:, 1, :n] = -re
        cones[:, 2, :n] = -im
        a = np.vstack([lin, ball, cones.reshape(3 * k, n + 1)])
        b = np.r_[b_lin, b_ball, np.zeros(3 * k)]
        q = np.zeros(n + 1)
        q[n] = -1.0
        return sp.csc_matrix(a), b, q, p + 1, [n + 1] + [3] * k


def solve(program: ConeProgram) -> tuple[str, np.ndarray | None]:
    """Solve with Clarabel; on trouble retry with looser settings, then in scaled coordinates,
    then with SCS.

    Returns
    -------
    status : str
        ``optimal`` or ``optimal_inaccurate`` with a solution; otherwise why there is none
        (the solver's status, with the solver's name when it was SCS).
    x : ndarray or None
        The controller coefficients (s dropped).
    """
    a, b, q, n_lin, soc = program.standard_form()
    if not (np.all(np.isfinite(a.data)) and np.all(np.isfinite(b))):
        return "non-finite data", None
    status, y = _solve_clarabel(a, b, q, n_lin, soc)
    if y is not None:
        return status, (y if program.basis is None else program.basis @ y)
    m = np.eye(program.rhs.shape[1]) if program.basis is None else program.basis
    # Before SCS: the same program in coordinates whose columns have unit norm over the data rows.
    # On the discrete designs where Clarabel stopped with InsufficientProgress (36 subproblems of
    # three order-4 descents on type0 families, seeds 100, 101, 103) it solved every one this way,
    # in ~20 ms each; SCS took ~0.4 s each and answered less accurately. Only a retry: as the
    # first attempt it changed every descent's path and lost zeta on benchmarks/bench_ratio.py
    # (module docstring).
    if not status.startswith("infeasible"):  # an infeasibility certificate holds in any coordinates
        scaled = m / _column_norms(program, m)
        a2, b2, q2, _, _ = program.standard_form(scaled)
        status2, y = _solve_clarabel(a2, b2, q2, n_lin, soc, _CLARABEL_ATTEMPTS[:1])
        if y is not None:
            return f"{status2} (scaled)", scaled @ y
    status, y = _solve_scs(a, b, q, n_lin, soc, status)
    return status, (None if y is None else m @ y)


def _column_norms(program: ConeProgram, m: np.ndarray) -> np.ndarray:
    """The norm of each column of the data rows (cones and linear rows) in coordinates ``m``
    (1 for a column no row sees)."""
    norms = np.linalg.norm(np.vstack([program.rhs, program.re, program.im, program.linear]) @ m, axis=0)
    return np.where(norms > 0, norms, 1.0)


def _solve_clarabel(a: sp.csc_matrix, b: np.ndarray, q: np.ndarray, n_lin: int, soc: list[int],
                    attempts: tuple[dict, ...] | None = None) -> tuple[str, np.ndarray | None]:
    """Clarabel with each of ``attempts``' settings in turn (default ``_CLARABEL_ATTEMPTS``):
    (status, y) of the first that solves, or (why the last failed, None)."""
    attempts = _CLARABEL_ATTEMPTS if attempts is None else attempts
    n = q.size - 1
    p = sp.csc_matrix((n + 1, n + 1))
    cones = [clarabel.NonnegativeConeT(n_lin)] + [clarabel.SecondOrderConeT(d) for d in soc]
    last = "solver_failed"
    for options in attempts:
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key, value in options.items():
            setattr(settings, key, value)
        try:
            solution = clarabel.DefaultSolver(p, q, a, b, cones, settings).solve()
        except (ValueError, RuntimeError) as exc:  # a rejected problem (bad data)
            last = f"solver_error (CLARABEL: {str(exc).splitlines()[0][:80]})"
            continue
        word = _CLARABEL_WORDS.get(str(solution.status), f"solver_error (CLARABEL: {solution.status})")
        if word.startswith("optimal"):
            return word, np.asarray(solution.x[:n], dtype=float)
        last = word
    return last, None


def _solve_scs(a: sp.csc_matrix, b: np.ndarray, q: np.ndarray, n_lin: int, soc: list[int], last: str) -> tuple[str, np.ndarray | None]:
    try:
        import scs
    except ImportError:
        return last, None
    n = q.size - 1
    try:
        result = scs.SCS({"A": a, "b": b, "c": q}, {"l": n_lin, "q": soc}, verbose=False, **_SCS_SETTINGS).solve()
    except (ValueError, RuntimeError) as exc:
        return f"solver_error (SCS: {str(exc).splitlines()[0][:80]})", None
    word = _SCS_WORDS.get(result["info"]["status_val"], f"solver_error ({result['info']['status']})")
    if word.startswith("optimal") and result["x"] is not None and np.all(np.isfinite(result["x"])):
        return f"{word} (SCS)", np.asarray(result["x"][:n], dtype=float)
    return f"{word} (SCS)", None

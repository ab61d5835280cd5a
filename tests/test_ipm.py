"""The compiled interior-point solver of the synthesis subproblem (fjrtune.solver._ipm) against Clarabel."""

from __future__ import annotations

from dataclasses import replace

import clarabel
import numpy as np
import pytest
from test_conic import _random_program

from fjrtune.solver import _conic as conic, _ipm
from fjrtune.solver._conic import ConeProgram

pytestmark = pytest.mark.skipif(not _ipm.available(), reason="numba is a dependency: without it only Clarabel solves")


def _clarabel(a: np.ndarray, b: np.ndarray, q: np.ndarray, n_lin: int, soc: list[int]) -> tuple[str, np.ndarray]:
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    import scipy.sparse as sp

    cones = [clarabel.NonnegativeConeT(n_lin)] + [clarabel.SecondOrderConeT(d) for d in soc]
    sol = clarabel.DefaultSolver(sp.csc_matrix((q.size, q.size)), q, sp.csc_matrix(a), b, cones, settings).solve()
    return str(sol.status), np.asarray(sol.x)


def _cone_margin(slack: np.ndarray, n_lin: int, soc: list[int]) -> float:
    """The smallest distance into its cone of any part of ``slack`` (negative: outside)."""
    worst = float(np.min(slack[:n_lin])) if n_lin else np.inf
    o = n_lin
    for d in soc:
        worst = min(worst, float(slack[o] - np.linalg.norm(slack[o + 1:o + d])))
        o += d
    return worst


def _program(seed: int, k: int, n: int, cap: float) -> ConeProgram:
    """A subproblem of the synthesis' form (test_conic's random program: feasible, bounded), with s
    in some cone rows only, as the S cones, and the given step cap."""
    p = _random_program(seed, k, n)
    rng = np.random.default_rng(seed)
    return replace(p, weight=np.where(rng.uniform(size=k) < 0.4, p.weight, 0.0), s_cap=cap)


def test_known_answer():
    # minimize x1 + x2 subject to |x| <= 1 (the cone over (1, x)) and x >= -1: x = -(1, 1)/sqrt(2)
    # (by hand: the unit circle's point against the gradient)
    g = np.vstack([-np.eye(2), np.zeros((1, 2)), -np.eye(2)])
    status, x, iterations, _ = _ipm.solve_dense(g, np.r_[1.0, 1.0, 1.0, 0.0, 0.0], np.ones(2), 2, np.array([3]))
    assert status == _ipm.SOLVED and 0 < iterations < _ipm.MAX_ITER
    np.testing.assert_allclose(x, -np.ones(2) / np.sqrt(2), atol=1e-7)


@pytest.mark.parametrize("seed", range(12))
def test_same_optimum_as_clarabel(seed):
    # the synthesis' own form (linear rows, the ball, cones of dimension 3), 20-400 cone rows
    p = _program(seed, k=[20, 100, 400][seed % 3], n=[3, 6, 9, 12][seed % 4], cap=[0.05, 0.5, 5.0][seed % 3])
    a, b, q, n_lin, soc = p.dense_form()
    status, z, _, _ = _ipm.solve_dense(a, b, q, n_lin, np.array(soc))
    assert status == _ipm.SOLVED
    ref_status, z_ref = _clarabel(a, b, q, n_lin, soc)
    assert ref_status == "Solved"
    # the same optimal value; a feasible point (Clarabel's tolerances: 1e-8)
    assert q @ z == pytest.approx(q @ z_ref, abs=1e-7)
    assert _cone_margin(b - a @ z, n_lin, soc) >= -1e-7


@pytest.mark.parametrize("seed", range(4))
def test_cones_in_any_order(seed):
    # the solver stores the cones of dimension 3 apart from the others (_ipm's layout): cones of
    # dimensions 3, 4, 6 and the ball interleaved in the caller's order solve as Clarabel solves them
    rng = np.random.default_rng(seed)
    n, n_lin = 5, 4
    dims = [3, 6, 3, 3, n + 1, 4, 3, 3][seed % 2:]  # the ball |x| <= 2 among them
    rows = n_lin + sum(dims)
    g = rng.normal(size=(rows, n))
    slack = rng.uniform(0.1, 1.0, rows)  # strictly inside every cone at x0: a feasible program
    o = n_lin
    for d in dims:
        slack[o] += np.linalg.norm(slack[o + 1:o + d])
        o += d
    ball = n_lin + sum(dims[:dims.index(n + 1)])
    g[ball:ball + n + 1] = np.vstack([np.zeros(n), -np.eye(n)])  # slack = (2, x): bounded
    x0 = rng.normal(size=n)
    x0 *= 0.5 / np.linalg.norm(x0)
    h = g @ x0 + slack
    h[ball:ball + n + 1] = np.r_[2.0, np.zeros(n)]
    c = rng.normal(size=n)
    status, x, _, _ = _ipm.solve_dense(g, h, c, n_lin, np.array(dims))
    assert status == _ipm.SOLVED
    ref_status, x_ref = _clarabel(g, h, c, n_lin, dims)
    assert ref_status == "Solved"
    assert c @ x == pytest.approx(c @ x_ref, abs=1e-7)
    assert _cone_margin(h - g @ x, n_lin, dims) >= -1e-7


def test_an_infeasible_problem_is_not_called_solved():
    # x1 >= 2 with |x| <= 1: the synthesis then asks Clarabel (and SCS), whose certificates say infeasible
    p = ConeProgram(rhs=np.array([[1.0, 0.0]]), re=np.zeros((1, 2)), im=np.zeros((1, 2)), weight=np.ones(1),
                    linear=np.array([[1.0, 0.0]]), lower=np.array([2.0]), s_cap=1.0)
    a, b, q, n_lin, soc = p.dense_form()
    status, _, _, _ = _ipm.solve_dense(a, b, q, n_lin, np.array(soc))
    assert status != _ipm.SOLVED
    solve, x = conic.solve(p)
    assert x is None and solve.status in (conic.SolverStatus.INFEASIBLE, conic.SolverStatus.INFEASIBLE_INACCURATE)


def test_the_synthesis_subproblems_are_solved_here(monkeypatch):
    # a descent from a converged design (no step reaches the step cap, where Clarabel decides:
    # fjrtune.solver._conic.solve): its subproblems are solved here; Clarabel only the last, whose
    # optimum s = 0 (no rise is left) is degenerate, and where this method's dual residual stalls
    from fjrtune.solver.controller import Structure
    from fjrtune.solver.plants import benchmark_family
    from fjrtune.solver.specs import Spec
    from fjrtune.solver.synthesis import synthesize

    _, frf = benchmark_family(n_freq=60)
    first = synthesize(frf, Spec(gm=2.0, pm_deg=30.0, mt=1.3), Structure(qn=2, qd=2))
    clarabel_calls, here = [], []
    real, real_ipm = conic._solve_clarabel, _ipm.solve_dense
    monkeypatch.setattr(conic, "_solve_clarabel", lambda *args, **kw: clarabel_calls.append(1) or real(*args, **kw))
    monkeypatch.setattr(_ipm, "solve_dense", lambda *args: here.append(real_ipm(*args)[0]) or real_ipm(*args))
    again = synthesize(frf, Spec(gm=2.05, pm_deg=30.0, mt=1.3), Structure(qn=2, qd=2), initial=first.controller)
    assert again.feasible and again.status.name == "CONVERGED"
    assert here.count(_ipm.SOLVED) >= 2 and len(clarabel_calls) <= 1

"""The subproblem's conic standard form (fjrtune.solver._conic) against the same problem in cvxpy."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from fjrtune.solver import _conic as conic
from fjrtune.solver._conic import ConeProgram


def _cvxpy_optimum(p: ConeProgram) -> float:
    """The optimal s of the program written plainly in cvxpy (one cone per row)."""
    x, s = cp.Variable(p.rhs.shape[1]), cp.Variable()
    cons = [cp.norm(x, 2) <= 1, p.linear @ x >= p.lower, s <= p.s_cap]
    lhs = cp.vstack([p.re @ x, p.im @ x])
    cons.append(cp.SOC(p.rhs @ x - cp.multiply(p.weight, s), lhs, axis=0))
    prob = cp.Problem(cp.Maximize(s), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return float(s.value)


def _s_reached(p: ConeProgram, x: np.ndarray) -> float:
    """The largest s that x allows (every cone row with a positive weight, and the cap)."""
    room = p.rhs @ x - np.hypot(p.re @ x, p.im @ x)
    w = p.weight > 0
    return float(min(p.s_cap, np.min(room[w] / p.weight[w])))


def _random_program(seed: int, k: int = 40, n: int = 6) -> ConeProgram:
    rng = np.random.default_rng(seed)
    x0 = rng.normal(size=n)
    x0 /= 2 * np.linalg.norm(x0)
    # rows with room at x0 (so x0 with s = 0 is feasible and the optimum is finite)
    re, im = rng.normal(size=(k, n)), rng.normal(size=(k, n))
    rhs = rng.normal(size=(k, n))
    need = np.hypot(re @ x0, im @ x0) + rng.uniform(0.1, 1.0, k)
    rhs += np.outer((need - rhs @ x0) / (x0 @ x0), x0)
    linear = rng.normal(size=(5, n))
    lower = linear @ x0 - rng.uniform(0.05, 0.5, 5)
    return ConeProgram(rhs, re, im, rng.uniform(0.0, 2.0, k), linear, lower, s_cap=0.5 + seed % 3)


def test_known_answer():
    # maximize s with s <= x_1 - |x_2| and |x| <= 1: x = (1, 0), s = 1 (by hand)
    p = ConeProgram(rhs=np.array([[1.0, 0.0]]), re=np.array([[0.0, 1.0]]), im=np.zeros((1, 2)), weight=np.ones(1),
                    linear=np.zeros((0, 2)), lower=np.zeros(0), s_cap=10.0)
    status, x = conic.solve(p)
    assert status.status == conic.SolverStatus.OPTIMAL
    np.testing.assert_allclose(x, [1.0, 0.0], atol=1e-7)


def test_cap_binds():
    # the same with s <= 0.25: any x with x_1 - |x_2| >= 0.25 is optimal; the cap is reached
    p = ConeProgram(rhs=np.array([[1.0, 0.0]]), re=np.array([[0.0, 1.0]]), im=np.zeros((1, 2)), weight=np.ones(1),
                    linear=np.zeros((0, 2)), lower=np.zeros(0), s_cap=0.25)
    status, x = conic.solve(p)
    assert status.status == conic.SolverStatus.OPTIMAL
    assert _s_reached(p, x) == pytest.approx(0.25, abs=1e-7)


@pytest.mark.parametrize("seed", range(8))
def test_same_optimum_as_cvxpy(seed):
    p = _random_program(seed)
    status, x = conic.solve(p)
    assert status.status == conic.SolverStatus.OPTIMAL
    assert np.linalg.norm(x) <= 1 + 1e-7
    assert np.all(p.linear @ x >= p.lower - 1e-7)
    # the s that the returned x allows is the optimum of the plain formulation
    assert _s_reached(p, x) == pytest.approx(_cvxpy_optimum(p), abs=1e-6)


def test_infeasible_linear_rows():
    # x_1 >= 2 cannot hold with |x| <= 1
    p = ConeProgram(rhs=np.array([[1.0, 0.0]]), re=np.zeros((1, 2)), im=np.zeros((1, 2)), weight=np.ones(1),
                    linear=np.array([[1.0, 0.0]]), lower=np.array([2.0]), s_cap=1.0)
    status, x = conic.solve(p)
    assert x is None
    assert status.status in (conic.SolverStatus.INFEASIBLE, conic.SolverStatus.INFEASIBLE_INACCURATE)


def test_non_finite_data_is_refused():
    p = _random_program(0)
    p = ConeProgram(p.rhs, p.re.copy(), p.im, p.weight, p.linear, p.lower, p.s_cap)
    p.re[3, 1] = np.nan
    assert conic.solve(p) == (conic.Solve(conic.SolverStatus.NON_FINITE, None), None)


@pytest.mark.parametrize("seed", range(4))
def test_a_change_of_coordinates_solves_the_same_problem(seed):
    # x = M y with an invertible M (here LoopData.solver_basis of a discrete order-2 controller,
    # the delta-operator basis) is the same program: the same optimal s as cvxpy's
    # on x directly, and the x it returns satisfies the program's rows.
    from fjrtune.solver.controller import Structure
    from fjrtune.solver._loop_data import LoopData
    from fjrtune.solver.plants import benchmark_family

    _, frf = benchmark_family(n_freq=20)
    loop = LoopData.build(frf, Structure(qn=2, qd=2, ts_s=0.001))  # 0.1-100 Hz, below the Nyquist 500 Hz
    m = loop.solver_basis
    assert m is not None and m.shape == (6, 6) and np.linalg.cond(m) < 1e12
    p = _random_program(seed)
    in_y = ConeProgram(p.rhs, p.re, p.im, p.weight, p.linear, p.lower, p.s_cap, basis=m)
    status, x = conic.solve(in_y)
    assert status.solved
    assert _s_reached(p, x) == pytest.approx(_cvxpy_optimum(p), rel=1e-5, abs=1e-7)
    assert np.linalg.norm(x) <= 1 + 1e-7 and np.all(p.linear @ x >= p.lower - 1e-7)


@pytest.mark.parametrize("seed", range(4))
def test_the_scaled_coordinates_of_the_retry_solve_the_same_problem(seed):
    # conic.solve's retry before SCS: the program in coordinates x = M y whose columns have unit
    # norm over the data rows is the same program: mapped back, its solution reaches cvxpy's
    # optimum on the original one and satisfies its rows
    p = _random_program(seed)
    p = ConeProgram(p.rhs * [1e-3, 1e-2, 1.0, 1.0, 1e2, 1e3], p.re, p.im, p.weight, p.linear, p.lower, p.s_cap)  # uneven columns
    scaled = np.eye(6) / conic._column_norms(p, np.eye(6))
    assert not np.allclose(scaled, np.eye(6))
    a, b, q, n_lin, soc = p.standard_form(scaled)
    status, y = conic._solve_clarabel(a, b, q, n_lin, soc)
    assert status.solved
    x = scaled @ y
    assert np.linalg.norm(x) <= 1 + 1e-7 and np.all(p.linear @ x >= p.lower - 1e-7)
    assert _s_reached(p, x) == pytest.approx(_cvxpy_optimum(p), rel=1e-5, abs=1e-7)

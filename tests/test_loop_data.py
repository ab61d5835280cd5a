"""LoopData's discrete conditions: the convex zero rows and the subproblem's coordinates."""

from __future__ import annotations

import numpy as np
import pytest

from fjrtune.solver.controller import Controller, Structure
from fjrtune.solver._loop_data import LoopData
from fjrtune.solver.plants import benchmark_family, sample_frf

TS_S = 0.001


@pytest.fixture(scope="module")
def loops():
    _, frf = benchmark_family(n_freq=30)  # 0.1-100 Hz, below the Nyquist frequency 500 Hz
    return {qn: LoopData.build(frf, Structure(qn=qn, qd=qn, integrator=True, ts_s=TS_S)) for qn in (1, 3)}


def _x(loop: LoopData, zeros: np.ndarray) -> np.ndarray:
    """The coefficient vector of a controller with these zeros and poles at z = 0.5."""
    q = loop.structure.qd
    return loop.coefficients(Controller(np.real(np.poly(zeros)), np.real(np.polymul([1.0, -1.0], np.poly(np.full(q, 0.5)))), TS_S))


def _zero_rows(loop: LoopData, x_start: np.ndarray) -> np.ndarray:
    rows = loop.root_rows(x_start)
    return rows[-2 ** loop.structure.qn:]


def test_a_single_zero_near_z_1_is_held_exactly_at_the_circle(loops):
    # N = z - z0: N(1) = 1 - z0 = c_0 and c_1 = 1, so the rows ask |1 - z0| >= r, the circle itself
    loop = loops[1]
    _, r = loop.zero_disc()
    rows = _zero_rows(loop, _x(loop, np.array([0.5])))  # a start far from the circle
    assert rows.shape[0] == 2
    assert np.all(rows @ _x(loop, np.array([1 - 1.001 * r])) >= 0)
    assert np.any(rows @ _x(loop, np.array([1 - 0.999 * r])) < 0)
    assert np.any(rows @ _x(loop, np.array([1 + 0.5 * r])) < 0)  # inside, on the other side of z = 1


def test_no_numerator_that_meets_the_rows_has_a_zero_in_the_disc(loops):
    # Sufficiency on random numerators of degree 3 with one zero near z = 1 (inside or outside the
    # circle) and two more anywhere in the unit disc; and not vacuous: with the two far from
    # z = 1, a near zero 5 % outside the circle passes.
    loop = loops[3]
    centre, r = loop.zero_disc()
    rows = _zero_rows(loop, _x(loop, np.array([0.5, 0.2, -0.3])))
    rng = np.random.default_rng(7)
    passed = outside_passed = outside = 0
    for _ in range(400):
        near = 1 - r * rng.uniform(0.3, 3.0) * np.exp(1j * rng.uniform(-1.2, 1.2))
        if rng.random() < 0.5:
            zeros = np.array([near.real, rng.uniform(-0.9, 0.9), rng.uniform(-0.9, 0.9)])
        else:
            far = 0.8 * np.sqrt(rng.random()) * np.exp(1j * rng.uniform(0, np.pi))
            zeros = np.array([near.real, far, np.conj(far)])
        if np.all(rows @ _x(loop, zeros) >= 0):
            passed += 1
            assert np.min(np.abs(np.roots(np.poly(zeros)) - centre)) >= r * (1 - 1e-9)
        if abs(zeros[0] - 1) >= 1.05 * r and np.min(np.abs(zeros[1:] - 1)) > 0.1:
            outside += 1
            outside_passed += bool(np.all(rows @ _x(loop, zeros) >= 0))
    assert passed > 50 and outside > 50 and outside_passed == outside


def test_a_start_inside_keeps_its_own_level(loops):
    # a start with its zero inside the circle may not move it further in, and meets its own rows
    loop = loops[1]
    _, r = loop.zero_disc()
    x0 = _x(loop, np.array([1 - 0.5 * r]))
    rows = _zero_rows(loop, x0)
    assert np.all(rows @ x0 >= 0)
    assert np.any(rows @ _x(loop, np.array([1 - 0.45 * r])) < 0)


def test_the_solver_basis_is_the_delta_operator(loops):
    # x = M y: column j of each block holds the z-power coefficients of ((z - 1) / h)^j, so N
    # evaluated through M is the polynomial in w = (z - 1) / h (checked at a few points)
    loop = loops[3]
    m = loop.solver_basis
    h = loop.omega_scale * TS_S
    y = np.arange(1.0, loop.n_params + 1)
    x = m @ y
    qn1 = loop.structure.qn + 1
    for z in (0.3 + 0.2j, 1.0, -0.7j):
        w = (z - 1) / h
        assert np.polyval(x[:qn1][::-1], z) == pytest.approx(np.polyval(y[:qn1][::-1], w))
        assert np.polyval(x[qn1:][::-1], z) == pytest.approx(np.polyval(y[qn1:][::-1], w))
    assert LoopData.build(benchmark_family(n_freq=10)[1], Structure()).solver_basis is None


def test_a_pole_cannot_leave_the_disc_where_the_last_one_sat_on_its_edge(loops):
    # Seen with the delta basis: a pole held at the edge of its disc (-0.53349)
    # stepped just outside (-0.53358) with Re(conj(D_c) D) > 0 on the circle, D_c being ~0 at
    # that point, and went on to -0.99937 (unstable on the true plants). The roots are counted.
    loop = loops[1]
    qn1 = loop.structure.qn + 1
    x0 = _x(loop, np.array([0.5]))
    centre, radius = disc = loop.pole_disc(x0)
    edge = centre - radius

    def with_pole(p: float) -> np.ndarray:
        x = x0.copy()
        x[qn1:] = [-p, 1.0]  # D's free part z - p
        return x

    assert loop.denominator_stays_stable(with_pole(0.5), with_pole(0.6), disc)
    assert not loop.denominator_stays_stable(with_pole(edge), with_pole(edge - 1e-4 * radius), disc)
    assert not loop.denominator_stays_stable(with_pole(0.5), with_pole(edge - 1e-3), disc)


@pytest.fixture(scope="module")
def continuous():
    _, frf = benchmark_family(n_freq=30)
    return LoopData.build(frf, Structure(qn=2, qd=2))


def _with_denominator(loop: LoopData, roots: np.ndarray) -> np.ndarray:
    """A coefficient vector whose free denominator has these roots (rad/s) and numerator 1."""
    return loop.coefficients(Controller(np.array([1.0]), np.real(np.poly(roots))))


def _pair(mag: float, damping: float) -> np.ndarray:
    return mag * np.array([-damping + 1j * np.sqrt(1 - damping**2), -damping - 1j * np.sqrt(1 - damping**2)])


def test_a_root_on_the_boundary_is_moved_in_for_the_rows_and_the_others_kept(continuous):
    from fjrtune.solver._loop_data import BOUNDARY_GAP

    loop = continuous
    angle = 0.5 * np.pi + np.arcsin(0.1)  # the ray of damping ratio 0.1
    qn1 = loop.structure.qn + 1
    x_on = _with_denominator(loop, _pair(50.0, 0.1))
    a = loop.reference_denominator(x_on, angle=angle)
    moved = np.roots(a[::-1])
    assert np.allclose(np.abs(moved), 50.0 / loop.omega_scale)  # the same magnitude (scaled s)
    assert np.allclose(-moved.real / np.abs(moved), 0.1 + BOUNDARY_GAP)
    x_far = _with_denominator(loop, _pair(50.0, 0.5))
    assert np.array_equal(loop.reference_denominator(x_far, angle=angle), x_far[qn1:])


def test_a_root_on_the_boundary_can_slide_along_it_but_not_cross(continuous):
    # With Re(conj(D_c) D) > 0 as the exact check, a pole pair of D_c on the damping ray pinned
    # the descent: that real part is 0 at the root for every D, and every step was rejected (seen
    # on tests/test_synthesis_property.py's three_mass seed 14, order 4, from the model start:
    # stuck at zeta 22.97, the reference formulation reaching 25.56). The roots are counted now.
    loop = continuous
    angle = 0.5 * np.pi + np.arcsin(0.1)
    x_c = _with_denominator(loop, _pair(50.0, 0.1))
    assert loop.denominator_stays_stable(x_c, _with_denominator(loop, _pair(51.0, 0.1)), angle=angle)
    assert loop.denominator_stays_stable(x_c, _with_denominator(loop, _pair(50.0, 0.12)), angle=angle)
    assert not loop.denominator_stays_stable(x_c, _with_denominator(loop, _pair(50.0, 0.099)), angle=angle)
    # x_c meets the stability rows taken against the moved-in roots
    rows, _ = loop.stability_rows(x_c, angle=angle)
    assert np.all(rows @ x_c >= -1e-12)


@pytest.mark.parametrize("structure", [Structure(2, 2), Structure(3, 3, integrator=True), Structure(2, 2, ts_s=0.001)])
def test_the_lines_alone_of_the_descents_data_are_the_lines_data(structure):
    # A search takes its lead starts and baselines' data as the descents' data without the points
    # between the lines (multistart._Search.lines), not a second build: the two must be equal,
    # field by field and bit for bit (scales included), or the starts would move.
    import dataclasses

    from fjrtune.solver._between import BETWEEN_LOG_SPACING

    frf = sample_frf()
    alone = LoopData.build(frf, structure)
    cut = LoopData.build(frf, structure, between=BETWEEN_LOG_SPACING).lines_only()
    assert cut.omega_rad_s.size < LoopData.build(frf, structure, between=BETWEEN_LOG_SPACING).omega_rad_s.size
    for f in dataclasses.fields(alone):
        x, y = getattr(alone, f.name), getattr(cut, f.name)
        assert (np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y), f.name

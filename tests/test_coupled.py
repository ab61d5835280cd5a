"""Several loops closed together (solver/coupled.py) against closed forms and python-control.

Reference numbers: the closed-loop poles of control.feedback on a coupled two-joint rigid arm
(python-control), the determinant identities of a diagonal and a block matrix (closed forms), and
the zeros of a return difference built from known poles and zeros (closed form).
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from fjrtune.solver import coupled
from fjrtune.solver.analysis import nyquist_unstable_poles
from fjrtune.solver.controller import Controller

TWO_PI = 2 * np.pi
FREQ_HZ = np.geomspace(0.05, 500.0, 4000)
S = 2j * np.pi * FREQ_HZ
# Two joints of a rigid arm with friction: M q'' + B q' = u, inertia coupled (M off-diagonal).
M = np.array([[2.0, 0.8], [0.8, 1.0]])
B = np.diag([0.3, 0.2])


def arm_frf(s: np.ndarray = S) -> np.ndarray:
    """G(s) = (s^2 M + s B)^-1, (K, 2, 2): one integrator per joint (friction), as the arm's."""
    return np.linalg.inv(s[:, None, None] ** 2 * M + s[:, None, None] * B)


def arm_ss() -> control.StateSpace:
    """The same plant as state space, x = [q, q']."""
    minv = np.linalg.inv(M)
    a = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), -minv @ B]])
    b = np.vstack([np.zeros((2, 2)), minv])
    return control.ss(a, b, np.hstack([np.eye(2), np.zeros((2, 2))]), np.zeros((2, 2)))


def lead(k: float, z: float, p: float) -> control.TransferFunction:
    """k (s/z + 1) / (s/p + 1)^2: PD with a second-order filter (rad/s)."""
    return control.tf([k / z, k], np.polymul([1 / p, 1], [1 / p, 1]))


def python_control_rhp_poles(k1: float, k2: float) -> int:
    """Closed-loop poles right of the axis, from control.feedback of G diag(C1, C2)."""
    c = control.append(control.ss(lead(k1, 2.0, 60.0)), control.ss(lead(k2, 3.0, 80.0)))
    closed = control.feedback(arm_ss() * c, np.eye(2))
    return int(np.sum(closed.poles().real > 0))


def responses(k1: float, k2: float) -> tuple[np.ndarray, list[Controller]]:
    ctrls = [Controller.from_tf(lead(k1, 2.0, 60.0)), Controller.from_tf(lead(k2, 3.0, 80.0))]
    return np.stack([c.evaluate(TWO_PI * FREQ_HZ) for c in ctrls], axis=1), ctrls


@pytest.mark.parametrize("k1, k2", [(20.0, 10.0), (2000.0, 10.0), (20.0, 900.0), (3000.0, 1500.0)])
def test_generalized_nyquist_counts_python_controls_poles(k1, k2):
    c, ctrls = responses(k1, k2)
    got = coupled.closed_loop_stability(FREQ_HZ, arm_frf(), ctrls)
    assert got.unstable_poles == python_control_rhp_poles(k1, k2)
    assert got.boundary_poles == 2  # one integrator per joint


def test_diagonal_plant_gives_the_product_of_the_loops():
    # closed form: det(I + diag(g) diag(c)) = prod(1 + g_i c_i), and the winding is the sum
    g = np.stack([1 / (S**2 * 2.0 + 0.3 * S), 1 / (S**2 * 1.0 + 0.2 * S)], axis=1)
    c, ctrls = responses(2000.0, 900.0)
    d = coupled.return_difference(np.einsum("ki,ij->kij", g, np.eye(2)), c)
    np.testing.assert_allclose(d, np.prod(1 + g * c, axis=1), rtol=1e-12)
    siso = [nyquist_unstable_poles(g[:, i] * c[:, i], 0, 1) for i in range(2)]
    mimo = coupled.closed_loop_stability(FREQ_HZ, np.einsum("ki,ij->kij", g, np.eye(2)), ctrls)
    # python-control: each loop alone, 1/(J s^2 + b s) under its lead, has two poles right of the axis
    plants = [control.tf([1], [2.0, 0.3, 0]), control.tf([1], [1.0, 0.2, 0])]
    leads = [lead(2000.0, 2.0, 60.0), lead(900.0, 3.0, 80.0)]
    reference = [int(np.sum(control.feedback(p * k, 1).poles().real > 0)) for p, k in zip(plants, leads)]
    assert siso == reference == [2, 2]
    assert mimo.unstable_poles == sum(siso)


def test_effective_plant_is_the_schur_complement():
    # closed form: det(I + G C) = det(I + G_oo C_o) (1 + c_j g_j) with g_j the effective plant
    G = arm_frf()
    c, _ = responses(300.0, 200.0)
    g = coupled.effective_plants(G, c)
    d = coupled.return_difference(G, c)
    for j in range(2):
        o = 1 - j
        np.testing.assert_allclose(d, (1 + G[:, o, o] * c[:, o]) * (1 + c[:, j] * g[:, j]), rtol=1e-9)
        # and g_j = G_jj - G_jo c_o G_oj / (1 + G_oo c_o)
        expect = G[:, j, j] - G[:, j, o] * c[:, o] * G[:, o, j] / (1 + G[:, o, o] * c[:, o])
        np.testing.assert_allclose(g[:, j], expect, rtol=1e-9)


def test_rigid_body_fit_recovers_inertia_and_friction():
    a, b = coupled.rigid_body_fit(FREQ_HZ, arm_frf())
    np.testing.assert_allclose(a, M, rtol=1e-9)
    np.testing.assert_allclose(b, B, rtol=1e-9, atol=1e-12)


def test_least_damped_mode_finds_a_known_pole():
    # closed form: d(s) = (s - p)(s - conj p) / ((s + 5)(s + 40)) has zeros at p = -1.5 +- j 2 pi 12
    p = -1.5 + 1j * TWO_PI * 12.0
    f = np.linspace(0.2, 100.0, 500)  # 0.2 Hz lines, as a measured grid
    s = 2j * np.pi * f
    d = (s - p) * (s - np.conj(p)) / ((s + 5.0) * (s + 40.0))
    mode = coupled.least_damped_mode(f, d)
    assert mode.freq_hz == pytest.approx(12.0, rel=1e-3)
    assert mode.decay_1_s == pytest.approx(1.5, rel=0.02)
    assert mode.pole_radius(0.001) == pytest.approx(np.exp(-1.5e-3), rel=1e-4)
    # noise on a plateau makes no mode: 1/d flat up to 2 % complex noise (the measured matrix's level)
    noise = np.random.default_rng(0).standard_normal((2, f.size))
    flat = 1.0 + 0.02 * (noise[0] + 1j * noise[1]) / np.sqrt(2)
    assert coupled.least_damped_mode(f, flat) is None


def test_check_decentralized_reports_each_loop():
    G = arm_frf()

    class Config:
        name, freq_hz, response = "c", FREQ_HZ, G

    _, ok = responses(20.0, 10.0)
    _, bad = responses(3000.0, 1500.0)
    good = coupled.check_decentralized([Config], ok)
    assert good.stable and [a.stable for a in good.configs[0].loops] == [True, True]
    doc = good.to_dict()
    assert doc["stable"] and doc["configs"][0]["loops"]["2"]["stable"]
    worse = coupled.check_decentralized([Config], bad)
    assert not worse.stable and worse.configs[0].stability.unstable_poles == python_control_rhp_poles(3000.0, 1500.0)


def test_check_decentralized_stops_when_cancelled():
    # the dashboard withdraws a stale whole-arm check when the next design starts
    import threading

    from fjrtune.solver.cancel import Cancelled

    class Config:
        name, freq_hz, response = "c", FREQ_HZ, arm_frf()

    _, ok = responses(20.0, 10.0)
    cancel = threading.Event()
    assert coupled.check_decentralized([Config], ok, cancel=cancel).stable  # not set: runs
    cancel.set()
    with pytest.raises(Cancelled):
        coupled.check_decentralized([Config], ok, cancel=cancel)

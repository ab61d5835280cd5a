"""FRFs between measured configurations, interpolated in the scheduling value theta.

A flexible joint's theta is the inertia of one body (the link's reflected inertia M(q)[j, j]); it
enters the joint's equations of motion in one place, as theta s^2 on one body's row, a rank-one
term. At each frequency every transfer function of such a system is then a linear-fractional
(Moebius) function of theta, G(theta) = (a theta + b) / (c theta + d): by the matrix inversion
lemma, (K(s) + theta s^2 e e^T)^-1 differs from K(s)^-1 by a rank-one term with theta / (1 + theta
s^2 e^T K^-1 e) as its factor. A Moebius function is fixed by three of its values, so the FRFs of
three configurations give the plant at every theta between them, exactly for noise-free data of
such a plant (motor and link, a two- or three-mass chain, collocated or not: the test plants of
fjrtune.solver.plants). Measurement noise, damping that is not physical and theta-dependent
friction make it approximate; tests/test_scheduled.py compares it with the true models of
generated families at theta between their configurations.

With two configurations only, 1 / G is interpolated linearly in theta, which is the Moebius form
with the link's response rigid (1 / G = A + theta B for a torque -> link-angle plant whose link is
one rigid body).
"""

from __future__ import annotations

import numpy as np

from .frf import FRFConfig, FRFData

# A frequency line counts as common to two configurations when they agree to this (relative).
LINE_TOL = 1e-9


def common_lines_hz(frf: FRFData) -> np.ndarray:
    """The frequency lines every configuration of ``frf`` has (Hz, increasing).

    Raises
    ------
    ValueError
        When fewer than half of the first configuration's lines are common to all: FRFs between
        configurations are interpolated line by line.
    """
    freq = frf.configs[0].freq_hz
    keep = np.ones(freq.size, dtype=bool)
    for c in frf.configs[1:]:
        k = np.searchsorted(c.freq_hz, freq)
        k = np.clip(k, 0, c.freq_hz.size - 1)
        near = np.abs(c.freq_hz[k] - freq) <= LINE_TOL * freq
        km = np.clip(k - 1, 0, c.freq_hz.size - 1)
        near |= np.abs(c.freq_hz[km] - freq) <= LINE_TOL * freq
        keep &= near
    if np.count_nonzero(keep) < max(2, freq.size // 2):
        raise ValueError(
            f"the configurations share {np.count_nonzero(keep)} of {freq.size} frequency lines: a scheduled design "
            "interpolates the FRF between configurations line by line; measure every configuration on the same lines"
        )
    return freq[keep]


def _on_lines(config: FRFConfig, freq_hz: np.ndarray) -> np.ndarray:
    """The configuration's response at ``freq_hz`` (lines it has)."""
    k = np.clip(np.searchsorted(config.freq_hz, freq_hz * (1 - LINE_TOL)), 0, config.freq_hz.size - 1)
    return config.response[k]


def interpolate(frf: FRFData, thetas: np.ndarray, freq_hz: np.ndarray | None = None) -> np.ndarray:
    """The plant at scheduling values ``thetas`` on the common lines: (lines, len(thetas)) complex.

    Between two measured configurations the Moebius function through the three nearest in theta
    is used (the two around the value and the nearer next one), or 1 / G linear in theta with
    two configurations. ``thetas`` must lie within the measured range.

    Parameters
    ----------
    frf : FRFData
        Configurations with distinct ``theta``.
    thetas : ndarray
        Scheduling values, each within [min theta, max theta].
    freq_hz : ndarray, optional
        Lines to use (default :func:`common_lines_hz`).
    """
    th = np.array([c.theta for c in frf.configs], dtype=float)
    order = np.argsort(th)
    th = th[order]
    freq = common_lines_hz(frf) if freq_hz is None else freq_hz
    g = np.column_stack([_on_lines(frf.configs[i], freq) for i in order])  # (lines, configs) by theta
    thetas = np.atleast_1d(np.asarray(thetas, dtype=float))
    if np.any(thetas < th[0] * (1 - 1e-12)) or np.any(thetas > th[-1] * (1 + 1e-12)):
        raise ValueError(f"theta values {thetas} reach outside the measured range [{th[0]:g}, {th[-1]:g}]")
    out = np.empty((freq.size, thetas.size), dtype=complex)
    for j, t in enumerate(thetas):
        hit = np.flatnonzero(np.isclose(th, t, rtol=1e-12, atol=0.0))
        if hit.size:
            out[:, j] = g[:, hit[0]]
            continue
        b = int(np.clip(np.searchsorted(th, t), 1, th.size - 1))  # th[b - 1] < t < th[b]
        a = b - 1
        if th.size == 2:
            lam = (t - th[a]) / (th[b] - th[a])
            out[:, j] = 1.0 / ((1 - lam) / g[:, a] + lam / g[:, b])
            continue
        # the third configuration: the nearer neighbour of the interval (in log theta)
        if a == 0:
            c = b + 1
        elif b == th.size - 1:
            c = a - 1
        else:
            c = a - 1 if np.log(th[a] / th[a - 1]) <= np.log(th[b + 1] / th[b]) else b + 1
        out[:, j] = moebius(th[[a, b, c]], g[:, [a, b, c]], t)
    return out


def moebius(theta3: np.ndarray, g3: np.ndarray, theta: float) -> np.ndarray:
    """The Moebius function through (theta3[k], g3[:, k]), k = 0..2, at ``theta``, per line.

    With h(theta) = 1 / (G(theta) - G_0), a Moebius function with its pole at theta_0:
    h = alpha + beta / (theta - theta_0), fitted to the other two points.
    """
    t0, t1, t2 = theta3
    g0, g1, g2 = g3[:, 0], g3[:, 1], g3[:, 2]
    h1, h2 = 1.0 / (g1 - g0), 1.0 / (g2 - g0)
    u1, u2 = 1.0 / (t1 - t0), 1.0 / (t2 - t0)
    beta = (h1 - h2) / (u1 - u2)
    alpha = h1 - beta * u1
    h = alpha + beta / (theta - t0)
    return g0 + 1.0 / h

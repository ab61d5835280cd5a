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

Configurations close in theta. The Moebius function is fitted from differences of the data over
differences of theta (h = 1 / (G - G_0) per 1 / (theta - theta_0)): an error e in the data (noise,
or what differs between two configurations besides theta, as the other joints' angles on an arm)
moves the fit by about e / (delta theta / theta). Two configurations whose theta differ by less
than :data:`RESOLUTION` (5 %) are therefore never used together in one fit: with 1 % noise their
difference could be a fifth noise, and on the arm's joints 5 and 6 poses 0.5 % apart in theta have
FRFs 17-23 % apart. The interpolation is made only inside a *wide* interval (its two neighbouring
configurations at least RESOLUTION apart), through its two ends and the nearest configuration at
least RESOLUTION beyond the nearer end (the two-point form when there is none); it equals the data
at the ends. Inside a *close* interval theta does not tell the configurations apart, and no FRF is
interpolated there (:func:`interval_kinds`; the scheduled synthesis holds the controller there on
both ends' own data instead).
"""

from __future__ import annotations

import numpy as np

from .frf import FRFConfig, FRFData

# A frequency line counts as common to two configurations when they agree to this (relative).
LINE_TOL = 1e-9
# Configurations whose theta differ by less than this ratio are not told apart by theta: no
# interpolation fits through two of them (the module docstring).
RESOLUTION = 1.05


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


def interval_kinds(thetas: np.ndarray, resolution: float | None = None) -> np.ndarray:
    """Per interval between neighbouring sorted ``thetas`` (n - 1 of them), True where it is wide:
    its ends at least ``resolution`` (default :data:`RESOLUTION`) apart (:func:`_apart`), so that
    theta tells them apart."""
    resolution = RESOLUTION if resolution is None else resolution
    th = np.sort(np.asarray(thetas, dtype=float))
    return np.array([bool(_apart(th[k + 1:k + 2], th[k], resolution)[0]) for k in range(th.size - 1)], dtype=bool)


def interpolate(frf: FRFData, thetas: np.ndarray, freq_hz: np.ndarray | None = None,
                resolution: float | None = None) -> np.ndarray:
    """The plant at scheduling values ``thetas`` on the common lines: (lines, len(thetas)) complex.

    Inside a wide interval between two measured configurations (:func:`interval_kinds`) the
    Moebius function through its two ends and the nearest configuration at least ``resolution``
    beyond the nearer end (in log theta) is used, or 1 / G linear in theta when no configuration
    lies that far beyond either end. ``thetas`` must lie within the measured range, each at a
    measured theta or inside a wide interval.

    Parameters
    ----------
    frf : FRFData
        Configurations with distinct ``theta``.
    thetas : ndarray
        Scheduling values, each within [min theta, max theta].
    freq_hz : ndarray, optional
        Lines to use (default :func:`common_lines_hz`).
    resolution : float, optional
        The ratio of theta below which two configurations are not told apart (default
        :data:`RESOLUTION`).

    Raises
    ------
    ValueError
        For a theta outside the measured range, or inside an interval whose ends lie closer than
        ``resolution``.
    """
    resolution = RESOLUTION if resolution is None else resolution
    th = np.array([c.theta for c in frf.configs], dtype=float)
    order = np.argsort(th)
    th = th[order]
    names = [frf.configs[i].name for i in order]
    wide = interval_kinds(th, resolution)
    freq = common_lines_hz(frf) if freq_hz is None else freq_hz
    g = np.column_stack([_on_lines(frf.configs[i], freq) for i in order])  # (lines, configs) by theta
    thetas = np.atleast_1d(np.asarray(thetas, dtype=float))
    if np.any(thetas < th[0] * (1 - 1e-12)) or np.any(thetas > th[-1] * (1 + 1e-12)):
        raise ValueError(f"theta values {thetas} reach outside the measured range [{th[0]:g}, {th[-1]:g}]")
    logs = np.log(th) if th[0] > 0 else th
    out = np.empty((freq.size, thetas.size), dtype=complex)
    for j, t in enumerate(thetas):
        hit = np.flatnonzero(np.isclose(th, t, rtol=1e-12, atol=0.0))
        if hit.size:
            out[:, j] = g[:, hit[0]]
            continue
        b = int(np.clip(np.searchsorted(th, t), 1, th.size - 1))  # th[b - 1] < t < th[b]
        a = b - 1
        if not wide[a]:
            raise ValueError(f"theta = {t:g} lies between configurations '{names[a]}' and '{names[b]}', whose theta differ by "
                             f"less than {100 * (resolution - 1):g} %: theta does not tell them apart, and no FRF is "
                             "interpolated between them")
        # the third configuration: the nearest one at least `resolution` beyond an end
        below = np.flatnonzero((np.arange(th.size) < a) & _apart(th, th[a], resolution))
        above = np.flatnonzero((np.arange(th.size) > b) & _apart(th, th[b], resolution))
        c_lo = below[-1] if below.size else None
        c_hi = above[0] if above.size else None
        if c_lo is None and c_hi is None:
            lam = (t - th[a]) / (th[b] - th[a])
            out[:, j] = 1.0 / ((1 - lam) / g[:, a] + lam / g[:, b])
            continue
        if c_hi is None or (c_lo is not None and logs[a] - logs[c_lo] <= logs[c_hi] - logs[b]):
            c = c_lo
        else:
            c = c_hi
        out[:, j] = moebius(th[[a, b, c]], g[:, [a, b, c]], t)
    return out


def _apart(th: np.ndarray, t: float, resolution: float) -> np.ndarray:
    """Which of ``th`` lie at least ``resolution`` from ``t``: by ratio for positive theta, else by
    ``resolution - 1`` times the larger magnitude."""
    th = np.asarray(th, dtype=float)
    lo, hi = np.minimum(th, t), np.maximum(th, t)
    if t > 0 and np.all(th > 0):
        return hi >= lo * resolution * (1 - 1e-12)
    return hi - lo >= (resolution - 1) * np.maximum(np.abs(lo), np.abs(hi)) * (1 - 1e-12)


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

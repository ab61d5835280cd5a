"""A controller checked on the true plants that produced the data: exact closed-loop stability
(python-control) and the spec on a dense frequency grid, with a stated tolerance for what 1 %
measurement noise and a finite grid cannot show.

Used by the property tests and the ratio benchmark, where the true model is known
(:mod:`fjrtune.solver.plants`). Frequencies in Hz (``*_hz``) or rad/s (``omega_rad_s``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from . import _spec_check as spec_check
from .controller import Controller
from .frf import FRFData
from .plants import DiscretePlant, FlexibleJoint, Plant
from .specs import Spec

# The delay of a continuous loop enters the closed-loop poles as a [n/n] Pade approximant, n the
# first of PADE_ORDERS whose phase error (against exp(-j w T)) stays below PADE_PHASE_TOL up to the
# highest frequency where |L| >= 1 (:func:`pade_valid_wt`). Above it |L| < 1, where no error of an
# all-pass factor can change the winding of 1 + L around 0, so the Pade closed loop has the true
# number of unstable poles.
PADE_ORDERS = (8, 12, 16, 20, 24, 32)
PADE_PHASE_TOL = 1e-3
# Beyond them (|L| >= 1 at w T > 50, e.g. a lightly damped controller pole far above the data) the
# Nyquist criterion with the exact delay decides, on a grid where 1 + L turns by less than this
# between neighbouring points.
NYQUIST_STEP_RAD = 0.2
# Noise part of the tolerance, in units of the noise level: the data points carry
# e ~ complex Gaussian with E|e|^2 = noise^2, so |e|^2 is exponential with mean noise^2 and
# P(|e| > 4 noise) = exp(-16) = 1.1e-7 per point; over a family's ~10^3 points the chance that the
# truth differs from some measured point by more is 1e-4. A design may meet its bounds exactly on
# noisy points, so on the truth it can miss them by that much and no more.
NOISE_SIGMAS = 4.0
# Dense grid: this many log-spaced points per interval between neighbouring data frequencies.
POINTS_PER_INTERVAL = 16


@dataclass(frozen=True)
class TrueCheck:
    """Outcome of :func:`true_check`.

    Attributes
    ----------
    stable : bool
        Every configuration's closed loop is stable (exact, see :func:`true_check`).
    stability_margin : float
        Worst configuration: the largest real part of a closed-loop pole in rad/s (continuous), or
        the largest closed-loop pole modulus minus 1 (discrete); < 0 when stable. Configurations
        decided by the Nyquist count (see NYQUIST_STEP_RAD) count as inf when unstable and are left
        out when stable (nan if all are).
    activity : dict of str to float
        Worst value over configurations and the dense grid of each spec check with the tolerance
        applied (``margin``, ``T``, and ``U`` when alpha > 0); <= 1 where the spec holds.
    raw_activity : dict of str to float
        The same without tolerance: r_m / |L + sigma|, |W_T T|, alpha |U|.
    zeta_rad_s : float
        min w |1 + L| on the dense grid of the true loop (the data's zeta, on the truth).
    violations : list of str
        In words, one per configuration and kind.
    """

    stable: bool
    stability_margin: float
    activity: dict[str, float]
    raw_activity: dict[str, float]
    zeta_rad_s: float
    violations: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Stable on every configuration and every spec check within tolerance."""
        return self.stable and not self.violations


def _scaled(poly: np.ndarray, w0: float) -> np.ndarray:
    """Coefficients of p(w0 s) (highest power first): the polynomial in s / w0."""
    poly = np.asarray(poly, dtype=float)
    return poly * w0 ** np.arange(poly.size - 1, -1, -1)


class PadeNotValid(ValueError):
    """No Pade approximant of PADE_ORDERS is valid wherever |L| >= 1."""


@functools.lru_cache(maxsize=None)
def pade_valid_wt(order: int) -> float:
    """The largest w T up to which the [order/order] Pade approximant of exp(-s T) has a phase error
    below PADE_PHASE_TOL (order 8: 8.98, 16: 22.3, 32: 50.9)."""
    import control

    num, den = control.pade(1.0, order)
    x = np.linspace(1e-3, 6.0 * order, 40000)
    err = np.abs(np.angle(np.polyval(num, 1j * x) / np.polyval(den, 1j * x) * np.exp(1j * x)))
    bad = np.flatnonzero(err >= PADE_PHASE_TOL)
    return float(x[bad[0] - 1]) if bad.size else float(x[-1])


def _pade_order(controller: Controller, plant: FlexibleJoint, omega_scale_rad_s: float) -> int:
    """The first of PADE_ORDERS valid wherever |L| >= 1: on a log grid of 12 decades around
    ``omega_scale_rad_s`` and at the resonances of the controller and the plant (where |L| peaks)."""
    peaks = np.abs(np.concatenate([controller.poles().imag, plant.resonances]))
    w = np.sort(np.concatenate([np.geomspace(1e-6, 1e6, 6000) * omega_scale_rad_s, peaks[peaks > 0]]))
    with np.errstate(all="ignore"):
        loud = w[~(np.abs(controller.evaluate(w) * plant.evaluate(w)) < 1.0)]
    needed = float(loud.max()) * plant.delay_s if loud.size else 0.0
    for order in PADE_ORDERS:
        if pade_valid_wt(order) >= needed:
            return order
    raise PadeNotValid(f"|L| >= 1 up to w T = {needed:.3g}, beyond the Pade approximants of orders up to {PADE_ORDERS[-1]}")


def closed_loop_margin(controller: Controller, plant: Plant, omega_scale_rad_s: float = 1.0) -> float:
    """The largest real part of the closed-loop poles in rad/s (continuous, the delay as a Pade
    approximant of an order from PADE_ORDERS) or the largest pole modulus minus 1 (discrete, exact
    delay in z), from python-control; < 0 when the loop is stable.

    Continuous polynomials are taken in s / ``omega_scale_rad_s`` (a time scaling that leaves the
    poles' signs alone) so that their coefficients stay of one order.
    """
    import control

    if isinstance(plant, DiscretePlant):
        if controller.ts_s is None or not np.isclose(controller.ts_s, plant.ts_s, rtol=1e-12):
            raise ValueError(f"plant sampled at {plant.ts_s} s needs a discrete controller at that sample time, got ts={controller.ts_s}")
        loop = control.ss(controller.to_tf()) * control.ss(plant.tf())
        return float(np.max(np.abs(control.feedback(loop, 1).poles())) - 1.0)
    if not isinstance(plant, FlexibleJoint) or controller.ts_s is not None:
        raise ValueError("a FlexibleJoint needs a continuous controller (and a DiscretePlant a discrete one)")
    w0 = omega_scale_rad_s
    g = plant.tf()
    parts = [
        control.tf(_scaled(controller.num, w0), _scaled(controller.den, w0)),
        control.tf(_scaled(g.num[0][0], w0), _scaled(g.den[0][0], w0)),
    ]
    if plant.delay_s > 0:
        num, den = control.pade(plant.delay_s, _pade_order(controller, plant, w0))
        parts.append(control.tf(_scaled(num, w0), _scaled(den, w0)))
    loop = control.ss(parts[0])
    for p in parts[1:]:
        loop = loop * control.ss(p)
    return float(np.max(control.feedback(loop, 1).poles().real) * w0)


def nyquist_unstable_count(controller: Controller, plant: FlexibleJoint, omega_scale_rad_s: float, max_refinements: int = 24) -> int:
    """Closed-loop unstable poles of a continuous loop with the exact delay exp(-j w T), by the
    Nyquist criterion on a grid refined until 1 + L turns by less than NYQUIST_STEP_RAD between
    neighbouring points (for loops whose |L| >= 1 beyond every Pade approximant of PADE_ORDERS).

    The grid spans 16 decades around ``omega_scale_rad_s``, with 601 extra points across each
    lightly damped pole of the controller and the plant (+-30 half-widths), and is cut where |L|
    has rolled off below 1e-3 past every pole.
    """
    from .analysis import nyquist_unstable_poles

    poles = np.concatenate([controller.poles(), np.roots(plant.tf().den[0][0])])
    poles = poles[np.abs(poles.imag) > 0]
    w = [np.geomspace(1e-8, 1e8, 40000) * omega_scale_rad_s]
    for p in poles:
        zeta = max(-p.real / abs(p), 1e-12)
        w.append(abs(p) * (1.0 + zeta * np.linspace(-30.0, 30.0, 601)))
    w = np.unique(np.concatenate(w))
    w = w[w > 0]
    with np.errstate(all="ignore"):
        for _ in range(max_refinements):
            f = 1.0 + controller.evaluate(w) * plant.evaluate(w)
            turn = np.abs(np.angle(f[1:] / f[:-1]))
            coarse = np.flatnonzero(turn > NYQUIST_STEP_RAD)
            if coarse.size == 0:
                break
            w = np.sort(np.concatenate([w, np.sqrt(w[coarse] * w[coarse + 1])]))
        else:
            raise ValueError("the Nyquist curve could not be resolved: refine the grid")
        L = controller.evaluate(w) * plant.evaluate(w)
    beyond = max(float(np.max(np.abs(poles), initial=0.0)), omega_scale_rad_s)
    quiet = np.flatnonzero((w > beyond) & (np.abs(L) < 1e-3))
    if quiet.size == 0:
        raise ValueError("|L| does not roll off below 1e-3 within the grid; cannot close the Nyquist curve")
    end = quiet[0] + 1
    return int(nyquist_unstable_poles(L[:end], controller.unstable_poles(), plant.integrators + controller.boundary_poles()))


def _dense_grid(freq_hz: np.ndarray, per_interval: int) -> np.ndarray:
    """The data frequencies and ``per_interval - 1`` log-spaced points between each neighbouring pair."""
    logf = np.log(freq_hz)
    t = np.arange(per_interval) / per_interval
    inner = (logf[:-1, None] + t[None, :] * np.diff(logf)[:, None]).reshape(-1)
    return np.exp(np.append(inner, logf[-1]))


def _interpolated(freq_hz: np.ndarray, response: np.ndarray, dense_hz: np.ndarray) -> np.ndarray:
    """The response on the dense grid as the data points show it: log-magnitude and unwrapped phase
    interpolated linearly in log frequency."""
    logf = np.log(freq_hz)
    mag = np.interp(np.log(dense_hz), logf, np.log(np.abs(response)))
    phase = np.interp(np.log(dense_hz), logf, np.unwrap(np.angle(response)))
    return np.exp(mag + 1j * phase)


def tolerant_activities(c: np.ndarray, L: np.ndarray, spec: Spec, omega_rad_s: np.ndarray, tol: np.ndarray | float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each spec check at each frequency, plain (:func:`fjrtune.solver._spec_check.activities`) and for
    the best plant G (1 + delta), |delta| <= tol.

    Parameters
    ----------
    c, L : ndarray, complex
        Controller response and loop gain C G.
    spec : Spec
    omega_rad_s : ndarray
    tol : ndarray or float
        Relative plant error allowed at each frequency (>= 1: anything, T' = 0 among it).

    Returns
    -------
    dict of str to (plain, tolerant)
        ``margin``: r_m / |L + sigma| and r_m / (|L + sigma| + tol |L|); ``T``: |W_T T| and
        |W_T| |L| / (|L + c0| + rho) with c0 = 1 / (1 - tol^2), rho = tol / (1 - tol^2), the disc
        that 1 / (1 + delta) fills; ``U`` (alpha > 0): alpha |U| and alpha |C| / (|1 + L| + tol |L|).
        Each tolerant value is the exact minimum over the disc of delta (the extremes of these
        moduli lie on its rim, in the direction that moves L away from the bad point).
    """
    tol = np.broadcast_to(np.asarray(tol, dtype=float), np.shape(L))
    # tol >= 1 lets delta = -1 (L' = 0, T' = 0): the data vouch for nothing there.
    t = np.where(tol < 1.0, tol, 0.0)
    centre, radius = 1.0 / (1.0 - t**2), t / (1.0 - t**2)
    wt = np.abs(spec.w_t(omega_rad_s))
    plain = spec_check.activities(spec, omega_rad_s, 1.0, L, c)
    plain.pop("GS", None)  # the true-plant check holds the margin, T and U bounds
    out = {
        "margin": (plain["margin"], spec.r_m / (np.abs(L + spec.sigma) + tol * np.abs(L))),
        "T": (plain["T"], np.where(tol < 1.0, wt * np.abs(L) / (np.abs(L + centre) + radius), 0.0)),
    }
    if spec.alpha > 0:
        out["U"] = (plain["U"], spec.alpha * np.abs(c) / (np.abs(1.0 + L) + tol * np.abs(L)))
    return out


def true_check(controller: Controller, plants: Sequence[Plant], spec: Spec, frf: FRFData, *, noise: float = 0.01) -> TrueCheck:
    """Check a controller on the true plants: stability and the spec.

    Parameters
    ----------
    controller : Controller
        Continuous for :class:`FlexibleJoint` plants, discrete (at the plant's ts) for
        :class:`DiscretePlant` ones.
    plants : sequence of FlexibleJoint or DiscretePlant
        The true model of each configuration of ``frf``, in order.
    spec : Spec
    frf : FRFData
        The data the controller was designed on: its grids set the band and the tolerance.
    noise : float
        The relative noise level of the data (0.01: 1 %).

    Returns
    -------
    TrueCheck

    Notes
    -----
    Stability is exact: the closed-loop poles from python-control (continuous delays as a Pade
    approximant of an order valid wherever |L| >= 1, see ``PADE_ORDERS``; discrete delays exactly as poles at
    z = 0). The spec is checked over each configuration's measured band (the data vouch for
    nothing outside it) on a grid ``POINTS_PER_INTERVAL`` times denser than the data, as the
    statement that it holds for some plant G' = G (1 + delta) with |delta| <= tol(w) near the true
    G (exact worst cases, not linearized):

    - margin circle: r_m / (|L + sigma| + tol |L|) <= 1,
    - |W_T| |L| / (|L + c| + rho) <= 1 with c = 1 / (1 - tol^2), rho = tol / (1 - tol^2) (the disc
      that 1 / (1 + delta) fills),
    - alpha |C| / (|1 + L| + tol |L|) <= 1.

    tol(w) = NOISE_SIGMAS noise + |G(w) / G_data(w) - 1|: the noise (see NOISE_SIGMAS), and the part
    of the true plant that the data cannot show, G_data being its values at the data frequencies
    interpolated in log magnitude and phase, linear in log frequency (zero at the data points, large
    at a resonance peak between them). So at a data frequency the check passes whenever the spec
    holds on the data and the noise there is below NOISE_SIGMAS noise. The controller is known
    everywhere and gets no tolerance: its own peak between data points, or a loop that the data
    interpolated already show slipping through the margin circle between two lines, is a violation.
    """
    if len(plants) != len(frf.configs):
        raise ValueError(f"{len(plants)} plants for {len(frf.configs)} configurations")
    w0 = 2 * np.pi * float(np.sqrt(np.prod(frf.freq_range_hz)))
    margins = []
    unstable: list[str] = []
    violations: list[str] = []
    names = ["margin", "T"] + (["U"] if spec.alpha > 0 else [])
    activity = {k: 0.0 for k in names}
    raw = {k: 0.0 for k in names}
    zeta = np.inf
    for plant, config in zip(plants, frf.configs):
        try:
            margin = closed_loop_margin(controller, plant, w0)
            if not margin < 0:
                unstable.append(f"configuration '{config.name}': closed loop unstable on the true plant (pole margin {margin:.3g})")
        except PadeNotValid:  # only for a delayed FlexibleJoint: the exact Nyquist count decides
            count = nyquist_unstable_count(controller, plant, w0)
            margin = np.inf if count else np.nan
            if count:
                unstable.append(f"configuration '{config.name}': closed loop unstable on the true plant ({count} unstable poles by the Nyquist criterion with the exact delay)")
        margins.append(margin)
        dense = _dense_grid(config.freq_hz, POINTS_PER_INTERVAL)
        w = 2 * np.pi * dense
        c = controller.evaluate(w)
        g = plant.evaluate(w)
        L = c * g
        tol = NOISE_SIGMAS * noise + np.abs(g / _interpolated(config.freq_hz, g[::POINTS_PER_INTERVAL], dense) - 1.0)
        checks = tolerant_activities(c, L, spec, w, tol)
        for name, (plain, tolerant) in checks.items():
            raw[name] = max(raw[name], float(np.max(plain)))
            activity[name] = max(activity[name], float(np.max(tolerant)))
            if np.max(tolerant) > 1.0 + spec_check.SPEC_TOL:
                k = int(np.argmax(tolerant))
                violations.append(
                    f"configuration '{config.name}': {name} at {dense[k]:.4g} Hz is {100 * plain[k]:.1f}% of its bound on the true plant "
                    f"({100 * tolerant[k]:.1f}% with the tolerance {100 * tol[k]:.1f}%)"
                )
        zeta = min(zeta, spec_check.zeta_rad_s(w, 1.0, L))
    worst = float(np.nanmax(margins)) if not np.all(np.isnan(margins)) else np.nan
    return TrueCheck(not unstable, worst, activity, raw, zeta, unstable + violations)

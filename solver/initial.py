"""The initial controller of the synthesis: found automatically, or the user's one checked.

It must stabilize every configuration and meet the margin circle and the T and U bounds at every
data point; the synthesis then only improves on it.
"""

from __future__ import annotations

import numpy as np

from .analysis import estimate_integrators, nyquist_unstable_poles
from .controller import Controller, Structure
from .frf import FRFData
from .loop_data import LoopData
from .specs import Spec

# Lead widths and gain factors around |L(j omega_c)| = 1 tried at each candidate crossover.
_SPREADS = (3.0, 6.0, 12.0, 30.0)
_GAIN_FACTORS = (1.4, 1.0, 0.7, 0.5, 0.35, 0.25)
_NAMES = {"margin": "the margin circle |L + sigma| >= r_m", "T": "|W_T T| <= 1", "U": "|W_U U| <= 1"}


class InitialError(ValueError):
    """No admissible initial controller; the message says which constraint fails where."""


def _candidate(structure: Structure, omega_c: float, gain: float, spread: float) -> Controller:
    """A lead (or PI-lead with the integrator) centred at ``omega_c``, zero and poles ``spread``
    below and above it."""
    wz, wp, wi = omega_c / spread, spread * omega_c, omega_c / (2 * spread)
    num = np.array([gain])
    if structure.integrator:
        zeros = [wi, wz][: min(structure.qn, 2)]
    else:
        zeros = [wz][: min(structure.qn, 1)]
    for w in zeros:
        num = np.polymul(num, [1.0 / w, 1.0])
    den = np.array([1.0])
    for _ in range(min(structure.qd, 2)):
        den = np.polymul(den, [1.0 / wp, 1.0])
    if structure.integrator:
        den = np.polymul(den, [1.0, 0.0])
        num = num * wi  # keeps |C| near `gain` at crossover
    c = Controller(num, den)
    return c if structure.ts_s is None else c.discretize(structure.ts_s)


def _evaluate(loop: LoopData, spec: Spec, xs: np.ndarray, integrators: list[int], unstable: list[int], plant_unstable: int) -> tuple[np.ndarray, np.ndarray, list[tuple[str, int, float]]]:
    """For candidate coefficient vectors xs (n, M): feasible flags, zetas, and each candidate's worst
    violated constraint (name, point, activity)."""
    n, d, gn = loop.n_row @ xs, loop.d_row @ xs, loop.gn_row @ xs
    p = d + gn
    w = loop.omega_rad_s[:, None]
    acts = {
        "margin": spec.r_m * np.abs(d) / np.abs(gn + spec.sigma * d),
        "T": np.abs(spec.w_t(loop.omega_rad_s))[:, None] * np.abs(gn) / np.abs(p),
    }
    if spec.alpha > 0:
        acts["U"] = spec.alpha * loop.gain_scale * np.abs(n) / np.abs(p)
    ok = np.ones(xs.shape[1], dtype=bool)
    worst: list[tuple[str, int, float]] = [("", -1, 0.0)] * xs.shape[1]
    for name, a in acts.items():
        k = np.argmax(a, axis=0)
        peak = a[k, np.arange(a.shape[1])]
        for j in np.flatnonzero(peak > 1.0):
            if peak[j] > worst[j][2]:
                worst[j] = (name, int(k[j]), float(peak[j]))
        ok &= peak <= 1.0
    L = gn / d
    for i in range(len(loop.names)):
        rows = loop.config_index == i
        z = nyquist_unstable_poles(L[rows], plant_unstable + unstable[i], integrators[i])
        ok &= z == 0
        for j in np.flatnonzero(z != 0):
            if worst[j][1] < 0:
                worst[j] = ("unstable", int(np.flatnonzero(rows)[0]), float(z[j]))
    zetas = np.min(w * np.abs(p) / np.abs(d), axis=0)
    return ok, zetas, worst


def _describe(loop: LoopData, worst: tuple[str, int, float]) -> str:
    name, k, value = worst
    cfg = loop.names[loop.config_index[k]]
    if name == "unstable":
        return f"the closed loop of configuration '{cfg}' is unstable ({int(value)} unstable poles by the Nyquist criterion)"
    return f"{_NAMES[name]} fails at {loop.omega_rad_s[k] / 2 / np.pi:.3g} Hz on configuration '{cfg}' ({100 * value:.0f}% of the bound)"


def _plant_counts(frf: FRFData, controller_unstable: int) -> tuple[list[int], list[int]]:
    return [estimate_integrators(c) for c in frf.configs], [controller_unstable] * len(frf.configs)


def check_initial(controller: Controller, frf: FRFData, spec: Spec, structure: Structure, plant_unstable_poles: int = 0) -> None:
    """Raise InitialError unless ``controller`` fits ``structure``, stabilizes every configuration and
    meets the spec at every data point."""
    loop = LoopData.build(frf, structure)
    try:
        x = loop.coefficients(controller)
    except ValueError as exc:
        raise InitialError(f"initial controller: {exc}") from None
    integ, _ = _plant_counts(frf, 0)
    integ = [m + controller.boundary_poles() for m in integ]
    ok, _, worst = _evaluate(loop, spec, x[:, None], integ, [controller.unstable_poles()] * len(frf.configs), plant_unstable_poles)
    if not ok[0]:
        raise InitialError(f"the initial controller is not admissible: {_describe(loop, worst[0])}")


def find_initial(frf: FRFData, spec: Spec, structure: Structure, plant_unstable_poles: int = 0) -> Controller:
    """Search low-gain lead controllers over crossover frequencies and gains; return the admissible
    one (stabilizing, spec met on all data) with the largest zeta.

    Raises
    ------
    InitialError
        With the reason in words when no candidate is admissible.
    """
    loop = LoopData.build(frf, structure)
    f_lo, f_hi = frf.freq_range_hz
    if structure.ts_s is not None:
        f_hi = min(f_hi, 0.5 / structure.ts_s)
    omega_cs = 2 * np.pi * np.geomspace(3 * f_lo, f_hi / 5, 12)
    band = loop.band_rows()
    candidates: list[tuple[Controller, float]] = []
    xs = []
    for omega_c in omega_cs:
        for spread in _SPREADS:
            unit = _candidate(structure, omega_c, 1.0, spread)
            try:
                x_unit = loop.coefficients(unit)
            except ValueError as exc:
                raise InitialError(f"no initial controller of this structure can be built automatically ({exc}); give one") from None
            if structure.ts_s is None and np.any(band @ x_unit < 0):
                continue  # a zero or pole below the data band: the data could not vouch for it
            # Gain that puts |L(j omega_c)| = 1 on the configuration with the largest |G| there.
            g_at = max(np.exp(np.interp(np.log(omega_c), np.log(c.omega_rad_s), np.log(np.abs(c.response)))) for c in frf.configs)
            k0 = 1.0 / (g_at * abs(unit.evaluate(np.array([omega_c]))[0]))
            for f in _GAIN_FACTORS:
                candidates.append((unit, k0 * f))
                x = x_unit.copy()
                x[: structure.qn + 1] *= k0 * f
                xs.append(x)
    if not xs:
        raise InitialError("the data band is too narrow to place an initial lead controller inside it; give an initial controller")
    xs = np.array(xs).T
    integ, unst = _plant_counts(frf, 0)
    integ = [m + candidates[0][0].boundary_poles() for m in integ]
    unst = [candidates[0][0].unstable_poles()] * len(frf.configs)
    ok, zetas, worst = _evaluate(loop, spec, xs, integ, unst, plant_unstable_poles)
    if not np.any(ok):
        # Report the most common failure of the lowest-gain candidates: the reason even caution fails.
        lowest = [worst[j] for j in range(len(_GAIN_FACTORS) - 1, len(candidates), len(_GAIN_FACTORS))]
        reasons = sorted({_describe(loop, w) for w in lowest if w[1] >= 0})
        raise InitialError(
            "no stabilizing controller meeting the spec was found among low-gain lead controllers: "
            + "; ".join(reasons[:3])
            + ". Relax the spec (lower g_m or phi_m, raise M_t or lower alpha) or give an initial controller."
        )
    best = int(np.argmax(np.where(ok, zetas, -np.inf)))
    unit, gain = candidates[best]
    return Controller(unit.num * gain, unit.den, unit.ts_s)

"""Starts of the synthesis: found automatically among lead controllers, or a given one assessed.

A start must stabilize every configuration; one that misses the spec (margin circle, T and U
bounds, roll-off) is brought inside it by the synthesis (gain back-off, then convex restore
steps), which then only improves on it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from .analysis import nyquist_unstable_poles
from .controller import Controller, Structure
from ._loop_data import TOP_LOOP_GAIN, LoopData
from .specs import Spec
from ._threads import single_blas_thread

# Lead widths and gain factors around |L(j omega_c)| = 1 tried at each candidate crossover.
_SPREADS = (3.0, 6.0, 12.0, 30.0)
_GAIN_FACTORS = (1.4, 1.0, 0.7, 0.5, 0.35, 0.25)
# A strong and a weak integral action (PI zero 4 or 25 times below the crossover).
_PI_RATIOS = (4.0, 25.0)
_NAMES = {
    "margin": "the margin circle |L + sigma| >= r_m",
    "T": "|W_T T| <= 1",
    "U": "|W_U U| <= 1",
    "GS": "the dynamic stiffness |K G S| <= 1",
    "rolloff": f"the roll-off |L| <= {TOP_LOOP_GAIN} at the highest measured frequency",
}


class InitialError(ValueError):
    """No stabilizing start: the message says which constraint fails where, and what to relax."""


@dataclass(frozen=True)
class Start:
    """A start of the synthesis: a stabilizing controller and how far it is from the spec.

    Attributes
    ----------
    name : str
        Where it comes from (``automatic``, ``band 2``, ``heuristic``, ``last design``, ...).
    controller : Controller
    activity : float
        Its largest spec activity on the data (left over right side of the margin circle, the T
        and U bounds and the roll-off); <= 1 when it meets the spec.
    note : str
        In words, why it misses the spec (empty when it meets it).
    """

    name: str
    controller: Controller
    activity: float
    note: str = ""

    @property
    def admissible(self) -> bool:
        """True when the start meets the spec on every data point."""
        return self.activity <= 1.0


def _candidate(structure: Structure, omega_c: float, gain: float, spread: float, pi_ratio: float = 4.0) -> Controller:
    """A lead (or PI-lead with the integrator) centred at ``omega_c``, zero and ``qd`` poles
    ``spread`` below and above it; the PI zero ``pi_ratio`` below it."""
    wz, wp, wi = omega_c / spread, spread * omega_c, omega_c / pi_ratio
    num = np.array([gain])
    if structure.integrator:
        zeros = [wi, wz][: min(structure.qn, 2)]
    else:
        zeros = [wz][: min(structure.qn, 1)]
    # np.convolve, not np.polymul (which builds two poly1d per product): the same product of
    # these factors, whose leading coefficients are nonzero, for hundreds of screened candidates
    for w in zeros:
        num = np.convolve(num, [1.0 / w, 1.0])
    den = np.array([1.0])
    for _ in range(structure.qd):  # every free pole at wp: the full degree the synthesis keeps
        den = np.convolve(den, [1.0 / wp, 1.0])
    if structure.integrator:
        den = np.convolve(den, [1.0, 0.0])
        num = num * wi  # keeps |C| near `gain` at crossover
    c = Controller(num, den)
    return c if structure.ts_s is None else c.discretize(structure.ts_s)


def _screen(loop: LoopData, spec: Spec, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[tuple[str, int, float]]]:
    """For candidate coefficient vectors xs (M, n): zetas, the largest spec activity, and each
    candidate's worst violated constraint (name, point, activity)."""
    acts = loop.activities(xs, spec)
    zetas = 1.0 / np.max(acts.pop("S"), axis=1)
    worst: list[tuple[str, int, float]] = [("", -1, 0.0)] * xs.shape[0]
    peak_all = np.zeros(xs.shape[0])
    for name, a in acts.items():
        peak = np.max(a, axis=1)
        for j in np.flatnonzero(peak > 1.0):
            if peak[j] > worst[j][2]:
                worst[j] = (name, int(np.argmax(a[j])), float(peak[j]))
        peak_all = np.maximum(peak_all, peak)
    return zetas, peak_all, worst


# The lead candidates are screened first on every PRESCREEN_STRIDE-th point (and each
# configuration's top one, where the roll-off is held): most miss the spec there already, and only
# the others are screened on every point (on the benchmark's joint 15 or so of 384, in a tenth of
# the time of screening all 384 on every point).
PRESCREEN_STRIDE = 8
# A candidate is dropped by the prescreen only when it misses the spec there by more than this:
# its activities on the thinned points may differ from those on all points in their last bits.
_PRESCREEN_TOL = 1e-9


def _thinned(loop: LoopData, stride: int) -> LoopData:
    """``loop`` on every ``stride``-th point and each configuration's top point."""
    keep = np.zeros(loop.omega_rad_s.size, dtype=bool)
    keep[::stride] = True
    keep[loop.top_index] = True
    return loop.subset(keep)


def _screen_admissible(loop: LoopData, spec: Spec, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[str, int, float]]]:
    """The candidates of xs that may meet the spec (those the prescreen on the thinned points
    keeps), and :func:`_screen` of them on every point: (their indices in xs, zetas, peaks, worst).
    Every candidate that meets the spec on every point is among them, with the very values
    :func:`_screen` of all of xs gives it."""
    _, peak, _ = _screen(_thinned(loop, PRESCREEN_STRIDE), spec, xs)
    kept = np.flatnonzero(peak <= 1.0 + _PRESCREEN_TOL)
    if kept.size == 0:
        return kept, np.zeros(0), np.zeros(0), []
    # two rows at least: numpy multiplies a single row by BLAS's matrix-vector product, whose last
    # bits differ from those of the matrix product of all candidates; rows of a matrix product are
    # those of the whole one
    rows = kept if kept.size > 1 else np.r_[kept, kept]
    zetas, peak, worst = _screen(loop, spec, xs[rows])
    return kept, zetas[:kept.size], peak[:kept.size], worst[:kept.size]


def unstable_config(loop: LoopData, xs: np.ndarray, integrators: list[int], unstable: int, plant_unstable: int) -> np.ndarray:
    """Per candidate the first configuration whose closed loop the Nyquist test rejects (-1: none)."""
    loops = loop.nyquist_loops(xs)
    m = xs.shape[0]
    # the configurations with as many points counted in one call (their loops side by side, each
    # candidate's column as contiguous as in its own configuration's array: the same sums)
    z = [None] * len(loops)
    for size in dict.fromkeys(L.shape[0] for L in loops):
        same = [i for i, L in enumerate(loops) if L.shape[0] == size]
        if len(same) == 1:
            z[same[0]] = np.atleast_1d(nyquist_unstable_poles(loops[same[0]], plant_unstable + unstable, integrators[same[0]]))
            continue
        together = np.concatenate([loops[i].T for i in same], axis=0).T
        counts = nyquist_unstable_poles(together, plant_unstable + unstable, np.repeat([integrators[i] for i in same], m))
        for k, i in enumerate(same):
            z[i] = counts[k * m:(k + 1) * m]
    first = np.full(m, -1)
    for i, zi in enumerate(z):
        first[(first < 0) & (zi != 0)] = i
    return first


def _describe(loop: LoopData, worst: tuple[str, int, float]) -> str:
    name, k, value = worst
    cfg = loop.names[loop.config_index[k]]
    return f"{_NAMES[name]} fails at {loop.omega_rad_s[k] / 2 / np.pi:.3g} Hz on configuration '{cfg}' ({100 * value:.0f}% of the bound)"


def _describe_unstable(loop: LoopData, config: int) -> str:
    return f"the closed loop of configuration '{loop.names[config]}' is unstable by the Nyquist criterion on the data"


def assess(loop: LoopData, spec: Spec, controller: Controller, name: str = "given", plant_unstable_poles: int = 0) -> Start:
    """The start that ``controller`` makes: how far it is from the spec.

    Raises
    ------
    InitialError
        When it does not fit the structure or does not stabilize every configuration.
    """
    try:
        x = loop.coefficients(controller)
    except ValueError as exc:
        raise InitialError(f"{name} controller: {exc}") from None
    integ = [m + controller.boundary_poles() for m in loop.integrators]
    _, peak, worst = _screen(loop, spec, x[None, :])
    bad = unstable_config(loop, x[None, :], integ, controller.unstable_poles(), plant_unstable_poles)[0]
    if bad >= 0:
        raise InitialError(f"the {name} controller is not admissible: {_describe_unstable(loop, bad)}")
    note = f"the {name} controller misses the spec: {_describe(loop, worst[0])}" if peak[0] > 1.0 else ""
    return Start(name, controller, float(peak[0]), note)


# The gain back-off: factors in 3 % steps, 1 first, down to about 10 % (a Tustin-discretized
# design that warping near the Nyquist frequency broke, a start just outside a tightened spec,
# loops that are unstable together).
BACKOFF_STEP = 0.97
BACKOFF_FACTORS = BACKOFF_STEP ** np.arange(76)
# Gain factors screened at a time by back_off_gain.
_BACKOFF_CHUNK = 4


def back_off(accepts: Callable[[np.ndarray], np.ndarray], batch: int = 1) -> float | None:
    """The first factor of :data:`BACKOFF_FACTORS` (in their order) that ``accepts`` takes.

    Parameters
    ----------
    accepts : callable
        Given up to ``batch`` consecutive factors (an array), a boolean array of the same length:
        True where the gain scaled by that factor is acceptable.
    batch : int
        How many factors ``accepts`` weighs first (a vectorized test weighs several at a time);
        each later call weighs twice as many as the one before. After a slider step the first
        one or two factors usually do; when none does (a start just outside a tightened M_t),
        the 76 factors are weighed in 5 calls instead of 19 of 4.

    Returns
    -------
    float or None
        The first acceptable factor; None when none is.
    """
    first = 0
    while first < BACKOFF_FACTORS.size:
        factors = BACKOFF_FACTORS[first:first + batch]
        ok = np.flatnonzero(np.asarray(accepts(factors), dtype=bool))
        if ok.size:
            return float(factors[ok[0]])
        first += batch
        batch = 2 * batch if batch > 1 else 1
    return None


def back_off_gain(loop: LoopData, spec: Spec, controller: Controller, plant_unstable_poles: int = 0) -> tuple[Controller, float] | None:
    """The controller with its gain lowered by :func:`back_off` until it stabilizes every
    configuration and meets the spec on every data point, and that factor; None if no factor does."""
    x = loop.coefficients(controller)
    integ = [m + controller.boundary_poles() for m in loop.integrators]

    def accepts(factors: np.ndarray) -> np.ndarray:
        xs = np.tile(x, (factors.size, 1))
        xs[:, : loop.structure.qn + 1] *= factors[:, None]
        ok = _screen(loop, spec, xs)[1] <= 1.0
        # the Nyquist test costs most: only on those that meet the spec (none, often: a start just
        # outside a tightened M_t, which no lower gain brings inside)
        if ok.any():
            ok[ok] = unstable_config(loop, xs[ok], integ, controller.unstable_poles(), plant_unstable_poles) < 0
        return ok

    # a few factors at a time: after a slider step the first one or two meet the spec, and
    # screening all of them (the Nyquist test on each) costs more than the rest of a descent
    f = back_off(accepts, _BACKOFF_CHUNK)
    return None if f is None else (controller.scaled(f), f)


@single_blas_thread
def find_starts(loop: LoopData, spec: Spec, plant_unstable_poles: int = 0, max_pole_rad_s: float | None = None, bands: int = 3) -> list[Start]:
    """Search lead controllers over crossover frequencies and gains for starts.

    The first start, ``automatic``, is the admissible candidate (stabilizing, spec met on all
    data) with the largest zeta; then, for a multi-start, up to ``bands`` more, the best admissible
    candidate with its crossover in each of ``bands`` equal parts of the band (``band 1`` lowest).
    When no candidate meets the spec, the one start is the stabilizing candidate closest to it
    (``Start.activity`` > 1, ``Start.note`` says what fails).

    Raises
    ------
    InitialError
        With the reason in words when no candidate stabilizes every configuration.
    """
    omega_cs = _crossovers(loop, spec)
    candidates, xs = _lead_candidates(loop, omega_cs, max_pole_rad_s)
    integ = [m + candidates[0][0].boundary_poles() for m in loop.integrators]
    unstable = candidates[0][0].unstable_poles()
    kept, kept_zetas, kept_peak, kept_worst = _screen_admissible(loop, spec, xs)
    admissible = kept[kept_peak <= 1.0]
    if admissible.size:
        stable = admissible[unstable_config(loop, xs[admissible], integ, unstable, plant_unstable_poles) < 0]
        if stable.size:
            # the screen's figures of every candidate, known for those the prescreen kept (the
            # starts are made of these alone)
            zetas, peak = np.full(xs.shape[0], np.nan), np.full(xs.shape[0], np.inf)
            zetas[kept], peak[kept] = kept_zetas, kept_peak
            worst: list[tuple[str, int, float]] = [("", -1, 0.0)] * xs.shape[0]
            for j, w in zip(kept, kept_worst):
                worst[j] = w
            best = int(stable[np.argmax(zetas[stable])])
            starts = [_made(loop, candidates, peak, worst, best, "automatic")]
            band_of = np.array([c[2] for c in candidates])[stable] * bands // omega_cs.size
            for band in range(bands):
                pick = stable[band_of == band]
                pick = pick[pick != best]
                if pick.size:
                    starts.append(_made(loop, candidates, peak, worst, int(pick[np.argmax(zetas[pick])]), f"band {band + 1}"))
            return starts
    if spec.stiffness > 0:
        # none meets a stiffness bound: the best leads without it, which the synthesis brings to
        # the bound by continuation (fjrtune.solver.synthesis._raise_stiffness) instead of the
        # closest, which misses the other bounds by as much
        free = replace(spec, stiffness=0.0)
        try:
            starts = find_starts(loop, free, plant_unstable_poles, max_pole_rad_s, bands)
        except InitialError:
            starts = []
        if starts and starts[0].activity <= 1.0:
            note = f"no lead controller meets the stiffness bound K = {spec.stiffness:.4g}; the best without it"
            return [replace(assess(loop, spec, s.controller, s.name, plant_unstable_poles), note=note) for s in starts]
    # the closest candidate: every candidate's figures on every point
    _, peak, worst = _screen(loop, spec, xs)
    return [_closest(loop, candidates, xs, peak, worst, integ, unstable, plant_unstable_poles)]


def _crossovers(loop: LoopData, spec: Spec) -> np.ndarray:
    """The candidate crossover frequencies (rad/s) in the data's band (below the Nyquist
    frequency of a discrete structure). Raises :class:`InitialError` when |W_T T| <= 1 cannot hold
    at the low end."""
    f_lo, f_hi = float(loop.measured_min_rad_s / (2 * np.pi)), float(loop.omega_rad_s.max() / (2 * np.pi))
    # Below the bandwidth T -> 1 (the plant's rigid-body mode integrates): |W_T| must allow it.
    wt_low = float(np.abs(spec.w_t(np.array([2 * np.pi * f_lo])))[0])
    if wt_low > 1.0:
        raise InitialError(
            f"|W_T T| <= 1 cannot hold at low frequencies, where |T| -> 1: |W_T| = {wt_low:.3g} at {f_lo:.3g} Hz "
            f"(M_t = {spec.mt} must be >= 1, tau small enough)"
        )
    if loop.structure.ts_s is not None:
        f_hi = min(f_hi, 0.5 / loop.structure.ts_s)
    return 2 * np.pi * np.geomspace(3 * f_lo, f_hi / 5, 12)


def _lead_candidates(loop: LoopData, omega_cs: np.ndarray, max_pole_rad_s: float | None) -> tuple[list[tuple[Controller, float, int]], np.ndarray]:
    """The lead candidates around each crossover: (unit controller, gain, crossover index) and
    their coefficient vectors (one row each, read-only). Raises :class:`InitialError` when none can
    be built. Made once per loop, crossovers and pole bound (they depend on nothing else, and a
    multi-start's lines, kept from search to search of the same data, are screened again for every
    spec)."""
    key = ("lead candidates", omega_cs.tobytes(), max_pole_rad_s)
    made = loop._spec_cache.get(key)  # read once: the cache may be cleared meanwhile (kept_loops)
    if made is None:
        made = _make_lead_candidates(loop, omega_cs, max_pole_rad_s)
        made[1].setflags(write=False)
        loop._spec_cache[key] = made
    return made


def _make_lead_candidates(loop: LoopData, omega_cs: np.ndarray, max_pole_rad_s: float | None) -> tuple[list[tuple[Controller, float, int]], np.ndarray]:
    """:func:`_lead_candidates`, made."""
    structure = loop.structure
    # the candidates' zeros in the measured band (the synthesis may move them below it, where the
    # spec is held on the asymptote): below it, every spread's lead would be screened again for
    # starts that descend to the same designs
    roots = loop.root_rows(max_pole_rad_s=max_pole_rad_s, floor_rad_s=max(loop.zero_floor_rad_s, loop.measured_min_rad_s))
    zero_disc = loop.zero_disc()
    candidates: list[tuple[Controller, float, int]] = []  # (unit controller, gain, crossover index)
    xs = []
    shapes = [(sp, r) for sp in _SPREADS for r in (_PI_RATIOS if structure.integrator else (4.0,))]
    configs = [np.flatnonzero(loop.config_index == i) for i in range(len(loop.names))]
    for ic, omega_c in enumerate(omega_cs):
        # |G| at omega_c per configuration (log-interpolated, G unscaled)
        g_at = [np.exp(np.interp(np.log(omega_c), np.log(loop.omega_rad_s[k]), np.log(np.abs(loop.gn_row[k, 0] / loop.n_row[k, 0])))) / loop.gain_scale for k in configs]
        for spread, pi_ratio in shapes:
            unit = _candidate(structure, omega_c, 1.0, spread, pi_ratio)
            try:
                x_unit = loop.coefficients(unit)
            except ValueError as exc:
                raise InitialError(f"no initial controller of this structure can be built automatically ({exc}); give one") from None
            if np.any(roots @ x_unit < 0):
                continue  # a zero or pole where the data cannot vouch for it
            if zero_disc is not None and np.any(np.abs(np.roots(unit.num) - zero_disc[0]) < zero_disc[1]):
                continue  # a discrete zero below the lowest line (see LoopData.zero_disc)
            # Gains that put |L(j omega_c)| = 1 on the configuration with the largest |G| there, or
            # on the one with the smallest: the crossover of the others moves with the inertia.
            c_at = abs(unit.evaluate(np.array([omega_c]))[0])
            for k0 in {1.0 / (max(g_at) * c_at), 1.0 / (min(g_at) * c_at)}:
                for f in _GAIN_FACTORS:
                    candidates.append((unit, k0 * f, ic))
                    x = x_unit.copy()
                    x[: structure.qn + 1] *= k0 * f
                    xs.append(x)
    if not xs:
        raise InitialError("the data band is too narrow to place an initial lead controller inside it; give an initial controller")
    return candidates, np.array(xs)


def _made(loop: LoopData, candidates: list, peak: np.ndarray, worst: list, j: int, name: str) -> Start:
    """Candidate ``j`` as a start called ``name``."""
    unit, gain, _ = candidates[j]
    note = "" if peak[j] <= 1.0 else f"no lead controller meets the spec; the closest misses it: {_describe(loop, worst[j])}"
    return Start(name, Controller(unit.num * gain, unit.den, unit.ts_s), float(peak[j]), note)


def _closest(loop: LoopData, candidates: list, xs: np.ndarray, peak: np.ndarray, worst: list, integ: list[int], unstable: int,
             plant_unstable_poles: int) -> Start:
    """None meets the spec: the closest stabilizing candidate, handed to the synthesis, which can
    restore feasibility from it; its note reports the failures of those that came closest.
    Raises :class:`InitialError` when none stabilizes every configuration."""
    order = np.argsort(peak, kind="stable")
    reasons = list(dict.fromkeys(_describe(loop, worst[j]) for j in order[:3] if worst[j][1] >= 0))
    message = (
        "no stabilizing controller meeting the spec was found among low-gain lead controllers: "
        + "; ".join(reasons)
        + ". Relax the spec (lower g_m or phi_m, raise M_t or lower alpha) or give an initial controller."
    )
    for start in range(0, order.size, 32):  # the Nyquist test costs most: closest candidates first
        chunk = order[start:start + 32]
        stable = chunk[unstable_config(loop, xs[chunk], integ, unstable, plant_unstable_poles) < 0]
        if stable.size:
            return Start("automatic", _made(loop, candidates, peak, worst, int(stable[0]), "automatic").controller, float(peak[stable[0]]), message)
    raise InitialError(message.replace("low-gain lead controllers: ", "low-gain lead controllers (none stabilizes every configuration): "))


def find_initial(loop: LoopData, spec: Spec, plant_unstable_poles: int = 0, max_pole_rad_s: float | None = None) -> Start:
    """The automatic start of :func:`find_starts` (raises :class:`InitialError` likewise)."""
    return find_starts(loop, spec, plant_unstable_poles, max_pole_rad_s, bands=0)[0]

"""Gain-scheduled synthesis on theta: each configuration gets the bandwidth it allows.

The controller's coefficients are polynomial in the normalized scheduling value
x = (theta - center) / scale (:class:`~fjrtune.solver.scheduled.ScheduledController`): at
configuration i the coefficient vector is x_i = sum_k x_i^k c_k, linear in the stacked c, so every
row of the fixed synthesis (fjrtune.solver.synthesis: the cones, the stability and root rows, the
exact checks) applies to c through the lift x_i = E_i c, per configuration with its own frozen
controller (:class:`_ScheduledLoop`).

Objective (docs/method.md, "Gain scheduling"): each configuration's own crossover zeta_i, and the
design maximizes t = min_i zeta_i / r_i, r_i what configuration i reaches designed alone, with
zeta_i >= its zeta under the fixed design on every configuration. The S cone of configuration i
holds max(t_c r_i, f_i) with f_i that floor, and the Dinkelbach step raises t uniformly on the
configurations above their floors. The fixed design (x^0 terms only) is the start.

Between the measured configurations: the spec and the stability conditions are also held on frozen
loops between neighbouring configurations, where zeta is not asked (:func:`between_points`). In an
interval whose ends are at least fjrtune.solver._theta_interp.RESOLUTION (5 %) apart in theta, on
FRFs interpolated in theta (exact for a joint whose theta is one body's inertia), at
:data:`BETWEEN_CONFIGS` values; in a closer one, where theta does not tell its ends apart and no
FRF is interpolated, each end's controller on the other end's data. The result is then verified
at :data:`VERIFY_CONFIGS` values per interval (in a close one on both ends' data; the frozen
loop's Nyquist test and the spec), and loops that fail join the design's and it descends again.
``theta_range`` is the verified range.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from . import _spec_check as spec_check
from . import _theta_interp as theta_interp
from ._between import BETWEEN_LOG_SPACING
from ._loop_data import LOW_EXTENSION_POINTS, LoopData
from .analysis import ConfigAnalysis, analyze_config, nyquist_unstable_poles
from .cancel import CancelToken
from .controller import Controller, Structure
from .frf import FRFConfig, FRFData
from .initial import unstable_config
from .result import Status, SynthesisResult
from .scheduled import SCHEDULE_DEGREES, ScheduledController
from .specs import Spec
from . import synthesis as fixed_synthesis
from ._threads import single_blas_thread

# Interpolated theta values per interval between neighbouring configurations held in the design,
# and checked afterwards (geometric in theta: the modes move with sqrt(theta)).
BETWEEN_CONFIGS = 2
VERIFY_CONFIGS = 8
# Rounds of "verify, add the values that fail, descend again".
VERIFY_ROUNDS = 3
# Neighbouring configurations whose theta values are closer than this ratio: "almost the same theta"
# in the diagnosis of an interpolation that fails between them.
NEAR_THETA = 1.1
# The verification's spec tolerance (its stability test has none): the FRFs it checks are
# interpolated from noisy data, and a bound held at the design's theta values binds there and
# rises a little between them, as between two data lines (3 % on a family with 1 % noise).
VERIFY_TOL = 0.03


@dataclass(frozen=True)
class _ScheduledLoop(LoopData):
    """:class:`LoopData` in the stacked coefficients c = [c_0; ...; c_d] of a scheduled controller.

    The data rows are lifted (row @ E_i, E_i = [x_i^0 I, ..., x_i^d I]); what depends on the
    controller itself (its roots, its stability region, the exact checks) is asked of ``base``
    at each configuration's frozen coefficients x_i = E_i c and lifted back."""

    base: LoopData | None = None
    powers: np.ndarray | None = None  # (configurations, d + 1): x_i^k

    @classmethod
    def lift(cls, base: LoopData, powers: np.ndarray) -> "_ScheduledLoop":
        """The lifted loop of ``base`` (one row of ``powers`` per configuration)."""
        def up(rows: np.ndarray, config: np.ndarray) -> np.ndarray:
            return (powers[config][:, :, None] * rows[:, None, :]).reshape(rows.shape[0], -1)

        n_cfg = len(base.names)
        low_cfg = np.repeat(np.arange(n_cfg), LOW_EXTENSION_POINTS)
        dc_cfg = np.arange(n_cfg)
        fields = {f: getattr(base, f) for f in base.__dataclass_fields__ if base.__dataclass_fields__[f].init}
        fields.update(n_row=up(base.n_row, base.config_index), d_row=up(base.d_row, base.config_index),
                      gn_row=up(base.gn_row, base.config_index), low_n_row=up(base.low_n_row, low_cfg),
                      low_d_row=up(base.low_d_row, low_cfg), dc_n_row=up(base.dc_n_row, dc_cfg), dc_d_row=up(base.dc_d_row, dc_cfg))
        return cls(**fields, base=base, powers=np.asarray(powers, dtype=float))

    # --- the frozen controllers ------------------------------------------------------------

    def frozen(self, c: np.ndarray) -> np.ndarray:
        """(configurations, n): each configuration's coefficient vector x_i."""
        n = self.base.n_params
        return self.powers @ np.asarray(c).reshape(-1, n)

    def _up(self, rows: np.ndarray, i: int) -> np.ndarray:
        return (self.powers[i][:, None] * rows[:, None, :]).reshape(rows.shape[0], -1) if rows.size else np.zeros((0, self.n_params))

    @cached_property
    def _split_rows(self) -> tuple[np.ndarray, ...]:
        """The N, D and G N rows' real and imaginary parts, transposed (n, K) and contiguous:
        two real products per row set instead of one complex one with x cast to complex (the
        lifted rows are many: every configuration, those between them too)."""
        return tuple(np.ascontiguousarray(part(r).T) for r in (self.n_row, self.d_row, self.gn_row) for part in (np.real, np.imag))

    def values(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nr, ni, dr, di, gr, gi = self._split_rows
        x = np.asarray(x, dtype=float)
        return x @ nr + 1j * (x @ ni), x @ dr + 1j * (x @ di), x @ gr + 1j * (x @ gi)

    def controller(self, c: np.ndarray) -> Controller:
        """The controller at x = 0 (theta = center): the c_0 terms (the iteration's records)."""
        return self.base.controller(np.asarray(c)[: self.base.n_params])

    @cached_property
    def solver_basis(self) -> np.ndarray | None:
        m = self.base.solver_basis
        return None if m is None else np.kron(np.eye(self.powers.shape[1]), m)

    def root_rows(self, x_start=None, max_pole_rad_s=None, floor_rad_s=None) -> np.ndarray:
        xs = self.frozen(x_start) if x_start is not None else [None] * len(self.names)
        return np.vstack([self._up(self.base.root_rows(x, max_pole_rad_s, floor_rad_s), i) for i, x in enumerate(xs)])

    def positivity_rows(self) -> np.ndarray:
        """Rows x_i >= 0 (every coefficient of every configuration's frozen controller)."""
        n = self.base.n_params
        return np.vstack([self._up(np.eye(n), i) for i in range(len(self.names))])

    def pole_disc(self, c):
        return tuple(self.base.pole_disc(x) for x in self.frozen(c))

    def pole_angle(self, c):
        return tuple(self.base.pole_angle(x) for x in self.frozen(c))

    def _regions(self, disc, angle) -> list[tuple]:
        n_cfg = len(self.names)
        discs = disc if isinstance(disc[0], tuple) else (disc,) * n_cfg
        angles = angle if isinstance(angle, tuple) else (angle,) * n_cfg
        return list(zip(discs, angles))

    def stability_rows(self, x_c, disc=(0.0, 1.0), angle=0.5 * np.pi):
        rows_d = []
        for i, (x_i, (d_i, a_i)) in enumerate(zip(self.frozen(x_c), self._regions(disc, angle))):
            if not np.any(x_i):
                # no controller there (c = ones asks for the rows' layout only, and its frozen
                # vector vanishes at x = -1): rows of the same layout
                x_i = np.ones_like(x_i)
            rows_d.append(self._up(self.base.free_denominator_rows(x_i, d_i, a_i), i))
        return self.with_extension_rows(np.vstack(rows_d), x_c)

    def escape_points(self, x, disc=(0.0, 1.0), angle=0.5 * np.pi) -> np.ndarray:
        # no rows at escaped roots (they would be per configuration): such a step is shortened
        return np.zeros(0, dtype=complex)

    def denominator_stays_stable(self, x_c, x, disc=(0.0, 1.0), angle=0.5 * np.pi) -> bool:
        return all(self.base.denominator_stays_stable(a, b, d, g)
                   for a, b, (d, g) in zip(self.frozen(x_c), self.frozen(x), self._regions(disc, angle)))


@dataclass
class ScheduledResult:
    """Outcome of :func:`synthesize_scheduled`.

    Attributes
    ----------
    controller : ScheduledController or None
    feasible : bool
    status : Status
    diagnosis : str or None
    zetas : list of float
        Each measured configuration's zeta under its frozen controller (data lines).
    fixed_zetas : list of float
        The same under the fixed design (the start).
    alone_zetas : list of float
        What each configuration reaches designed alone (the objective's references).
    ratio : float
        min_i zeta_i / alone_i.
    analysis : list of ConfigAnalysis
        Each configuration with its own frozen controller.
    fixed : SynthesisResult
        The fixed design.
    verified_thetas : ndarray
        The theta values between configurations the result was verified on.
    warnings : list of str
    seconds : float
    """

    controller: ScheduledController | None
    feasible: bool
    status: Status
    diagnosis: str | None
    zetas: list[float]
    fixed_zetas: list[float]
    alone_zetas: list[float]
    ratio: float
    analysis: list[ConfigAnalysis]
    fixed: SynthesisResult
    verified_thetas: np.ndarray = field(default_factory=lambda: np.zeros(0))
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def gain(self) -> float:
        """Geometric mean of zeta_i over the fixed design's zeta_i."""
        return float(np.exp(np.mean(np.log(np.array(self.zetas) / np.array(self.fixed_zetas)))))


def scheduling_values(frf: FRFData) -> np.ndarray:
    """Each configuration's theta, checked: present and varying.

    Raises
    ------
    ValueError
        When a configuration has no theta, or all have the same one.
    """
    missing = [c.name for c in frf.configs if c.theta is None]
    if missing:
        raise ValueError(f"configuration(s) {', '.join(repr(m) for m in missing[:5])} have no theta: a scheduled design needs each "
                         "configuration's scheduling value (the FRF CSV's theta column, e.g. the link's reflected inertia)")
    th = np.array([c.theta for c in frf.configs], dtype=float)
    if np.unique(th).size < 2:
        raise ValueError(f"every configuration has theta = {th[0]:g}: a scheduled design needs a theta that varies between configurations")
    if np.unique(th).size < th.size:
        raise ValueError("two configurations have the same theta: a scheduled controller is one controller per theta; "
                         "merge them or give each its own theta")
    return th


def between_thetas(thetas: np.ndarray, per_interval: int) -> np.ndarray:
    """``per_interval`` values inside each interval between neighbouring sorted ``thetas``,
    geometric when all are positive, else evenly spaced."""
    th = np.sort(np.asarray(thetas, dtype=float))
    u = np.arange(1, per_interval + 1) / (per_interval + 1)
    if th[0] > 0:
        out = np.exp(np.log(th[:-1])[:, None] * (1 - u) + np.log(th[1:])[:, None] * u)
    else:
        out = th[:-1, None] * (1 - u) + th[1:, None] * u
    return out.ravel()


@dataclass(frozen=True)
class _Points:
    """Frozen loops between the measured configurations: the controller at ``thetas[k]`` closed on
    the FRF interpolated there (``sources[k] < 0``) or on measured configuration ``sources[k]``'s
    own data."""

    thetas: np.ndarray
    sources: np.ndarray

    def __add__(self, other: "_Points") -> "_Points":
        pairs = np.unique(np.column_stack([np.r_[self.thetas, other.thetas], np.r_[self.sources, other.sources]]), axis=0)
        return _Points(pairs[:, 0], pairs[:, 1].astype(int))

    def __len__(self) -> int:
        return self.thetas.size

    def pick(self, keep: np.ndarray) -> "_Points":
        return _Points(self.thetas[keep], self.sources[keep])


def between_points(thetas: np.ndarray, per_interval: int, ends: bool = False) -> _Points:
    """The frozen loops that stand for theta between the measured configurations (in ``thetas``'
    order of the data).

    A wide interval (its ends at least :data:`fjrtune.solver._theta_interp.RESOLUTION` apart in
    theta) gets ``per_interval`` values inside it, on FRFs interpolated there. In a close one
    theta does not tell its ends apart, so the plant at a theta inside it may be either end's: the
    controller there is closed on both ends' own data, at the ``per_interval`` values inside it,
    or with ``ends`` at the two ends themselves crossed (each end's controller on the other's
    data), the frozen controllers farthest from each end's own.
    """
    th = np.asarray(thetas, dtype=float)
    order = np.argsort(th)
    wide = theta_interp.interval_kinds(th)
    values = between_thetas(th, per_interval).reshape(th.size - 1, per_interval)
    pts_t, pts_s = [], []
    for k, (lo, hi) in enumerate(zip(order[:-1], order[1:])):
        if wide[k]:
            pts_t.append(values[k])
            pts_s.append(np.full(per_interval, -1))
        elif ends:
            pts_t.append(np.array([th[lo], th[hi]]))
            pts_s.append(np.array([hi, lo]))
        else:
            pts_t.append(np.r_[values[k], values[k]])
            pts_s.append(np.r_[np.full(per_interval, lo), np.full(per_interval, hi)])
    if not pts_t:
        return _Points(np.zeros(0), np.zeros(0, dtype=int))
    return _Points(np.concatenate(pts_t), np.concatenate(pts_s).astype(int))


def _with_between(frf: FRFData, points: _Points) -> tuple[FRFData, int]:
    """``frf`` with the frozen loops of ``points`` appended as configurations (on the common lines:
    each with its theta, the controller's, and its data, interpolated or a measured one's), and
    how many it had."""
    freq = theta_interp.common_lines_hz(frf)
    interpolated = points.sources < 0
    g = np.empty((freq.size, len(points)), dtype=complex)
    if np.any(interpolated):
        g[:, interpolated] = theta_interp.interpolate(frf, points.thetas[interpolated], freq)
    for k in np.flatnonzero(~interpolated):
        g[:, k] = theta_interp._on_lines(frf.configs[points.sources[k]], freq)
    extra = tuple(FRFConfig(f"theta={t:.6g}" if src < 0 else f"{frf.configs[src].name}'s data at theta={t:.6g}", freq, g[:, j], float(t))
                  for j, (t, src) in enumerate(zip(points.thetas, points.sources)))
    return FRFData(tuple(frf.configs) + extra, dict(frf.metadata), frf.source), len(frf.configs)


def normalization(thetas: np.ndarray) -> tuple[float, float]:
    """(center, scale) mapping the measured theta range onto x in [-1, 1]."""
    lo, hi = float(np.min(thetas)), float(np.max(thetas))
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def _raw_terms(structure: Structure, loop: LoopData, c: np.ndarray, degree: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each x^k term's (num, den) polynomials (highest power first) of stacked c, linear in c (no
    normalization: that would not be polynomial in x)."""
    qn1 = structure.qn + 1
    n = loop.n_params
    nums, dens = [], []
    for k in range(degree + 1):
        ck = c[k * n:(k + 1) * n]
        h, t = ck[:qn1], ck[qn1:]
        if structure.ts_s is None:
            num = (loop.gain_scale * h / loop.omega_scale ** np.arange(structure.qn + 1))[::-1]
            den = (t / loop.omega_scale ** np.arange(structure.qd + 1))[::-1]
            if structure.integrator:
                den = np.append(den, 0.0) / loop.omega_scale
        else:
            num, den = loop.gain_scale * h[::-1], t[::-1]
            if structure.integrator:
                den = np.polymul(den, [1.0, -1.0])
        nums.append(np.asarray(num, dtype=float))
        dens.append(np.asarray(den, dtype=float))
    lead = dens[0][0] if dens[0][0] != 0 else 1.0
    return [x / lead for x in nums], [x / lead for x in dens]


def _unreliable(names: list[str], thetas: np.ndarray, i: int, n_real: int) -> str:
    """Why no schedule starts from a fixed design that fails on the FRF interpolated at
    configuration ``i`` (it stabilizes the measured ones)."""
    t = thetas[i]
    measured = np.asarray(thetas[:n_real])
    lo = np.flatnonzero(measured < t)
    hi = np.flatnonzero(measured > t)
    a = lo[np.argmax(measured[lo])] if lo.size else None
    b = hi[np.argmin(measured[hi])] if hi.size else None
    ratio = measured[b] / measured[a] if a is not None and b is not None and measured[a] > 0 else None
    between = f" between '{names[a]}' and '{names[b]}' ({ratio:.4g}x apart)" if ratio is not None else ""
    head = (f"the fixed design fails the Nyquist test on the FRF interpolated at theta = {t:.4g}{between}, although it "
            "stabilizes the measured configurations: ")
    if ratio is not None and ratio < NEAR_THETA:
        # two poses of almost the same theta whose FRFs differ: no interpolation in theta fits them
        return head + ("their theta values are almost equal, so what differs between their FRFs is something theta does not "
                       "describe (on an arm, the other joints' angles), which a schedule on theta cannot follow; keep this "
                       "joint's fixed design, or schedule on data whose configurations differ in theta alone")
    return head + ("across a wide step in theta the interpolated FRF is unreliable near the modes that move (the data's noise "
                   "moves them); measure a configuration between them")


def _worst_activity(loop: LoopData, spec: Spec, c: np.ndarray) -> np.ndarray:
    """Per configuration the largest spec activity (S excepted) of c's frozen controller."""
    act = loop.activities(c, spec)
    act.pop("S")
    worst = np.zeros(len(loop.names))
    for a in act.values():
        np.maximum.at(worst, loop.config_index, a)
    return worst


def _check(loop: _ScheduledLoop, spec: Spec, c: np.ndarray, integrators: list[int], unstable: int, pup: int,
           spec_tol: float | None = None, allowed: np.ndarray | float = 1.0) -> np.ndarray:
    """Per configuration of ``loop``, whether c's frozen controller misses the spec (S excepted) by
    more than :data:`VERIFY_TOL` (or more than ``allowed``, per configuration: the fixed design's own
    level there) or fails the Nyquist test there."""
    worst = _worst_activity(loop, spec, c)
    bad = worst > np.maximum(1 + (VERIFY_TOL if spec_tol is None else spec_tol), allowed)
    for i, L in enumerate(loop.nyquist_loops(c)):
        bad[i] |= int(np.atleast_1d(nyquist_unstable_poles(L, pup + unstable, integrators[i]))[0]) != 0
    return bad


# one BLAS thread, as the fixed synthesis (fjrtune.solver._threads): the lifted rows are large
# enough for BLAS to split them across threads, which on a busy machine wait on each other
# (a 6-configuration design: 4.4-4.8 s of CPU with the default threads, 2.5 s with one)
@single_blas_thread
def synthesize_scheduled(
    frf: FRFData,
    spec: Spec,
    structure: Structure = Structure(),
    degree: int = 1,
    *,
    fixed: SynthesisResult | None = None,
    plant_unstable_poles: int = 0,
    max_iterations: int = 60,
    rel_tol: float = 1e-3,
    points_per_config: int = 12,
    step_cap: float = 0.5,
    max_pole_rad_s: float | None = None,
    between: float = BETWEEN_LOG_SPACING,
    cancel: CancelToken | None = None,
    parallel: bool = True,
) -> ScheduledResult:
    """Design a controller whose coefficients are polynomial of ``degree`` in theta.

    Parameters
    ----------
    frf : FRFData
        At least degree + 1 configurations, each with its ``theta`` (distinct), on common lines.
    spec, structure
        As for :func:`fjrtune.solver.synthesis.synthesize`; the spec holds on every configuration
        and between them.
    degree : {1, 2}
        1: affine in theta, 2: quadratic.
    fixed : SynthesisResult, optional
        The fixed design to start from (a multi-start search on ``frf`` if not given).
    parallel : bool
        Passed to the fixed design's search.

    Returns
    -------
    ScheduledResult

    Raises
    ------
    ValueError
        For data a schedule cannot be designed on (no varying theta, too few configurations,
        configurations on different lines).
    """
    from .multistart import search

    t0 = time.perf_counter()
    if degree not in SCHEDULE_DEGREES:
        raise ValueError(f"schedule degree {degree} is not supported; choose {' or '.join(map(str, SCHEDULE_DEGREES))} (1 affine, 2 quadratic)")
    thetas = scheduling_values(frf)
    if thetas.size < degree + 1:
        raise ValueError(f"a schedule of degree {degree} needs at least {degree + 1} configurations with their theta; the data have {thetas.size}")
    theta_interp.common_lines_hz(frf)  # raises for configurations on different lines
    kwargs = dict(plant_unstable_poles=plant_unstable_poles, max_pole_rad_s=max_pole_rad_s)
    if fixed is None:
        fixed = search(frf, spec, structure, parallel=parallel, cancel=cancel, **kwargs)
    n_real = thetas.size
    if not fixed.feasible or fixed.controller is None:
        return ScheduledResult(None, False, fixed.status, f"the fixed design, the scheduled design's start, failed: {fixed.diagnosis}",
                               [], [], [], float("nan"), [], fixed, seconds=time.perf_counter() - t0)
    fixed_analysis = [analyze_config(fixed.controller, c, spec, plant_unstable_poles) for c in frf.configs]
    fixed_zetas = [a.zeta_rad_s for a in fixed_analysis]
    # what each configuration reaches designed alone: one descent from the fixed design on it
    alone = []
    for i, c in enumerate(frf.configs):
        one = FRFData((c,), dict(frf.metadata), frf.source)
        r = fixed_synthesis.synthesize(one, spec, structure, fixed.controller, max_iterations=max_iterations, cancel=cancel, between=between, **kwargs)
        alone.append(max(r.zeta_rad_s if r.feasible else 0.0, fixed_zetas[i]))
    center, scale = normalization(thetas)
    real = LoopData.build(frf, structure)
    scales = (real.omega_scale, real.gain_scale)  # one c for every loop built below
    extra = between_points(thetas, BETWEEN_CONFIGS, ends=True)
    warnings: list[str] = []
    result_c, verified = None, np.zeros(0)
    reason = "no scheduled design passed the check between the configurations"
    for _round in range(VERIFY_ROUNDS):
        ext, _ = _with_between(frf, extra)
        loop, c0, positive_rows = _loop_and_start(ext, structure, scales, fixed.controller, center, scale, degree, between, n_real, alone, fixed_zetas)
        c = _descend(loop, spec, structure, c0, positive_rows, plant_unstable_poles, max_pole_rad_s, max_iterations, rel_tol,
                     points_per_config, step_cap, cancel, warnings, n_real, np.array([c.theta for c in ext.configs]))
        if c is None:
            reason = warnings[-1] if warnings else "the scheduled descent found no admissible iterate"
            break
        # verify between the configurations on a denser set of theta
        dense = between_points(thetas, VERIFY_CONFIGS) + extra.pick(extra.sources >= 0)  # the crossed ends too
        ver, _ = _with_between(frf, dense)
        vloop = _lift_only(ver, structure, scales, center, scale, degree)
        first = loop.controller(c0)
        # no worse than the spec, or than the fixed design where it misses the spec itself there
        allowed = _worst_activity(vloop, spec, np.r_[c0[:loop.base.n_params], np.zeros(c0.size - loop.base.n_params)]) * (1 + 1e-6)
        bad = _check(vloop, spec, c, [m + first.boundary_poles() for m in vloop.integrators], first.unstable_poles(), plant_unstable_poles,
                     allowed=allowed)
        if not bad.any():
            result_c, verified = c, dense.thetas
            break
        failing = np.array([cfg.theta for cfg, b in zip(ver.configs, bad) if b])
        extra = extra + dense.pick(bad[n_real:])  # the measured configurations are held already
        warnings.append(f"verification between the configurations failed at theta = {', '.join(f'{t:.4g}' for t in failing)}: "
                        "held there too and designed again")
    if result_c is None:
        return ScheduledResult(None, False, Status.REJECTED, f"{reason}; the fixed design is the safe choice", [], fixed_zetas, alone, float("nan"), [], fixed, warnings=warnings, seconds=time.perf_counter() - t0)
    nums, dens = _raw_terms(structure, loop.base, result_c, degree)
    controller = ScheduledController(tuple(nums), tuple(dens), center, scale, (float(thetas.min()), float(thetas.max())), structure.ts_s)
    analysis = [analyze_config(controller.at(c.theta), c, spec, plant_unstable_poles) for c in frf.configs]
    zetas = [a.zeta_rad_s for a in analysis]
    ratio = float(min(z / r for z, r in zip(zetas, alone)))
    status = Status.CONVERGED if all(a.stable for a in analysis) else Status.REJECTED
    return ScheduledResult(controller, status == Status.CONVERGED, status, None, zetas, fixed_zetas, alone, ratio, analysis, fixed,
                           verified, warnings, time.perf_counter() - t0)


def _working(loop: "_ScheduledLoop", spec: Spec, points_per_config: int, linear: np.ndarray, step_cap: float, c0: np.ndarray):
    """The fixed synthesis' working sets for the scheduled loop; any optimal point at the step cap
    will do (no earlier designs' paths to keep: fjrtune.solver._conic.solve)."""
    work = fixed_synthesis._Working(loop, spec, points_per_config, linear, step_cap, loop.pole_disc(c0), loop.pole_angle(c0))
    work.any_point_at_cap = True
    return work


def _config_zetas(loop: LoopData, c: np.ndarray) -> np.ndarray:
    """Per configuration the crossover zeta_i of c's frozen controller over its ``s_point``
    (infinity for a configuration without any: those between the measured ones)."""
    _, d, gn = loop.values(c)
    z = np.where(loop.s_point, loop.omega_rad_s * np.abs(d + gn) / np.abs(d), np.inf)
    out = np.full(len(loop.names), np.inf)
    np.minimum.at(out, loop.config_index, z)
    return out


def _powers(thetas: np.ndarray, center: float, scale: float, degree: int) -> np.ndarray:
    x = (np.asarray(thetas, dtype=float) - center) / scale
    return x[:, None] ** np.arange(degree + 1)[None, :]


def _lift_only(frf: FRFData, structure: Structure, scales: tuple[float, float], center: float, scale: float, degree: int) -> _ScheduledLoop:
    """The lifted loop of ``frf`` on its lines only, in the given scalings (so that the same c applies)."""
    base = LoopData.build(frf, structure, scales=scales)
    return _ScheduledLoop.lift(base, _powers([c.theta for c in frf.configs], center, scale, degree))


def _loop_and_start(ext: FRFData, structure: Structure, scales: tuple[float, float], fixed: Controller, center: float, scale: float,
                    degree: int, between: float, n_real: int, alone: list[float], floors: list[float]) -> tuple[_ScheduledLoop, np.ndarray, bool]:
    """The lifted loop of the data with the configurations between them, the S weights and floors
    set, and the start (the fixed design's coefficients as the x^0 terms)."""
    base = LoopData.build(ext, structure, between=between, scales=scales)
    real = base.config_index < n_real
    ref = np.r_[alone, np.ones(len(ext.configs) - n_real)][base.config_index]
    floor = np.r_[floors, np.zeros(len(ext.configs) - n_real)][base.config_index]
    base = replace(base, s_point=base.s_point & real, s_weight=ref, s_floor=floor)
    loop = _ScheduledLoop.lift(base, _powers([c.theta for c in ext.configs], center, scale, degree))
    x0 = base.coefficients(fixed)
    x0 = x0 / np.linalg.norm(x0)
    c0 = np.r_[x0, np.zeros(degree * x0.size)]
    positive = structure.ts_s is None and bool(np.all(x0 >= 0))
    return loop, c0, positive


def _descend(loop: _ScheduledLoop, spec: Spec, structure: Structure, c0: np.ndarray, positive: bool, pup: int, max_pole_rad_s: float | None,
             max_iterations: int, rel_tol: float, points_per_config: int, step_cap: float, cancel: CancelToken | None,
             warnings: list[str], n_real: int, thetas: np.ndarray) -> np.ndarray | None:
    """One descent of the scheduled problem from c0 (None when its start misses the spec or the
    Nyquist test between the configurations and cannot be brought inside)."""
    fs = fixed_synthesis
    linear = loop.root_rows(c0, max_pole_rad_s)
    if positive:
        linear = np.vstack([linear, loop.positivity_rows()])
    work = _working(loop, spec, points_per_config, linear, step_cap, c0)
    first = loop.controller(c0)
    integrators = [m + first.boundary_poles() for m in loop.integrators]
    bad = _check(loop, spec, c0, integrators, first.unstable_poles(), pup, spec_tol=np.inf)
    if bad.any():
        warnings.append(_unreliable(loop.names, thetas, int(np.flatnonzero(bad)[0]), n_real))
        return None
    # between the configurations the spec is held, or where the start itself misses it on the
    # interpolated FRFs (noisy: a fixed design that meets the spec on the true plants missed it by
    # 0.8 % on them), the start's own level there: each interpolated configuration's bounds
    # loosened to the start's
    worst = _worst_activity(loop, spec, c0)
    virtual = np.arange(len(loop.names)) >= n_real
    relax_cfg = np.where(virtual, np.maximum(worst * (1 + 1e-9), 1.0), 1.0)
    if np.any(relax_cfg > 1.0 + VERIFY_TOL):
        # more than the interpolation's noise explains: held to the fixed design's own level there
        # (the design the user would run otherwise), and said
        k = int(np.argmax(relax_cfg))
        warnings.append(f"the fixed design misses the spec by {100 * (relax_cfg[k] - 1):.1f}% on the FRF interpolated at "
                        f"theta = {thetas[k]:.4g}; the schedule is held to the fixed design's level there")
    if np.any(relax_cfg > 1.0):
        loop = replace(loop, spec_relax=relax_cfg[loop.config_index])
        work = _working(loop, spec, points_per_config, linear, step_cap, c0)
    relax = fs._spec_activity(loop, spec, c0)
    if relax > 1.0 + spec_check.SPEC_TOL:
        c0, relax, message = fs._restore_feasibility(work, c0, relax, False, fs._RESTORE_ITERATIONS, cancel)
        if relax > 1.0 + spec_check.SPEC_TOL:
            warnings.append(f"the fixed design misses the spec between the configurations and could not be brought inside: {message}")
            return None
        warnings.append("the fixed design misses the spec between the configurations; the schedule starts from it brought inside")
        # the floors: no configuration below the start, which may now lie below the fixed design
        loop = replace(loop, s_floor=np.minimum(loop.s_floor, _config_zetas(loop, c0)[loop.config_index]))
        work = _working(loop, spec, points_per_config, linear, step_cap, c0)
    d = fs._Descent(c0, loop.zeta(c0), first)
    fs._descend(work, d, False, pup, max_iterations, rel_tol, cancel, None, None)
    # the last accepted iterate the Nyquist test accepts on every configuration
    for c in reversed(d.accepted):
        if unstable_config(loop, c[None, :], integrators, first.unstable_poles(), pup)[0] < 0:
            return c
    return None

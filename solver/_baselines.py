"""The two baselines the paper compares fjrtune against (docs/arm.md, "How the methods compare").

- ``model``: fit docs/method.md eq. 1 to one nominal configuration's FRF and design the same
  fixed-order controller, with the same spec, on the fitted model's response alone (the paper's
  case 1, a model-based fixed-order design; it misses the configuration dependence).
- ``heuristic``: the rule-based loop shaping a careful engineer does by hand (the paper's case 2):
  a lead (PD with filter, or PID with filter) with crossover below the lowest resonance, gain
  stepped down until the margins hold on every configuration.

Frequencies in Hz (``*_hz``) or rad/s (``*_rad_s``); controllers in s (rad/s) or z.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from scipy.optimize import brentq

from . import _spec_check as spec_check
from .analysis import ConfigAnalysis, analyze
from .controller import Controller, Structure
from .frf import FRFConfig, FRFData
from ._loop_data import kept_loops
from ._model_fit import JointModel, detect_modes, fit_joint_model, rigid_body_estimate
from .specs import Spec

MODEL_GRID_POINTS = 400
# Heuristic search, in the order a designer tries things: crossover as a fraction of the lowest
# resonance (highest first), extra phase over phi_m at crossover, then gain steps down.
_CROSSOVER_DIVISORS = (3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 15.0)
_EXTRA_PHASE_DEG = (15.0, 25.0, 35.0, 45.0)
_GAIN_STEP = 0.9
_GAIN_STEPS = 30
_MAX_LEAD_RATIO = 1000.0
_INTEGRAL_ZERO_FRACTION = 0.1  # PI zero a decade below the crossover


@dataclass(frozen=True)
class BaselineResult:
    """A baseline controller and how it was obtained.

    Attributes
    ----------
    controller : Controller
        Of the requested structure (in z for a discrete structure: designed in s, then Tustin).
    method : {"model", "heuristic"}
    notes : str
        What was done, in words (fitted model, crossover, gain, ...).
    model : JointModel or None
        The fitted nominal model (``model`` only).
    """

    controller: Controller
    method: Literal["model", "heuristic"]
    notes: str
    model: JointModel | None = None


def nominal_config(frf: FRFData) -> FRFConfig:
    """The configuration with the median scheduling value (the lower middle one for an even
    count), or the middle configuration when not every configuration has a theta."""
    configs = list(frf.configs)
    if all(c.theta is not None for c in configs):
        configs.sort(key=lambda c: c.theta)
    return configs[(len(configs) - 1) // 2]


def _continuous(structure: Structure) -> Structure:
    return replace(structure, ts_s=None)


def _to_structure(controller: Controller, structure: Structure) -> Controller:
    """Discretize (Tustin) a continuous design when the structure is discrete."""
    return controller if structure.ts_s is None else controller.discretize(structure.ts_s)


def model_based(frf: FRFData, spec: Spec, structure: Structure = Structure(), nominal: str | None = None) -> BaselineResult:
    """Model-based baseline: fixed-order design on a model fitted to one configuration.

    Parameters
    ----------
    frf : FRFData
        Measured FRFs; only the nominal configuration is used.
    spec : Spec
        The same spec the data-driven design gets.
    structure : Structure
        Controller structure. A discrete structure is designed in continuous time and
        discretized (Tustin) at its sample time.
    nominal : str, optional
        Name of the configuration to fit; default :func:`nominal_config`.

    Returns
    -------
    BaselineResult
        ``method="model"``, with the fitted :class:`JointModel`. Evaluate the controller on all
        measured configurations with :func:`fjrtune.solver.analysis.analyze`.

    Raises
    ------
    ValueError
        When the design on the fitted model finds no controller meeting the spec.
    """
    from .synthesis import synthesize

    config = nominal_config(frf) if nominal is None else frf.config(nominal)
    # the fit depends on the configuration's data alone: made once for it (a dashboard's slider
    # steps make the model baseline's start again and again on the same data; 17 ms a fit)
    model = config.derived.get(("joint model",))
    if model is None:
        model = config.derived[("joint model",)] = fit_joint_model(config)
    # the model's response as FRF data, made once for the configuration too: the same data object
    # from search to search, so that the descent's points made of it are kept with it (_loops)
    key = ("model data", tuple(frf.metadata.items()))
    model_frf = config.derived.get(key)
    if model_frf is None:
        freq = np.geomspace(config.freq_hz[0], config.freq_hz[-1], max(MODEL_GRID_POINTS, config.freq_hz.size))
        model_frf = config.derived[key] = FRFData.from_arrays(
            freq,
            model.evaluate(2 * np.pi * freq),
            names=[f"{config.name} (model)"],
            thetas=[config.theta],
            metadata=dict(frf.metadata),
            source=f"model fitted to '{config.name}'",
        )
    freq = model_frf.configs[0].freq_hz
    # between=0: the model is evaluated on MODEL_GRID_POINTS lines, as densely as wanted; points
    # between them would only estimate the model (and cost several times as much)
    loop, _ = kept_loops(model_frf, _continuous(structure), between=0.0)
    result = synthesize(model_frf, spec, _continuous(structure), between=0.0, loop=loop)
    if not result.feasible:
        raise ValueError(f"the design on the model fitted to configuration '{config.name}' failed: {result.diagnosis}")
    controller = _to_structure(result.controller, structure)
    notes = (
        f"model fitted to configuration '{config.name}': {model.describe()}; "
        f"designed on the model's response ({freq.size} points, {freq[0]:.3g}-{freq[-1]:.3g} Hz): "
        f"zeta {result.zeta_rad_s:.4g} rad/s, {result.status}"
    )
    if structure.ts_s is not None:
        notes += f"; discretized (Tustin) at ts={structure.ts_s:g} s"
    return BaselineResult(controller, "model", notes, model)


def _lead_controller(structure: Structure, nl: int, wc: float, ratio: float, gain: float) -> Controller:
    """K (s/wz + 1)^nl ((s + wi)/s)^ni / (s/wp + 1)^qd with wz = wc/sqrt(ratio), wp = wc sqrt(ratio).

    nl lead zeros (1 .. qn - ni), ni = 1 with the integrator (PI zero wi), every pole at wp (the
    poles beyond the lead's are its roll-off filter).
    """
    ni = int(structure.integrator)
    wz, wp, wi = wc / math.sqrt(ratio), wc * math.sqrt(ratio), _INTEGRAL_ZERO_FRACTION * wc
    num = np.array([gain])
    den = np.array([1.0])
    for _ in range(nl):
        num = np.convolve(num, [1.0 / wz, 1.0])
    for _ in range(structure.qd):
        den = np.convolve(den, [1.0 / wp, 1.0])
    for _ in range(ni):
        num = np.convolve(num, [1.0, wi])
        den = np.convolve(den, [1.0, 0.0])
    return Controller(num, den)


def _lead_phase(structure: Structure, nl: int, wc: float, ratio: float) -> float:
    """Phase (rad) of the unit-gain controller of :func:`_lead_controller` at wc, in closed form:
    nl atan(wc / wz) - qd atan(wc / wp) + ni (atan(wc / wi) - pi / 2), wrapped to (-pi, pi]."""
    ni = int(structure.integrator)
    root = math.sqrt(ratio)
    phase = nl * math.atan(root) - structure.qd * math.atan(1.0 / root) + ni * (math.atan(1.0 / _INTEGRAL_ZERO_FRACTION) - math.pi / 2)
    return float(np.angle(np.exp(1j * phase)))


def _slack(act: dict[str, np.ndarray]) -> np.ndarray:
    """The worst normalized slack of spec terms (>= 0 when all hold): the margin circle's distance in
    units of r_m, 1 - activity for |W_T T| and |alpha U|; per candidate for activities (M, K)."""
    slack = 1.0 / np.max(act["margin"], axis=-1) - 1.0
    for name in ("T", "U"):
        if name in act:
            slack = np.minimum(slack, 1.0 - np.max(act[name], axis=-1))
    return slack


def _terms(act: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The terms the heuristic shapes the loop for: all but the stiffness (design() reports it)."""
    return {k: v for k, v in act.items() if k != "GS"}


def _violations(results: list[ConfigAnalysis], spec: Spec) -> tuple[list[str], float]:
    """Spec violations in words (to spec_check.SPEC_TOL), and a score (the worst :func:`_slack`)."""
    words = []
    slacks = []
    for a in results:
        act = _terms(a.activities(spec))
        slack = [float(_slack(act))]
        if not a.stable:
            words.append(f"configuration '{a.name}': closed loop unstable ({a.closed_loop_unstable_poles} poles)")
            slack.append(-1.0 - a.closed_loop_unstable_poles)
        bad = spec_check.violated(act)
        if "margin" in bad:
            words.append(f"configuration '{a.name}': margin circle entered by {-a.circle_distance:.3g}")
        if "T" in bad:
            words.append(f"configuration '{a.name}': |W_T T| peaks at {act['T'][bad['T']]:.3g} > 1 (|T| peak {a.peak_t:.3g}, M_t {spec.mt:g})")
        if "U" in bad:
            words.append(f"configuration '{a.name}': |alpha U| peaks at {act['U'][bad['U']]:.3g} > 1")
        slacks.append(min(slack))
    return words, min(slacks)


def _resonance_and_heaviest(frf: FRFData, structure: Structure) -> tuple[float, str, FRFConfig]:
    """The frequency the heuristic's crossover is a fraction of (rad/s: the lowest clear resonance
    on any configuration, else the top of the band; below the Nyquist frequency of a discrete
    structure), in words, and the heaviest configuration (largest low-frequency inertia)."""
    resonances = {}
    inertia = {}
    for c in frf.configs:
        # each configuration's from its data alone, made once (every search's heuristic start asks)
        made = c.derived.get(("lowest resonance, inertia",))
        if made is None:
            modes = detect_modes(c)
            made = c.derived[("lowest resonance, inertia",)] = (min(m[2] for m in modes) if modes else None, rigid_body_estimate(c, modes)[0])
        if made[0] is not None:
            resonances[c.name] = made[0]
        inertia[c.name] = made[1]
    if resonances:
        lowest_name = min(resonances, key=resonances.get)
        w_res = resonances[lowest_name]
        where = f"lowest resonance {w_res / (2 * np.pi):.3g} Hz (configuration '{lowest_name}')"
    else:
        w_res = min(c.omega_rad_s[-1] for c in frf.configs)
        where = f"no clear resonance; top of the band {w_res / (2 * np.pi):.3g} Hz used instead"
    heavy = frf.config(max(inertia, key=inertia.get))
    if structure.ts_s is not None:
        w_res = min(w_res, 0.5 * np.pi / structure.ts_s)
    return w_res, where, heavy


def _gain_scores(frf: FRFData, spec: Spec, unit: Controller, gains: np.ndarray) -> np.ndarray:
    """The worst :func:`_slack` over the configurations of ``unit`` (in the structure) at each of
    ``gains``: the discretization is linear in the gain, so every gain step is screened at once on
    the margin circle, W_T T and alpha U; analyze (Nyquist) then confirms the survivors."""
    scores = np.full(gains.size, np.inf)
    for c in frf.configs:
        scores = np.minimum(scores, _config_slack(spec, c, unit.evaluate(c.omega_rad_s), gains))
    return scores


def _config_slack(spec: Spec, config: FRFConfig, cu: np.ndarray, gains: np.ndarray, abs_w_t: np.ndarray | None = None) -> np.ndarray:
    """:func:`_slack` on one configuration of the unit controller's response ``cu`` there, at each
    of ``gains`` (each gain's figure depends on it alone)."""
    L = gains[:, None] * (config.response * cu)[None, :]
    act = spec_check.activities(spec, config.omega_rad_s, 1.0, L, gains[:, None] * cu[None, :], config.response, abs_w_t=abs_w_t)
    return _slack(_terms(act))


def _passing_steps(frf: FRFData, spec: Spec, unit: Controller, gains: np.ndarray, abs_w_t: list[np.ndarray], order: list[int]) -> np.ndarray:
    """The gain steps whose :func:`_gain_scores` score is >= -SPEC_TOL, in order: configuration by
    configuration, each only on the steps that held on those before (the score is their minimum,
    in any order of the configurations; most steps fail on one configuration). ``abs_w_t``: |W_T|
    on each configuration; ``order``: the configurations' indices in the order to take them, the
    one that fails every step moved to the front (it is likely to fail the next try's as well)."""
    alive = np.arange(gains.size)
    for i in list(order):
        c = frf.configs[i]
        alive = alive[_config_slack(spec, c, unit.evaluate(c.omega_rad_s), gains[alive], abs_w_t[i]) >= -spec_check.SPEC_TOL]
        if alive.size == 0:
            order.remove(i)
            order.insert(0, i)
            break
    return alive


def _tries(structure: Structure, spec: Spec, w_res: float, heavy: FRFConfig, n_lead: int):
    """The heuristic's tries in its order: (divisor, crossover wc, lead sections nl, lead ratio,
    target phase at wc, unit-gain controller, gain steps), the crossover as a fraction of w_res
    (highest first) on the heaviest configuration, then lead sections and extra phase."""
    for divisor in _CROSSOVER_DIVISORS:
        wc = w_res / divisor
        if wc <= heavy.omega_rad_s[0]:
            break
        g_c = np.interp(np.log(wc), np.log(heavy.omega_rad_s), heavy.response.real) + 1j * np.interp(
            np.log(wc), np.log(heavy.omega_rad_s), heavy.response.imag
        )
        for nl, extra in itertools.product(range(1, n_lead + 1), _EXTRA_PHASE_DEG):
            target = math.radians(min(spec.pm_deg + extra, 85.0)) - math.pi
            need = float(np.angle(np.exp(1j * (target - np.angle(g_c)))))  # wrapped to (-pi, pi]
            lo, hi = _lead_phase(structure, nl, wc, 1.0), _lead_phase(structure, nl, wc, _MAX_LEAD_RATIO)
            if need > hi:
                continue
            ratio = 1.0 if need <= lo else brentq(lambda r: _lead_phase(structure, nl, wc, r) - need, 1.0, _MAX_LEAD_RATIO)
            unit = _lead_controller(structure, nl, wc, ratio, 1.0)
            gain0 = 1.0 / abs(g_c * unit.evaluate(np.array([wc]))[0])
            yield divisor, wc, nl, ratio, target, unit, gain0 * _GAIN_STEP ** np.arange(_GAIN_STEPS)


def _design_words(structure: Structure, divisor: float, where: str, heavy: FRFConfig, wc: float, nl: int, ratio: float,
                  target: float, gain: float, step: int) -> str:
    """A try of the heuristic in words."""
    return (
        f"crossover {wc / (2 * np.pi):.3g} Hz (1/{divisor:g} of the {where}) on the heaviest "
        f"configuration '{heavy.name}', {nl} lead section{'s' if nl > 1 else ''} of ratio {ratio:.3g} "
        f"for {math.degrees(target) + 180:.0f} deg at crossover"
        f"{', PI zero at ' + format(_INTEGRAL_ZERO_FRACTION * wc / (2 * np.pi), '.3g') + ' Hz' if structure.integrator else ''}, "
        f"gain {gain:.4g} ({step} steps of -10% from |L|=1)"
    )


def heuristic(frf: FRFData, spec: Spec, structure: Structure = Structure()) -> BaselineResult:
    """Rule-based loop shaping by hand, checked on every configuration.

    The crossover is placed at a fraction of the lowest clear resonance found on any
    configuration (a third first), for the heaviest configuration (largest low-frequency
    inertia). A lead of the structure's order is centred at crossover with the ratio that gives
    phi_m plus some extra phase there (with an integrator, a PI zero a decade below the crossover),
    the gain is set so that |L| = 1 at crossover on the heaviest configuration, and then stepped
    down by 10% until the margin circle, |W_T T| <= 1, |alpha U| <= 1 (when alpha > 0) and
    Nyquist stability hold on every configuration. Less crossover, then more phase, are tried in
    turn; the first controller that passes is returned.

    Parameters
    ----------
    frf : FRFData
    spec : Spec
    structure : Structure
        Needs at least one lead zero: qn >= 1 (qn >= 2 with the integrator). A discrete
        structure is designed in s and discretized (Tustin); the discrete controller is checked.

    Returns
    -------
    BaselineResult
        ``method="heuristic"``.

    Raises
    ------
    ValueError
        When no tried controller meets the spec on every configuration (with a diagnosis).
    """
    n_lead = structure.qn - int(structure.integrator)
    if n_lead < 1:
        raise ValueError(
            f"the heuristic lead design needs a numerator zero for the lead: qn={structure.qn} is too low "
            f"(use qn >= {1 + int(structure.integrator)}{' with the integrator' if structure.integrator else ''})"
        )
    w_res, where, heavy = _resonance_and_heaviest(frf, structure)
    # The first try that passes, as the loop below would find it: only the steps that pass the
    # screen are analyzed there, in order, and the first that analyze confirms is returned; the
    # scores of the others only name the closest try when none passes. So the steps that pass are
    # found first (most tries have none), and the loop below runs only when no try passes.
    abs_w_t = [np.abs(spec.w_t(c.omega_rad_s)) for c in frf.configs]
    order = list(range(len(frf.configs)))
    tries = []  # every try, for the closest's search below
    analyzed: dict[tuple[int, int], float] = {}  # (try, step) that passed the screen: its analyze score
    for t in _tries(structure, spec, w_res, heavy, n_lead):
        tries.append(t)
        divisor, wc, nl, ratio, target, unit, gains = t
        for step in _passing_steps(frf, spec, _to_structure(unit, structure), gains, abs_w_t, order):
            controller = _to_structure(_lead_controller(structure, nl, wc, ratio, gains[step]), structure)
            words, score = _violations(analyze(controller, frf, spec), spec)
            if not words:
                design = _design_words(structure, divisor, where, heavy, wc, nl, ratio, target, gains[step], step)
                notes = design + (f"; discretized (Tustin) at ts={structure.ts_s:g} s" if structure.ts_s is not None else "")
                return BaselineResult(controller, "heuristic", notes)
            analyzed[(len(tries) - 1, int(step))] = score
    best: tuple[float, Controller, str] | None = None
    for i, (divisor, wc, nl, ratio, target, unit, gains) in enumerate(tries):
        scores = _gain_scores(frf, spec, _to_structure(unit, structure), gains)
        for step in range(_GAIN_STEPS):
            if scores[step] < -spec_check.SPEC_TOL and best is not None and scores[step] <= best[0]:
                continue
            controller = _to_structure(_lead_controller(structure, nl, wc, ratio, gains[step]), structure)
            design = _design_words(structure, divisor, where, heavy, wc, nl, ratio, target, gains[step], step)
            if scores[step] < -spec_check.SPEC_TOL:
                score = float(scores[step])
            elif (i, step) in analyzed:  # passed the screen and missed the spec on analyze (the loop above)
                score = analyzed[(i, step)]
            else:
                score = _violations(analyze(controller, frf, spec), spec)[1]
            if best is None or score > best[0]:
                best = (score, controller, design)
    if best is None:
        diagnosis = "no crossover above the lowest data frequency could be placed"
    else:
        words, _ = _violations(analyze(best[1], frf, spec), spec)
        diagnosis = f"closest try: {best[2]}: " + "; ".join(words)
    raise ValueError(f"heuristic tuning found no controller meeting the spec on every configuration; {diagnosis}")

"""One design from FRF data and options: synthesis (or a baseline), discretization, the check on the data.

This is what the command line, the robot and the dashboard call. Times in s, frequencies in Hz.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from . import _spec_check as spec_check
from .analysis import ConfigAnalysis, analyze
from .controller import Controller, Structure
from .frf import FRFData
from .cancel import CancelToken, raise_if_cancelled
from .gains import Gains
from .specs import Spec
from .initial import BACKOFF_STEP, back_off_gain
from ._loop_data import LoopData
from .limits import MAX_ORDER, MIN_ORDER, check_design_size
from .methods import DRIVE_TS_S, METHODS, Method
from .multistart import DEFAULT_BUDGET_S, search
from .result import SynthesisResult
from .synthesis import synthesize
from ._threads import single_blas_thread


class DesignError(ValueError):
    """The spec cannot be met; the message is the diagnosis in words."""


@dataclass(frozen=True)
class DesignOptions:
    """Everything a design needs besides the data.

    Parameters
    ----------
    spec : Spec
    order : int
        Controller order: numerator and denominator of order ``order`` (plus the integrator; a
        discrete design with the integrator gets one more numerator coefficient, as Tustin gives).
    integrator : bool
        Fix an integrator in the controller.
    discrete : bool
        Synthesize in z directly at ``ts_s`` (on the sampled FRF); otherwise design in s and
        discretize with Tustin.
    ts_s : float
        Sample time of the drive (s).
    method : {"fjrtune", "model", "heuristic"}
    prewarp_hz : float, optional
        Tustin prewarping frequency for continuous designs.
    multistart : bool
        Search from several starts in parallel (:mod:`fjrtune.solver.multistart`); False: one
        descent from the given or automatic start.
    budget_s : float
        Wall-time budget of the multi-start search.
    min_zero_hz : float, optional
        The lowest frequency the controller's zeros may have (``Structure.min_zero_rad_s``; default
        a decade below the data for a loop with an integrator).
    """

    spec: Spec = field(default_factory=Spec)
    order: int = 2
    integrator: bool = False
    discrete: bool = False
    ts_s: float = DRIVE_TS_S
    method: Method = "fjrtune"
    prewarp_hz: float | None = None
    multistart: bool = True
    budget_s: float = DEFAULT_BUDGET_S
    min_zero_hz: float | None = None

    def __post_init__(self) -> None:
        if int(self.order) != self.order or not MIN_ORDER <= self.order <= MAX_ORDER:
            raise ValueError(f"controller order {self.order} must be an integer from {MIN_ORDER} to {MAX_ORDER}")
        if not (np.isfinite(self.ts_s) and self.ts_s > 0):
            raise ValueError(f"sample time ts={self.ts_s} s must be positive")
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")

    @property
    def structure(self) -> Structure:
        """The controller structure these options ask for."""
        qn = self.order + (1 if (self.discrete and self.integrator) else 0)
        return Structure(qn=qn, qd=self.order, integrator=self.integrator, ts_s=self.ts_s if self.discrete else None,
                         min_zero_rad_s=None if self.min_zero_hz is None else 2 * np.pi * self.min_zero_hz)

    def to_dict(self) -> dict:
        """The gains file's ``spec`` block."""
        return {**self.spec.to_dict(), "order": self.order, "integrator": self.integrator, "discrete": self.discrete, "ts_s": self.ts_s}


@dataclass(frozen=True)
class Design:
    """A finished design.

    Attributes
    ----------
    controller : Controller
        As designed (in s, or in z for a discrete design).
    discrete : Controller
        The controller for the drive at ``options.ts_s``.
    discrete_method : str
        ``direct`` (synthesized in z), ``tustin`` or ``tustin-prewarp``.
    analysis : list of ConfigAnalysis
        ``controller`` on every configuration.
    discrete_analysis : list of ConfigAnalysis
        ``discrete`` on every configuration (data up to the Nyquist frequency).
    zeta_rad_s : float
        Sensitivity crossover achieved on all data.
    synthesis : SynthesisResult or None
        The iteration record (None for the heuristic baseline).
    violations : list of str
        Spec or stability violations of the design on the data, in words (empty when all hold).
    discrete_violations : list of str
        The same for the discrete controller.
    seconds : float
    notes : str
    discrete_gain_factor : float
        Gain factor applied to the Tustin controller so that it meets the spec on the data (1: none).
    """

    options: DesignOptions
    frf: FRFData
    controller: Controller
    discrete: Controller
    discrete_method: str
    analysis: list[ConfigAnalysis]
    discrete_analysis: list[ConfigAnalysis]
    zeta_rad_s: float
    synthesis: SynthesisResult | None
    violations: list[str]
    discrete_violations: list[str]
    seconds: float
    notes: str = ""
    discrete_gain_factor: float = 1.0

    @property
    def bandwidth_hz(self) -> float | None:
        """The lowest -3 dB bandwidth of T over the configurations."""
        values = [a.bandwidth_hz for a in self.analysis if a.bandwidth_hz is not None]
        return min(values) if values else None

    @property
    def iterations(self) -> int:
        """Synthesis iterations (0 for a heuristic design)."""
        return 0 if self.synthesis is None else len(self.synthesis.history) - 1

    def gains(self, source_name: str | None = None) -> Gains:
        """The design as a ``fjrtune.gains/1`` document."""
        frf_block = {
            "source": source_name or self.frf.source,
            "sha256": frf_digest(self.frf),
            "configs": self.frf.names,
        }
        if self.frf.joint is not None:
            frf_block["joint"] = self.frf.joint
        return Gains(
            controller=self.controller,
            discrete=self.discrete,
            discrete_method=self.discrete_method,
            method=self.options.method,
            spec=self.options.to_dict(),
            achieved={
                "zeta_rad_s": self.zeta_rad_s,
                "bandwidth_hz": self.bandwidth_hz,
                "synthesis_s": self.seconds,
                "iterations": self.iterations,
                "status": None if self.synthesis is None else self.synthesis.status.value,
                "starts": [] if self.synthesis is None else [o.to_dict() for o in self.synthesis.starts],
                "warnings": [] if self.synthesis is None else list(self.synthesis.warnings),
                "violations": self.violations,
                "discrete_violations": self.discrete_violations,
                "discrete_gain_factor": self.discrete_gain_factor,
                "configs": [a.summary() for a in self.analysis],
            },
            frf=frf_block,
        )


@dataclass(frozen=True)
class DesignPreview:
    """A design of the multi-start before its drive's controller is made: the controller as
    designed and its analysis on the data, what the plots of the loop need.

    :func:`design` hands one to ``on_preview`` for each design it then finishes for
    ``on_progress`` (the drive's C(z) by Tustin, its analysis on the data and its gain back-off:
    10-20 ms on a bundled joint, which a plot of the loop need not wait for). It has no drive's
    controller (``discrete`` is None) and no gains file.

    Attributes
    ----------
    options, frf, controller, analysis, zeta_rad_s, synthesis, seconds
        As :class:`Design`'s.
    """

    options: DesignOptions
    frf: FRFData
    controller: Controller
    analysis: list[ConfigAnalysis]
    zeta_rad_s: float
    synthesis: SynthesisResult
    seconds: float
    # not fields: what a preview lacks, under the names a Design has them
    discrete = None
    drive_pending = True


def design_zeta_rad_s(analysis: list[ConfigAnalysis]) -> float:
    """A design's zeta from its analysis on every configuration: |zeta/(j w) S| <= 1 everywhere, so
    the smallest of the configurations' (each on the data and, for a loop with an integrator, on
    the asymptote below it, as the synthesis holds it)."""
    return float(min(a.zeta_rad_s for a in analysis))


def frf_digest(frf: FRFData) -> str:
    """SHA-256 of the data in canonical CSV form (``FRFData.to_text``)."""
    return hashlib.sha256(frf.to_text().encode("utf-8")).hexdigest()


def violations(analysis: list[ConfigAnalysis], spec: Spec) -> list[str]:
    """Spec and stability violations on the data, in words, one per configuration and kind
    (the terms of :func:`fjrtune.solver._spec_check.activities`, to its SPEC_TOL)."""
    out = []
    for a in analysis:
        if not a.stable:
            out.append(f"configuration '{a.name}': closed loop unstable ({a.closed_loop_unstable_poles} unstable poles by the Nyquist criterion)")
            continue
        act = a.activities(spec)
        # the stiffness's worst point may lie below the data, where the analysis follows it
        act.pop("GS", None)
        bad = spec_check.violated(act)
        if "margin" in bad:
            k = bad["margin"]
            out.append(f"configuration '{a.name}': L enters the margin circle at {a.freq_hz[k]:.3g} Hz (distance {a.circle_distance:.3g})")
        if "T" in bad:
            k = bad["T"]
            out.append(f"configuration '{a.name}': |W_T T| = {act['T'][k]:.3g} > 1 at {a.freq_hz[k]:.3g} Hz")
        if "U" in bad:
            k = bad["U"]
            out.append(f"configuration '{a.name}': |alpha U| = {act['U'][k]:.3g} > 1 at {a.freq_hz[k]:.3g} Hz")
        if spec.stiffness > 0 and a.min_stiffness * (1 + spec_check.SPEC_TOL) < spec.stiffness:
            out.append(f"configuration '{a.name}': dynamic stiffness 1/|G S| = {a.min_stiffness:.4g} < K = {spec.stiffness:.4g} "
                       f"at {a.stiffness_freq_hz:.3g} Hz")
    return out


def band_limited(frf: FRFData, ts_s: float) -> FRFData:
    """The data up to the Nyquist frequency of ``ts_s`` (a discrete controller is defined up to it).

    Parameters
    ----------
    frf : FRFData
    ts_s : float
        Sample time of the discrete controller (s).

    Returns
    -------
    FRFData
        ``frf`` itself when it ends below the Nyquist frequency; else its lines up to it, without
        the configurations that keep fewer than 5 (ValueError when none keeps 5).
    """
    f_nyq = 0.5 / ts_s
    if frf.freq_range_hz[1] <= f_nyq:
        return frf
    keep = [c for c in frf.configs if np.sum(c.freq_hz <= f_nyq) >= 5]
    if not keep:
        raise ValueError(f"FRF data has fewer than 5 points below the Nyquist frequency {f_nyq:g} Hz of ts={ts_s} s")
    return FRFData.from_arrays(
        [c.freq_hz[c.freq_hz <= f_nyq] for c in keep],
        [c.response[c.freq_hz <= f_nyq] for c in keep],
        names=[c.name for c in keep],
        thetas=[c.theta for c in keep],
        metadata=frf.metadata,
        source=frf.source,
    )


def _max_pole_rad_s(ts_s: float) -> float:
    """Poles of a continuous design stay below half the drive's Nyquist frequency, so that Tustin
    maps them well inside the unit circle (not next to z = -1)."""
    return 0.5 * np.pi / ts_s


# The stiffness a continuous design to be Tustin-discretized is held at, in units of K: the first
# gain back-off step of _meet_spec_by_gain (3 %) in hand.
STIFFNESS_MARGIN = 1.0 / BACKOFF_STEP * (1 + 1e-3)


def _meet_spec_by_gain(c: Controller, frf: FRFData, options: DesignOptions) -> tuple[Controller, float] | None:
    """Lower the gain of a discrete controller (initial.back_off) until it is stabilizing
    and meets the spec on the data up to the Nyquist frequency; (controller, gain factor) or None."""
    loop = LoopData.build(band_limited(frf, options.ts_s), replace(options, discrete=True).structure)
    return back_off_gain(loop, options.spec, c)


# one BLAS thread for the whole design, its drive's check too (the search has one already): on a
# busy machine the drive's check of a bundled joint (8 x 196 lines) took 70-80 ms with the default
# threads waiting on each other, 29 ms with one
@single_blas_thread
def design(
    frf: FRFData,
    options: DesignOptions,
    initial: Controller | None = None,
    cancel: CancelToken | None = None,
    on_progress: Callable[["Design"], None] | None = None,
    on_preview: Callable[[DesignPreview], None] | None = None,
) -> Design:
    """Design a controller for every configuration of ``frf`` at once.

    Parameters
    ----------
    frf : FRFData
    options : DesignOptions
    initial : Controller, optional
        A start for the ``fjrtune`` synthesis (e.g. the last design); with the multi-start it is
        the first of the starts and runs first.
    cancel : CancelToken, optional
        When set, the design stops at the next subproblem with
        :class:`~fjrtune.solver.cancel.Cancelled`.
    on_progress : callable, optional
        ``on_progress(design)`` for the first feasible design of a multi-start and every better
        one, while the search goes on (the dashboard shows them as they come).
    on_preview : callable, optional
        ``on_preview(preview)`` for each of those designs just before its drive's controller is
        made (a :class:`DesignPreview`: the loop's plots need nothing more), then ``on_progress``
        for it unless ``cancel`` was set meanwhile.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        When the spec cannot be met; the message says which constraint fails where.
    ValueError
        For inconsistent inputs (e.g. data above the Nyquist frequency of a discrete design).
    """
    check_design_size(frf)
    t0 = time.perf_counter()
    structure = options.structure
    spec = options.spec
    if options.method == "fjrtune":
        raise_if_cancelled(cancel)
        kwargs = {"max_pole_rad_s": _max_pole_rad_s(options.ts_s)}
        if not options.discrete and spec.stiffness > 0:
            # Tustin keeps C(0) but warps T, U and the margin slightly; the drive's controller is then
            # brought back inside them by a gain lower by the first back-off step (_meet_spec_by_gain),
            # which a design with its stiffness binding at K could not take: it is held with that step in hand
            spec = replace(spec, stiffness=spec.stiffness * STIFFNESS_MARGIN)
        drives: dict = {}  # the drive's controller of each controller shown, so the winner's is not made twice

        def progress(r: SynthesisResult) -> None:
            if on_preview is not None and (cancel is None or not cancel.is_set()):
                on_preview(DesignPreview(options, frf, r.controller, r.analysis, design_zeta_rad_s(r.analysis), r,
                                         time.perf_counter() - t0))
            if on_progress is not None and (cancel is None or not cancel.is_set()):  # a cancelled design's progress is never shown
                on_progress(_finish(frf, options, r.controller, r, r.analysis, t0, drives=drives))

        if options.multistart:
            synthesis = search(frf, spec, structure, initial, budget_s=options.budget_s, cancel=cancel,
                               on_result=None if on_progress is None and on_preview is None else progress, **kwargs)
        else:
            synthesis = synthesize(frf, spec, structure, initial, cancel=cancel, **kwargs)
        if not synthesis.feasible:
            raise DesignError(synthesis.diagnosis or "the spec cannot be met")
        return _finish(frf, options, synthesis.controller, synthesis, synthesis.analysis, t0, drives=drives)
    from . import _baselines as baselines

    make = baselines.model_based if options.method == "model" else baselines.heuristic
    try:
        result = make(frf, spec, structure)
    except ValueError as exc:
        raise DesignError(f"{options.method} baseline: {exc}") from None
    return _finish(frf, options, result.controller, None, analyze(result.controller, frf, spec), t0, result.notes)


def _finish(frf: FRFData, options: DesignOptions, controller: Controller, synthesis: SynthesisResult | None,
            analysis: list[ConfigAnalysis], t0: float, notes: str = "", drives: dict | None = None) -> Design:
    """Discretize for the drive, check on the data, and assemble the :class:`Design`.

    ``drives`` keeps the drive's controller made for each controller (keyed by its coefficients):
    a search's winner was already shown as progress, and its drive is a function of it alone.
    """
    if synthesis is not None and synthesis.binding:
        notes = "binding: " + "; ".join(b.describe() for b in synthesis.binding[:4])
    key = (controller.num.tobytes(), controller.den.tobytes(), controller.ts_s)
    if drives is None or key not in drives:
        drive = _drive(frf, options, controller, analysis)
        if drives is not None:
            drives[key] = drive
    else:
        drive = drives[key]
    discrete, discrete_method, discrete_analysis, design_violations, discrete_violations, discrete_gain_factor, drive_note = drive
    if drive_note:
        notes += f"{'; ' if notes else ''}{drive_note}"
    zeta = design_zeta_rad_s(analysis)
    return Design(
        options=options,
        frf=frf,
        controller=controller,
        discrete=discrete,
        discrete_method=discrete_method,
        analysis=analysis,
        discrete_analysis=discrete_analysis,
        zeta_rad_s=zeta,
        synthesis=synthesis,
        violations=design_violations,
        discrete_violations=discrete_violations,
        seconds=time.perf_counter() - t0,
        notes=notes,
        discrete_gain_factor=discrete_gain_factor,
    )


def _drive(frf: FRFData, options: DesignOptions, controller: Controller, analysis: list[ConfigAnalysis]) -> tuple:
    """The drive's controller of ``controller`` and its check on the data: (discrete, method,
    its analysis, the design's violations, the discrete's violations, gain factor, note)."""
    spec = options.spec
    note = ""
    if options.discrete:
        discrete, discrete_method = controller, "direct"
    else:
        discrete = controller.discretize(options.ts_s, prewarp_hz=options.prewarp_hz)
        discrete_method = "tustin" if options.prewarp_hz is None else "tustin-prewarp"
    discrete_analysis = analysis if options.discrete else analyze(discrete, band_limited(frf, options.ts_s), spec)
    design_violations = violations(analysis, spec)
    discrete_violations = violations(discrete_analysis, spec)
    discrete_gain_factor = 1.0
    if discrete_violations and not design_violations:
        # Tustin warps the response near the Nyquist frequency: a slightly lower gain usually
        # brings the drive's controller back inside the spec on the data.
        met = _meet_spec_by_gain(discrete, frf, options)
        if met is not None:
            discrete, discrete_gain_factor = met
            discrete_analysis = analyze(discrete, band_limited(frf, options.ts_s), spec)
            discrete_violations = violations(discrete_analysis, spec)
            note = f"discrete controller gain x{discrete_gain_factor:.3f} after Tustin to meet the spec on the data"
    return discrete, discrete_method, discrete_analysis, design_violations, discrete_violations, discrete_gain_factor, note

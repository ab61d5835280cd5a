"""A gain-scheduled design from FRF data and options: the fixed design, the schedule on theta, the
drive's discrete schedule and its check on the data (``fjrtune synth --schedule``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .analysis import ConfigAnalysis, analyze_config
from .cancel import CancelToken
from .design import Design, DesignOptions, _max_pole_rad_s, band_limited, design, violations
from .frf import FRFData
from .initial import back_off
from .gains import Gains
from .scheduled import ScheduledController
from .scheduled_synthesis import ScheduledResult, synthesize_scheduled
from ._threads import single_blas_thread


@dataclass(frozen=True)
class ScheduledDesign:
    """A finished scheduled design.

    Attributes
    ----------
    fixed : Design
        The fixed design it started from (the gains file's ``controller`` and ``discrete``).
    result : ScheduledResult
        The schedule; ``result.controller`` is None when none was found (``result.diagnosis``).
    discrete : ScheduledController or None
        The drive's schedule at ``fixed.options.ts_s`` (Tustin of every term, or the design
        itself when synthesized in z).
    discrete_analysis : list of ConfigAnalysis
        Each configuration with the drive's frozen controller at its theta.
    discrete_violations : list of str
    """

    fixed: Design
    result: ScheduledResult
    discrete: ScheduledController | None
    discrete_analysis: list[ConfigAnalysis]
    discrete_violations: list[str]

    @property
    def discrete_method(self) -> str:
        return self.fixed.discrete_method if self.fixed.discrete_method != "tustin" or self.fixed.options.prewarp_hz is None else "tustin-prewarp"

    def gains(self, source_name: str | None = None) -> Gains:
        """The fixed design's gains file with the ``scheduled`` block and each configuration's zeta."""
        gains = self.fixed.gains(source_name)
        if self.result.controller is None:
            return gains
        block = self.result.controller.to_dict()
        block["discrete"] = self.discrete.to_dict() | {"method": self.fixed.discrete_method}
        r = self.result
        configs = [{"name": c.name, "theta": c.theta, "zeta_rad_s": z, "fixed_zeta_rad_s": f, "alone_zeta_rad_s": a}
                   for c, z, f, a in zip(self.fixed.frf.configs, r.zetas, r.fixed_zetas, r.alone_zetas)]
        achieved = dict(gains.achieved) | {"configs": configs, "scheduled_ratio": r.ratio, "scheduled_gain": r.gain,
                                           "scheduled_s": r.seconds, "scheduled_warnings": list(r.warnings),
                                           "scheduled_discrete_violations": list(self.discrete_violations)}
        return dataclasses.replace(gains, scheduled=block, achieved=achieved)


@single_blas_thread  # as design(): the drive's schedule is checked on every configuration here too
def design_scheduled(frf: FRFData, options: DesignOptions, degree: int, cancel: CancelToken | None = None) -> ScheduledDesign:
    """The fixed design of ``options`` (:func:`fjrtune.solver.design.design`), then a schedule of
    ``degree`` on theta from it (:func:`~fjrtune.solver.scheduled_synthesis.synthesize_scheduled`).

    Raises
    ------
    DesignError
        When the fixed design cannot meet the spec.
    ValueError
        For data a schedule cannot be designed on (no varying theta, ...), before any design.
    """
    from .scheduled_synthesis import scheduling_values
    from ._theta_interp import common_lines_hz

    if options.method != "fjrtune":
        raise ValueError(f"a scheduled design is fjrtune's synthesis; method {options.method!r} has no schedule")
    scheduling_values(frf)  # the user's mistakes first, before the fixed design's seconds
    common_lines_hz(frf)
    fixed = design(frf, options, cancel=cancel)
    result = synthesize_scheduled(frf, options.spec, options.structure, degree, fixed=fixed.synthesis, cancel=cancel,
                                  max_pole_rad_s=_max_pole_rad_s(options.ts_s))
    if result.controller is None:
        return ScheduledDesign(fixed, result, None, [], [])
    drive = result.controller if options.discrete else result.controller.discretize(options.ts_s, options.prewarp_hz)
    band = band_limited(frf, options.ts_s)

    def check(c: ScheduledController) -> list[ConfigAnalysis]:
        return [analyze_config(c.at(cfg.theta), cfg, options.spec) for cfg in band.configs]

    analysis = check(drive)
    problems = violations(analysis, options.spec)
    if problems and not options.discrete:
        # Tustin warps T, U and the margin near the Nyquist frequency: a slightly lower gain (every
        # numerator term scaled alike, so still a schedule) brings the drive's controllers back
        # inside the spec on the data, as for the fixed design (fjrtune.solver.design._drive)
        def scaled(factor: float) -> ScheduledController:
            return dataclasses.replace(drive, num=tuple(n * factor for n in drive.num))

        factor = back_off(lambda factors: [not violations(check(scaled(float(f))), options.spec) for f in factors])
        if factor is not None and factor < 1.0:
            drive = scaled(factor)
            analysis = check(drive)
            problems = violations(analysis, options.spec)
            result.warnings.append(f"the drive's scheduled controller's gain x{factor:.3f} after Tustin to meet the spec on the data")
    return ScheduledDesign(fixed, result, drive, analysis, problems)

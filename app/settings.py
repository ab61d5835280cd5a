"""The dashboard's design settings: a :class:`~fjrtune.solver.specs.Spec` plus the UI's choices,
and the ranges of the controls that set them.

:class:`TuneSettings` takes its spec fields (names, defaults, checks) from ``Spec`` itself, so a
field added there is a setting here; :data:`SPEC_CONTROLS` says how each one is shown (label,
range, step, and the log10 scale of alpha and K).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Callable, Literal

from fjrtune.solver.frf import FRFData
from fjrtune.solver.limits import MAX_ORDER
from fjrtune.solver.methods import DRIVE_TS_S, METHODS, Method
from fjrtune.solver.specs import Spec

from .datasets import is_bundled

Schedule = Literal["off", "affine", "quadratic"]
# The schedule control's choices and the polynomial degree in theta each designs (issue 21).
SCHEDULE_DEGREES: dict[str, int] = {"off": 0, "affine": 1, "quadratic": 2}


@dataclass(frozen=True)
class TuneSettings(Spec):
    """Everything a design depends on besides the data: the spec and the controller structure.

    The spec fields (``gm``, ``pm_deg``, ``mt``, ``alpha``, ``n``, ``tau_s``, ``stiffness``) are
    :class:`~fjrtune.solver.specs.Spec`'s, with its defaults and checks (ValueError with the reason
    for impossible values); :meth:`spec` gives them as a plain ``Spec``.

    Parameters
    ----------
    order : int
        Controller order (numerator and denominator).
    integrator : bool
        Fix an integrator in the controller.
    method : {"fjrtune", "model", "heuristic"}
        Design method of the active design.
    compare : bool
        Also design the two baselines and overlay them.
    closed : bool
        Design on the joint's effective plant (the matrix data with the other joints closed,
        :mod:`.effective`) instead of its own FRF.
    schedule : {"off", "affine", "quadratic"}
        Gain scheduling on theta (:func:`fjrtune.solver.scheduled_design.design_scheduled` of
        degree 1 or 2 on the joint's own FRF); "off": one fixed controller.
    """

    order: int = 2
    integrator: bool = False
    method: Method = "fjrtune"
    compare: bool = False
    closed: bool = False
    schedule: Schedule = "off"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} must be one of {', '.join(METHODS)}")
        if self.schedule not in SCHEDULE_DEGREES:
            raise ValueError(f"schedule {self.schedule!r} must be one of {', '.join(SCHEDULE_DEGREES)}")
        if self.schedule != "off" and self.method != "fjrtune":
            raise ValueError(f"a gain schedule is fjrtune's synthesis; method {self.method!r} has none (set schedule off)")
        if self.schedule != "off" and self.closed:
            # the schedule's theta is the joint's own configurations' (the FRF's theta column)
            raise ValueError("a gain schedule is designed on the joint's own FRF: turn 'other joints closed' off first")
        # the dashboard designs a controller with dynamics (order >= 1), up to the solver's limit
        if int(self.order) != self.order or not 1 <= self.order <= MAX_ORDER:
            raise ValueError(f"controller order {self.order} must be an integer from 1 to {MAX_ORDER}")

    @property
    def schedule_degree(self) -> int:
        """The schedule's polynomial degree in theta (0: off)."""
        return SCHEDULE_DEGREES[self.schedule]

    def spec(self) -> Spec:
        """The specification alone."""
        return Spec(**{f.name: getattr(self, f.name) for f in fields(Spec)})

    def with_spec(self, spec: Spec) -> "TuneSettings":
        """These settings with ``spec``'s fields (the structure and choices kept)."""
        return replace(self, **{f.name: getattr(spec, f.name) for f in fields(Spec)})

    def options(self, method: Method | None = None, min_zero_hz: float | None = None) -> Any:
        """The solver's ``DesignOptions`` for ``method`` (default: the active one), with the
        controller zeros' floor ``min_zero_hz`` (default: the solver's, a decade below the data)."""
        from fjrtune.solver.design import DesignOptions

        method = method or self.method
        spec = self.spec()
        if method != "fjrtune":
            # the baselines keep their own rules: no stiffness bound (as the arm's defaults,
            # fjrtune.robot.controllers.robot_options); their tables still show what they reach
            spec = replace(spec, stiffness=0.0)
        return DesignOptions(
            spec=spec, order=int(self.order), integrator=bool(self.integrator), discrete=False,
            ts_s=DRIVE_TS_S, method=method, min_zero_hz=min_zero_hz,
        )

    def design_key(self, method: Method) -> tuple:
        """What a design with ``method`` depends on (the compare flag does not count)."""
        return (method, self.options(method).spec, int(self.order), bool(self.integrator))


# The grids of the alpha, stiffness and tau controls (alpha and the stiffness K on log10 scales,
# leftmost: off). K's first step above off is 10 ** -0.99 = 0.10 Nm/rad, its top 1e5.
ALPHA_LOG10_STEP = 0.01
ALPHA_OFF_LOG10 = -6.0
STIFFNESS_LOG10_STEP = 0.01
STIFFNESS_OFF_LOG10 = -1.0
STIFFNESS_MAX_LOG10 = 5.0
TAU_STEP_S = 0.0005


def alpha_to_control(alpha: float) -> float:
    """The alpha control's value (log10 alpha; ``ALPHA_OFF_LOG10`` for 0, the bound off)."""
    return ALPHA_OFF_LOG10 if alpha <= 0 else round(math.log10(alpha), 6)


def alpha_from_control(value: float) -> float:
    """alpha for the control's value (inverse of :func:`alpha_to_control`: exact on its grid).

    Raises
    ------
    ValueError
        For a value above the control's top (0: alpha = 1) or not a number, which only a page
        other than the dashboard's can send (10 ** 400 would overflow).
    """
    value = float(value)
    if value <= ALPHA_OFF_LOG10 + 1e-9:
        return 0.0
    if not value <= 0.0:
        raise ValueError(f"log10 alpha = {value:g} is outside the control's range {ALPHA_OFF_LOG10:g} (off) to 0 (alpha = 1)")
    return 10.0 ** round(value, 6)


def stiffness_to_control(stiffness: float) -> float:
    """The stiffness control's value: log10 K (K in Nm/rad), ``STIFFNESS_OFF_LOG10`` for 0 (the bound off).

    Raises
    ------
    ValueError
        For a K the control cannot show: negative or not a number, at or below 10 **
        ``STIFFNESS_OFF_LOG10`` (it would read as off) or above 10 ** ``STIFFNESS_MAX_LOG10``.
    """
    stiffness = float(stiffness)
    if stiffness == 0.0:
        return STIFFNESS_OFF_LOG10
    if not stiffness > 0.0:
        raise ValueError(f"stiffness K = {stiffness:g} Nm/rad must be >= 0 (0: off)")
    value = round(math.log10(stiffness), 6)
    if not STIFFNESS_OFF_LOG10 < value <= STIFFNESS_MAX_LOG10:
        raise ValueError(f"stiffness K = {stiffness:g} Nm/rad is outside the control's range "
                         f"10^{STIFFNESS_OFF_LOG10:g} (off) to 10^{STIFFNESS_MAX_LOG10:g} Nm/rad")
    return value


def stiffness_from_control(value: float) -> float:
    """K (Nm/rad) for the stiffness control's value (inverse of :func:`stiffness_to_control`:
    exact on its grid); 0 (off) at its leftmost position.

    Raises
    ------
    ValueError
        For a value below the control's off position, above its top (5: K = 1e5 Nm/rad) or not a
        number, which only a page other than the dashboard's can send.
    """
    value = float(value)
    grid = round(value, 6) if math.isfinite(value) else value  # the page's float noise off the grid
    if grid == STIFFNESS_OFF_LOG10:
        return 0.0
    if not STIFFNESS_OFF_LOG10 < grid <= STIFFNESS_MAX_LOG10:
        raise ValueError(f"log10 K = {value:g} is outside the control's range {STIFFNESS_OFF_LOG10:g} (off) "
                         f"to {STIFFNESS_MAX_LOG10:g} (K = 1e5 Nm/rad)")
    return 10.0 ** grid


@dataclass(frozen=True)
class SpecControl:
    """How one of the spec's fields is shown: a slider.

    Attributes
    ----------
    field : str
        The :class:`~fjrtune.solver.specs.Spec` field it sets.
    attr : str
        The session's attribute holding the slider's handle.
    label, hint : str
    min, max, step : float
        The slider's range and step, in the control's units (log10 for alpha and K).
    marks : tuple of (value, label), optional
    to_control, from_control : callable
        The field's value to the slider's and back (identity but for the log10 scales).
    """

    field: str
    attr: str
    label: str
    min: float
    max: float
    step: float
    hint: str
    marks: tuple | None = None
    to_control: Callable[[Any], Any] = lambda value: value
    from_control: Callable[[Any], Any] = float


def _count(value: float) -> int:
    """A count control's value as the integer it shows."""
    return int(round(value))


# In the order the Specification folder shows them.
SPEC_CONTROLS: tuple[SpecControl, ...] = (
    SpecControl("gm", "gm", "g_m", 1.1, 4.0, 0.05, "gain margin (linear)"),
    SpecControl("pm_deg", "pm", "φ_m", 5.0, 60.0, 0.5, "phase margin (deg)"),
    SpecControl("mt", "mt", "M_t", 1.05, 3.0, 0.05, "bound on |T|"),
    SpecControl("alpha", "alpha", "log₁₀ α", ALPHA_OFF_LOG10, 0.0, ALPHA_LOG10_STEP,
                "bound |α U| <= 1 on the control effort (rad/Nm); leftmost: off. The bundled arm starts at "
                "10 mrad / the drive's torque limit",
                ((ALPHA_OFF_LOG10, "off"), (-4.0, "1e-4"), (-2.0, "0.01"), (0.0, "1")), alpha_to_control, alpha_from_control),
    SpecControl("stiffness", "stiffness", "log₁₀ K [Nm/rad]", STIFFNESS_OFF_LOG10, STIFFNESS_MAX_LOG10, STIFFNESS_LOG10_STEP,
                "dynamic stiffness: bound |G S| <= 1/K, the joint deflects at most 1/K rad per Nm of load torque "
                "at any frequency; leftmost: off",
                ((STIFFNESS_OFF_LOG10, "off"), (0.0, "1"), (2.0, "100"), (4.0, "1e4"), (STIFFNESS_MAX_LOG10, "1e5")),
                stiffness_to_control, stiffness_from_control),
    SpecControl("n", "n", "n", 0, 4, 1, "roll-off order of W_T", from_control=_count),
    SpecControl("tau_s", "tau", "τ", 0.0, 0.02, TAU_STEP_S, "W_T time constant (s)"),
)
# The controller structure's order control offers these (the solver allows up to MAX_ORDER).
ORDER_MIN, ORDER_MAX = 1, 4


def _stiffness_on_grid(stiffness: float) -> float:
    """K on the stiffness control's grid: the step at or below it, so that the controllers designed
    for K meet it too (0 stays off; a K off the control's scale goes to its end)."""
    if stiffness <= 0:
        return 0.0
    steps = math.floor(math.log10(stiffness) / STIFFNESS_LOG10_STEP + 1e-9)
    lo, hi = round(STIFFNESS_OFF_LOG10 / STIFFNESS_LOG10_STEP) + 1, round(STIFFNESS_MAX_LOG10 / STIFFNESS_LOG10_STEP)
    return stiffness_from_control(round(min(max(steps, lo), hi) * STIFFNESS_LOG10_STEP, 6))


def default_settings(joint: int, frf: FRFData) -> TuneSettings:
    """The settings a tab starts with, and Reset spec returns to, for ``joint``'s data ``frf``.

    For the bundled arm (:func:`~fjrtune.app.datasets.is_bundled`) the robot's default spec
    (:func:`fjrtune.robot.controllers.robot_spec`: alpha from the drive's torque limit, the
    roll-off of T from 40 Hz, the dynamic stiffness K the drumming asks), on the controls' grids
    (alpha to 0.01 in log10, tau to 0.5 ms, K to the 0.01-in-log10 step at or below it), so that a
    tab designs for the spec the arm's default controllers meet; for other data the margins alone
    (alpha, K and the roll-off off: nothing is known of its drive).
    """
    if not is_bundled(frf):
        return TuneSettings()
    from fjrtune.robot.controllers import robot_spec

    spec = robot_spec(joint)
    on_grid = replace(spec, alpha=alpha_from_control(round(math.log10(spec.alpha), 2)),
                      tau_s=round(spec.tau_s / TAU_STEP_S) * TAU_STEP_S, stiffness=_stiffness_on_grid(spec.stiffness))
    return TuneSettings().with_spec(on_grid)

"""Multi-loop design: the n joint loops of a robot designed one at a time on its matrix FRF data.

A joint's own FRF is measured while the other joints are held by stiff loops; once the tuned
loops close together, joint j sees another plant, its *effective plant* with the other joints'
controllers closed (:func:`fjrtune.solver.coupled.effective_plants`). This module designs on
that plant, for any n x n FRF matrix (:class:`~fjrtune.solver.frf_matrix.FRFMatrixData`, torques
-> angles); joint ``j`` (1-based) is row and column ``j - 1``, named ``matrix.labels[j - 1]``.

- :func:`effective_frf` joint j's effective plant on every configuration, as FRF data to design on.
- :func:`design_coupled` sequential loop closing:

  1. the start: given designs (``initial``), else open loops: then sweep 1 closes the joints one
     after the other, each designed with the joints before it closed and the ones after it open;
  2. a sweep redesigns each joint with :func:`fjrtune.solver.design.design` on its effective
     plant with the other loops closed at their current designs (skipped when those loops closed
     together are unstable, or when its plant has not moved by ``CHANGE_TOL``);
  3. the redesign and the current design are both checked on the new effective plant (gain
     backed off, :func:`fjrtune.solver.initial.back_off`, until the spec holds there) and the one
     with the higher zeta stays;
  4. until a sweep changes no controller's response by more than ``CHANGE_TOL`` (relative, on
     the design band), at most ``MAX_SWEEPS`` sweeps.

- :func:`carried_over` and :func:`better_on`: a design moved to other data, and step 3 for one joint.
- :func:`check_controllers` a set of joint controllers closed together on the matrix data;
  gain-scheduled ones (:class:`~fjrtune.solver.scheduled.ScheduledController`) frozen at each
  configuration's theta (:func:`frozen_controllers`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping, Sequence

import numpy as np

from . import coupled
from .analysis import analyze
from .cancel import CancelToken
from .controller import Controller
from .design import Design, DesignOptions, band_limited, design, violations
from .frf import FRFConfig, FRFData
from .frf_matrix import FRFMatrixData
from .initial import back_off
from .scheduled import ScheduledController
from ._model_fit import rigid_body_estimate
from ._spec_check import zeta_rad_s
from .specs import Spec

MAX_SWEEPS = 6
CHANGE_TOL = 0.02


def loop_responses(matrix: FRFMatrixData, controllers: Mapping[int, Controller | ScheduledController],
                   thetas: np.ndarray | None = None) -> list[np.ndarray]:
    """Every joint's controller response on the lines of each configuration.

    Parameters
    ----------
    matrix : FRFMatrixData
    controllers : mapping joint -> Controller or ScheduledController
        Joints 1..n; a joint without one has its loop open (response 0). A scheduled one is
        frozen at each configuration's theta, clamped to its verified range
        (:func:`frozen_controllers`): the controller its drive runs there.
    thetas : ndarray (P, n), optional
        Each configuration's scheduling values, for scheduled joints; default the data's theta
        columns (:func:`matrix_thetas`). Not used without scheduled joints.

    Returns
    -------
    list of ndarray (K, n), complex
        One per configuration, ``c[k, j - 1]`` joint j's response at line k (Nm/rad).

    Raises
    ------
    ValueError
        With a scheduled joint, when a configuration has no theta (and none is given), or
        ``thetas`` is not (P, n).
    """
    n = matrix.size
    if any(isinstance(c, ScheduledController) for c in controllers.values()):
        thetas = matrix_thetas(matrix) if thetas is None else np.asarray(thetas, dtype=float)
        if thetas.shape != (len(matrix.configs), n):
            raise ValueError(f"thetas of shape {thetas.shape} for {len(matrix.configs)} configurations of {n} joints; "
                             f"expected ({len(matrix.configs)}, {n})")
        per_config = [frozen_controllers(controllers, theta) for theta in thetas]
    else:
        per_config = [controllers] * len(matrix.configs)  # the fixed path, as it always was
    out = []
    for cfg, frozen in zip(matrix.configs, per_config):
        w = 2 * np.pi * np.asarray(cfg.freq_hz, dtype=float)
        out.append(np.stack([frozen[j].evaluate(w) if j in frozen else np.zeros(w.size, complex)
                             for j in range(1, n + 1)], axis=1))
    return out


def effective_frf(matrix: FRFMatrixData, joint: int, c: Sequence[np.ndarray], f_min_hz: float,
                  ts_s: float | None = None, with_poses: bool = False) -> FRFData:
    """Joint ``joint``'s effective plant on every configuration: its FRF with the other loops closed.

    Parameters
    ----------
    matrix : FRFMatrixData
        ``response[k, out, in]``, torques -> angles (rad/Nm).
    joint : int
        The joint (1-based).
    c : sequence of ndarray (K, n)
        Per configuration, every joint's controller response on its lines (:func:`loop_responses`);
        joint ``joint``'s own column is not used (its loop is the one left open).
    f_min_hz : float
        Lowest frequency kept (the design band starts there).
    ts_s : float, optional
        The drive's sample time, recorded in the metadata as ``ts_s``.
    with_poses : bool
        Put each configuration's pose in the metadata as ``pose.<name>`` (the layout of a
        single-joint file), for a viewer that shows the configuration.

    Returns
    -------
    FRFData
        One configuration per matrix configuration (same names), lines from ``f_min_hz`` up, and
        each configuration's ``theta`` the rigid-body inertia of the effective plant.
    """
    freqs, responses, thetas = [], [], []
    for cfg, ck in zip(matrix.configs, c):
        g = coupled.effective_plants(cfg.response, ck)[:, joint - 1]
        band = cfg.freq_hz >= f_min_hz
        freqs.append(cfg.freq_hz[band])
        responses.append(g[band])
        # theta: the rigid-body inertia the joint sees with the other loops closed (kg m^2)
        thetas.append(float(rigid_body_estimate(FRFConfig(cfg.name, freqs[-1], responses[-1]))[0]))
    label = matrix.labels[joint - 1]
    metadata = {"joint": label, "units": "rad/Nm"}
    if ts_s is not None:
        metadata["ts_s"] = repr(float(ts_s))
    metadata |= {"input": "commanded motor torque", "output": "link angle",
                 "theta": "rigid-body inertia of the effective plant in kg m^2"}
    if with_poses:
        metadata |= {f"pose.{cfg.name}": " ".join(repr(v) for v in cfg.pose.tolist())
                     for cfg in matrix.configs if cfg.pose is not None}
    return FRFData.from_arrays(freqs, responses, names=matrix.names, thetas=thetas, metadata=metadata,
                               source=f"joint {label} effective plant ({matrix.source or 'matrix data'})")


def frozen_controllers(controllers: Mapping[int, Controller | ScheduledController], theta: np.ndarray) -> dict[int, Controller]:
    """Each joint's controller at one configuration: a scheduled one frozen at ``theta[j - 1]``
    clamped to its verified range (what a drive running the schedule does there), a fixed one as
    it is.

    Parameters
    ----------
    controllers : mapping joint -> Controller or ScheduledController
    theta : ndarray (n,)
        The configuration's scheduling value of every joint (joint j at ``theta[j - 1]``).
    """
    out = {}
    for j, c in controllers.items():
        if isinstance(c, ScheduledController):
            lo, hi = c.theta_range
            c = c.at(min(max(float(theta[j - 1]), lo), hi))
        out[j] = c
    return out


def matrix_thetas(matrix: FRFMatrixData) -> np.ndarray:
    """Each configuration's theta column, (P, n) (a scheduled joint is frozen at its own).

    Raises
    ------
    ValueError
        For a configuration without one: give the thetas to :func:`check_controllers`.
    """
    missing = [cfg.name for cfg in matrix.configs if cfg.theta is None]
    if missing:
        raise ValueError(f"FRF matrix configuration(s) {', '.join(repr(m) for m in missing[:5])} have no theta: a scheduled "
                         "joint cannot be frozen there; give each configuration's theta")
    return np.array([cfg.theta for cfg in matrix.configs], dtype=float)


def check_controllers(matrix: FRFMatrixData, controllers: Mapping[int, Controller | ScheduledController],
                      specs: Sequence[Spec | None] | None = None, cancel: CancelToken | None = None,
                      thetas: np.ndarray | None = None) -> coupled.CoupledCheck:
    """A set of joint controllers (joint -> discrete controller, joints 1..n) closed together on
    ``matrix``: :func:`fjrtune.solver.coupled.check_decentralized` in joint order.

    Parameters
    ----------
    matrix : FRFMatrixData
    controllers : mapping joint -> Controller or ScheduledController
        A scheduled joint is frozen at each configuration's theta (:func:`frozen_controllers`):
        each configuration is checked with the controllers the drives run there.
    specs : sequence of Spec or None, optional
        Each loop's spec (for its margin-circle distance).
    cancel : CancelToken, optional
        Stops the check between configurations.
    thetas : ndarray (P, n), optional
        Each configuration's scheduling values, for scheduled joints; default the data's theta
        columns (:func:`matrix_thetas`). Not used without scheduled joints.
    """
    n = matrix.size
    source = matrix.source or "matrix data"
    if not any(isinstance(c, ScheduledController) for c in controllers.values()):
        return coupled.check_decentralized(matrix.configs, [controllers[j] for j in range(1, n + 1)], specs,
                                           labels=matrix.labels, source=source, cancel=cancel)
    thetas = matrix_thetas(matrix) if thetas is None else np.asarray(thetas, dtype=float)
    if thetas.shape != (len(matrix.configs), n):
        raise ValueError(f"thetas of shape {thetas.shape} for {len(matrix.configs)} configurations of {n} joints; "
                         f"expected ({len(matrix.configs)}, {n})")
    configs, ts = [], None
    for cfg, theta in zip(matrix.configs, thetas):
        frozen = frozen_controllers(controllers, theta)
        part = coupled.check_decentralized((cfg,), [frozen[j] for j in range(1, n + 1)], specs, labels=matrix.labels,
                                           source=source, cancel=cancel)
        configs += part.configs
        ts = part.ts_s
    return coupled.CoupledCheck(list(matrix.labels), configs, ts, source)


@dataclass
class CoupledDesign:
    """The joints' controllers from sequential loop closing, and how the procedure went.

    Attributes
    ----------
    method : str
    designs : dict joint -> Design
        The last design of every designed joint (on its effective plant).
    controllers : dict joint -> Controller
        The discrete controllers of all joints (designed and fixed).
    sweep_changes : list of float
        Per sweep, the largest relative change of a controller's response on the design band.
    converged : bool
        The last sweep changed no controller by more than ``CHANGE_TOL``.
    check : CoupledCheck
        :func:`check_controllers` of the result on the whole band.
    source : str
    seconds : float
    notes : list of str
    """

    method: str
    designs: dict[int, Design]
    controllers: dict[int, Controller]
    sweep_changes: list[float]
    converged: bool
    check: coupled.CoupledCheck
    source: str
    seconds: float
    notes: list[str] = field(default_factory=list)


def _response_change(new: Controller, old: Controller | None, omega_rad_s: np.ndarray) -> float:
    if old is None:
        return math.inf
    return float(np.max(np.abs(new.evaluate(omega_rad_s) / old.evaluate(omega_rad_s) - 1.0)))


def _zeta_rad_s(analysis: Sequence) -> float:
    """The sensitivity crossover achieved on the data lines (without the extension below them,
    so that designs on effective plants of different low ends compare alike)."""
    return min(zeta_rad_s(2 * np.pi * a.freq_hz, 1.0, a.L) for a in analysis)


def _meeting_spec(d: Design, controller: Controller, frf: FRFData) -> Design | None:
    """``d`` running ``controller``, gain backed off until it meets its spec on the effective plant
    ``frf`` (the check on the data every method's design gets); None when no step does."""
    spec = d.options.spec
    tried: dict[float, tuple[Controller, list]] = {}

    def meets(factors: np.ndarray) -> list[bool]:
        f = float(factors[0])
        c = controller if f == 1.0 else controller.scaled(f)
        tried[f] = (c, analyze(c, frf, spec))
        return [not violations(tried[f][1], spec)]

    factor = back_off(meets)
    if factor is None:
        return None
    controller, a = tried[factor]
    note = f"; gain x{factor:.3f} to meet the spec on the effective plant" if factor != 1.0 else ""
    return replace(d, discrete=controller, discrete_analysis=a, discrete_violations=[],
                   discrete_gain_factor=d.discrete_gain_factor * factor, notes=d.notes + note)


def carried_over(d: Design, frf: FRFData, options: DesignOptions) -> Design | None:
    """Design ``d``'s controller on other data ``frf`` with ``options``' spec, as a design of its own.

    The gain of both the designed and the drive's controller is backed off until the drive's
    controller meets the spec on ``frf`` (the check every method's design gets); the
    analyses, zeta and violations are ``frf``'s. None when no step meets the spec. The dashboard
    offers a joint's coupled-aware default this way next to its redesign on the effective plant
    (:func:`better_on`).
    """
    discrete_frf = frf if options.discrete else band_limited(frf, options.ts_s)
    checked = _meeting_spec(replace(d, options=options), d.discrete, discrete_frf)
    if checked is None:
        return None
    factor = checked.discrete_gain_factor / d.discrete_gain_factor
    controller = Controller(d.controller.num * factor, d.controller.den, d.controller.ts_s)
    analysis = analyze(controller, frf, options.spec)
    note = (f"carried over from {d.frf.source or 'other data'}"
            + (f", gain x{factor:.3f} to meet the spec here" if factor != 1.0 else ", meets the spec here as designed"))
    return replace(checked, frf=frf, controller=controller, analysis=analysis, zeta_rad_s=_zeta_rad_s(analysis), synthesis=None,
                   violations=violations(analysis, options.spec), seconds=0.0, notes=f"{note}; {d.notes}" if d.notes else note)


def better_on(new: Design, incumbent: Design | None, frf: FRFData) -> tuple[Design, bool]:
    """Step 3 of the loop closing (module docstring) for one joint: ``new``, designed on ``frf``,
    or ``incumbent`` carried over to ``frf`` (:func:`carried_over`, with ``new``'s options),
    whichever reaches the higher zeta with its drive's controller meeting the spec.
    Returns the design and whether it is the incumbent."""
    if incumbent is None:
        return new, False
    kept = carried_over(incumbent, frf, new.options)  # its drive's controller meets the spec, or None
    if kept is None:
        return new, False
    if new.discrete_violations or _zeta_rad_s(kept.discrete_analysis) > _zeta_rad_s(new.discrete_analysis):
        return replace(kept, seconds=new.seconds), True  # the time it took here: the redesign's
    return new, False


def _choose(current: Design | None, new: Design, frf: FRFData) -> tuple[Design, str]:
    """The better of the redesign and the current design on the joint's effective plant ``frf``.

    Both are checked on the data (gain backed off until the spec holds there); of those that
    meet the spec the one with the higher zeta (the objective every method is judged by) stays.
    Returns the design and, when the current one stays, why.
    """
    candidates = [(new, "")]
    if current is not None:
        candidates.append((current, "the current design reaches a higher zeta on the new effective plant"))
    checked = [(_meeting_spec(d, d.discrete, frf), why) for d, why in candidates]
    checked = [(d, why) for d, why in checked if d is not None]
    if not checked:
        return new, ""
    return max(checked, key=lambda x: (_zeta_rad_s(x[0].discrete_analysis), x[1] == ""))


@dataclass
class _LoopClosing:
    """The state of one sequential loop closing (:func:`design_coupled`)."""

    matrix: FRFMatrixData
    options: dict[int, DesignOptions]
    method: str
    f_min_hz: float
    tol: float
    progress: Callable[[str], None] | None
    designs: dict[int, Design]
    controllers: dict[int, Controller]
    notes: list[str] = field(default_factory=list)
    plants: dict[int, np.ndarray] = field(default_factory=dict)

    def others_unstable(self, j: int) -> list[int]:
        """Per configuration, the unstable poles of the other loops closed together without ``j``."""
        current = [self.controllers.get(k) for k in range(1, self.matrix.size + 1)]
        return [coupled.others_unstable_poles(cfg.freq_hz, cfg.response, current, j - 1) for cfg in self.matrix.configs]

    def redesign(self, j: int, sweep: int, check_others: bool, band: np.ndarray) -> float:
        """Joint ``j``'s step of sweep ``sweep`` (0-based): the change of its controller on ``band``
        (0 when it keeps its design)."""
        c = loop_responses(self.matrix, self.controllers)
        if check_others:
            others = self.others_unstable(j)
            if any(others):
                self.notes.append(f"sweep {sweep + 1}: joint {j} kept its design: the other loops closed without it "
                                  f"have unstable poles on configuration(s) "
                                  f"{', '.join(cfg.name for cfg, p in zip(self.matrix.configs, others) if p)}")
                return 0.0
        frf = effective_frf(self.matrix, j, c, self.f_min_hz, self.options[j].ts_s)
        plant = np.concatenate([cf.response for cf in frf.configs])
        if j in self.plants and np.max(np.abs(plant / self.plants[j] - 1.0)) <= self.tol:
            return 0.0  # its plant has not moved since its last design: the design would not either
        self.plants[j] = plant
        d = self.design(j, sweep, frf)
        if d is None:
            return 0.0
        d, kept = _choose(self.designs.get(j), d, frf)
        if self.progress is not None:
            self.progress(f"sweep {sweep + 1}, joint {j}: {self.method} on its effective plant, zeta "
                          f"{_zeta_rad_s(d.discrete_analysis):.3g} rad/s{'; ' + kept if kept else ''}")
        change = _response_change(d.discrete, self.controllers.get(j), band)
        self.controllers[j] = d.discrete
        self.designs[j] = d
        return change

    def design(self, j: int, sweep: int, frf: FRFData) -> Design | None:
        """Joint ``j``'s redesign on ``frf``; None when it fails and the joint keeps its controller."""
        try:
            # later sweeps start the synthesis from the joint's last design (the data moved a little);
            # where that does not stabilize its new effective plant, from the automatic start
            try:
                return design(frf, self.options[j], initial=self.designs[j].controller if j in self.designs else None)
            except ValueError:
                if j not in self.designs:
                    raise
                return design(frf, self.options[j])
        except ValueError as exc:
            if j in self.controllers:
                self.notes.append(f"sweep {sweep + 1}: joint {j} kept its design, the redesign failed: {exc}")
                return None
            raise ValueError(f"joint {j}, method {self.method}, sweep {sweep + 1} of the coupled design: {exc}") from None


def design_coupled(matrix: FRFMatrixData, options: DesignOptions | Mapping[int, DesignOptions],
                   joints: Sequence[int] | None = None, fixed: Mapping[int, Controller] | None = None,
                   f_min_hz: float = 0.0, max_sweeps: int = MAX_SWEEPS, tol: float = CHANGE_TOL,
                   initial: Mapping[int, Design] | None = None,
                   progress: Callable[[str], None] | None = None) -> CoupledDesign:
    """Sequential loop closing on matrix data (see the module docstring).

    Parameters
    ----------
    matrix : FRFMatrixData
        n x n, torques -> angles; joint j is row and column j - 1.
    options : DesignOptions, or mapping joint -> DesignOptions
        Per joint, the same for every method (one method for all joints).
    joints : sequence of int, optional
        The joints to design (1-based); default all n.
    fixed : mapping joint -> Controller, optional
        Discrete controllers of the joints not designed (they stay closed throughout).
    f_min_hz : float
        Lowest frequency of the design band (the final check uses the whole band).
    max_sweeps, tol : int, float
        At most this many sweeps; converged when a sweep changes no controller by more than ``tol``.
    initial : mapping joint -> Design, optional
        Designs the joints start from (their discrete controllers are closed in the first sweep;
        default: open until the joint is designed).
    progress : callable, optional
        Told a line of text after each joint's design.

    Returns
    -------
    CoupledDesign

    Raises
    ------
    ValueError
        When a joint's design fails (the message names the joint, the method and the sweep), or
        the joints not designed have no fixed controller.
    """
    t0 = time.perf_counter()
    everyone = range(1, matrix.size + 1)
    per_joint = dict(options) if isinstance(options, Mapping) else {j: options for j in everyone}
    methods = {o.method for o in per_joint.values()}
    if len(methods) != 1:
        raise ValueError(f"one method for all joints, got {sorted(methods)}")
    fixed = dict(fixed or {})
    joints = list(everyone) if joints is None else [int(j) for j in joints]
    missing = [j for j in everyone if j not in joints and j not in fixed]
    if missing:
        raise ValueError(f"joints {missing} are neither designed nor given a controller")
    band = 2 * np.pi * np.asarray(matrix.configs[0].freq_hz)
    band = band[band >= 2 * np.pi * f_min_hz]
    designs = {j: d for j, d in (initial or {}).items() if j in joints}
    run = _LoopClosing(matrix, per_joint, methods.pop(), f_min_hz, tol, progress, designs,
                       {**{j: d.discrete for j, d in designs.items()}, **fixed})
    changes: list[float] = []
    for sweep in range(max_sweeps):
        changes.append(max([0.0] + [run.redesign(j, sweep, bool(sweep or initial), band) for j in joints]))
        if changes[-1] <= tol:
            break
    else:
        run.notes.append(f"not converged after {max_sweeps} sweeps: the last changed a controller by {changes[-1]:.1%}")
    check = check_controllers(matrix, run.controllers, [per_joint[j].spec if j in per_joint else None for j in everyone])
    return CoupledDesign(run.method, run.designs, run.controllers, changes, changes[-1] <= tol, check,
                         matrix.source or "matrix data", time.perf_counter() - t0, run.notes)

"""Coupled-aware design of the arm's joint controllers, and its check on the linearized arm.

Each joint's SISO FRF is measured while the other joints are held by stiff motor-side loops; once
the seven tuned loops close together, joint j sees another plant: its effective plant with the
other joints' controllers closed (METHOD.md, "Several joints together"). Sequential loop closing
on the 7 x 7 FRF matrix (:func:`design_coupled`):

1. the start: given designs (``initial``; the robot passes each method's SISO designs when they
   are stable together on the matrix data, :func:`fjrtune.robot.controllers.design_arm`), else
   open loops: then sweep 1 closes the joints one after the other, each designed with the joints
   before it closed and the ones after it open (every step stable by construction);
2. a sweep redesigns each joint, with :func:`fjrtune.solver.design.design` and the method asked
   for, on its effective plant with the six others closed at their current designs (skipped when
   those six closed together are unstable, or when its plant has not moved by ``CHANGE_TOL``);
3. the redesign and the current design are both verified on the new effective plant (gain lowered
   in 3 % steps until the spec holds there) and the one with the higher zeta stays;
4. until a sweep changes no controller's response by more than ``CHANGE_TOL`` (relative, on the
   design band), at most ``MAX_SWEEPS`` sweeps.

Every method (fjrtune, model, heuristic) goes through the same procedure with the same options.
The design band starts at ``DESIGN_BAND_MIN_HZ``: the synthesis keeps the controller's zeros and
poles inside the data it is given, and a closed loop has a slow pole next to a low controller
zero, so starting the band at 0.5 Hz (3.1 rad/s) keeps fjrtune's modes faster than
``MIN_DECAY_1_S``. The verification uses the whole band.

The matrix data is the measured ``static_data/frf/matrix.csv`` when it exists, else the
linearized arm's FRF matrix at poses of the drumming task
(:func:`design_poses`). :func:`task_pole_radii` checks a set of controllers on the linearized arm
at poses along the whole task (drive delay included).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from fjrtune.solver import coupled
from fjrtune.solver.controller import Controller
from fjrtune.solver.analysis import analyze
from fjrtune.solver.design import Design, DesignOptions, band_limited, design, violations
from fjrtune.solver.frf import FRFConfig, FRFData
from fjrtune.solver.model_fit import rigid_body_estimate

from .params import N_JOINTS, RobotParams, load_params

DESIGN_BAND_MIN_HZ = 0.5
MIN_DECAY_1_S = 2.0
MAX_SWEEPS = 6
CHANGE_TOL = 0.02
MATRIX_FILE = "matrix.csv"


@dataclass(frozen=True)
class MatrixConfig:
    """One configuration of 7 x 7 FRF data (the layout of ``FRFMatrixData.configs``).

    ``response[k, out, in]``: commanded motor torque ``in`` -> link angle ``out`` (rad/Nm).
    """

    name: str
    freq_hz: np.ndarray
    response: np.ndarray
    pose_rad: np.ndarray | None = None


def task_poses(transition_s: float = 0.4, step_s: float = 0.05, params: RobotParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Poses of the drumming task's reference every ``step_s``: (t_s (P,), q (P, 7))."""
    from .drumming import plan_drumming
    from .drums import load_drums
    from .model import build_arm

    params = params or load_params()
    plan = plan_drumming(build_arm(params), load_drums(), transition_s, params.ts_s)
    k = np.arange(0, plan.t_s.size, max(1, int(round(step_s / params.ts_s))))
    return plan.t_s[k], plan.q[k]


def design_poses(params: RobotParams | None = None) -> dict[str, np.ndarray]:
    """The configurations of the model's matrix data: each drum's approach pose and the middle
    of each move between drums (seven poses spanning the task)."""
    from .drumming import LEAD_IN_S, BEAT_S, plan_drumming
    from .drums import load_drums
    from .model import build_arm

    params = params or load_params()
    transition = 0.4
    plan = plan_drumming(build_arm(params), load_drums(), transition, params.ts_s)
    poses = {}
    t = LEAD_IN_S
    for i in range(len(plan.strikes) // 2):
        if i:
            poses[f"move{i}{i + 1}"] = plan.q[int(round((t + 0.5 * transition) / params.ts_s))]
            t += transition
        poses[f"D{i + 1}"] = plan.q[int(round(t / params.ts_s))]
        t += 2 * BEAT_S
    return poses


def model_freq_hz() -> np.ndarray:
    """The lines of the bundled SISO measurements (200 lines 0.1-100 Hz, dense at the low end)."""
    from .bundled import load_frf

    return load_frf(1).configs[0].freq_hz


def model_matrix(poses: Mapping[str, np.ndarray], freq_hz: np.ndarray | None = None,
                 params: RobotParams | None = None) -> list[MatrixConfig]:
    """The linearized arm's FRF matrix G at each pose, by default on the lines of the bundled
    measurements (:func:`model_freq_hz`): :func:`.coupled_measurement.model_frf_matrix` without
    Coulomb friction, the plant :func:`.linearize.closed_loop_poles` closes."""
    from .coupled_measurement import model_frf_matrix
    from .model import build_arm

    params = params or load_params()
    freq_hz = model_freq_hz() if freq_hz is None else np.asarray(freq_hz, dtype=float)
    arm = build_arm(params)
    return [MatrixConfig(name, freq_hz, model_frf_matrix(arm, params, q, freq_hz, coulomb=False)[:, :N_JOINTS],
                         np.asarray(q, float)) for name, q in poses.items()]


def matrix_path() -> Path:
    """Where the measured matrix is bundled: ``static_data/frf/matrix.csv``."""
    return Path(str(resources.files("fjrtune.static_data") / "frf" / MATRIX_FILE))


def default_matrix() -> tuple[list, str]:
    """The matrix data the robot's designs use, and where it comes from.

    The measured ``static_data/frf/matrix.csv`` when it is there (read with
    ``fjrtune.solver.frf_matrix.FRFMatrixData``), else the linearized arm at :func:`design_poses`.
    """
    path = matrix_path()
    if path.exists():
        try:
            from fjrtune.solver.frf_matrix import FRFMatrixData
        except ImportError:
            pass
        else:
            return list(FRFMatrixData.from_csv(path).configs), str(path.name)
    return model_matrix(design_poses()), "linearized arm at the drumming task's poses"


def effective_frf(configs: Sequence, joint: int, c: list[np.ndarray], f_min_hz: float, source: str) -> FRFData:
    """Joint ``joint``'s effective plant on every configuration: its FRF with the other loops closed.

    Parameters
    ----------
    configs : sequence
        Matrix configurations (``name``, ``freq_hz`` (K,), ``response`` (K, 7, 7), rad/Nm).
    joint : int
        The joint (1-based).
    c : list of ndarray (K, 7)
        Per configuration, every joint's controller response on its lines (Nm/rad); joint
        ``joint``'s own column is not used (its loop is the one left open).
    f_min_hz : float
        Lowest frequency kept (the design band starts there).
    source : str
        Where the matrix data came from; it goes into the result's ``source``.

    Returns
    -------
    FRFData
        One configuration per matrix configuration (same names), lines from ``f_min_hz`` up, and
        each configuration's ``theta`` the rigid-body inertia of the effective plant.
    """
    freqs, responses, thetas, names = [], [], [], []
    for cfg, ck in zip(configs, c):
        g = coupled.effective_plants(cfg.response, ck)[:, joint - 1]
        band = np.asarray(cfg.freq_hz) >= f_min_hz
        freqs.append(np.asarray(cfg.freq_hz)[band])
        responses.append(g[band])
        names.append(cfg.name)
        # theta: the rigid-body inertia the joint sees with the other loops closed (kg m^2)
        thetas.append(float(rigid_body_estimate(FRFConfig(cfg.name, freqs[-1], responses[-1]))[0]))
    return FRFData.from_arrays(freqs, responses, names=names, thetas=thetas,
                               metadata={"joint": str(joint), "units": "rad/Nm", "ts_s": "0.001",
                                         "input": "commanded motor torque", "output": "link angle",
                                         "theta": "rigid-body inertia of the effective plant in kg m^2"},
                               source=f"joint {joint} effective plant ({source})")


@dataclass
class CoupledDesign:
    """The arm's controllers from sequential loop closing, and how the procedure went.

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
        :func:`fjrtune.solver.coupled.check_decentralized` of the result on the whole band.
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
    """The sensitivity crossover achieved on the data: min over lines of w |1 + L|."""
    return float(min(np.min(2 * np.pi * a.freq_hz * np.abs(1.0 + a.L)) for a in analysis))


# Gain back-off of a redesign that misses the spec on its effective plant: 3 % steps, down to 10 %.
BACKOFF_FACTORS = 0.97 ** np.arange(1, 76)


def _back_off(controller: Controller, frf: FRFData, spec) -> tuple[Controller, float] | None:
    """The controller with its gain lowered in 3 % steps until it meets the spec on ``frf``
    (the verification on the data every method's design gets); None when no step does."""
    for factor in BACKOFF_FACTORS:
        c = Controller(controller.num * factor, controller.den, controller.ts_s)
        if not violations(analyze(c, frf, spec), spec):
            return c, float(factor)
    return None


def _verified(d: Design, controller: Controller, frf: FRFData) -> Design | None:
    """``d`` running ``controller``, gain lowered until it meets its spec on the effective plant
    ``frf`` (the verification on the data every method's design gets); None when no step does."""
    spec = d.options.spec
    a = analyze(controller, frf, spec)
    factor = 1.0
    if violations(a, spec):
        lowered = _back_off(controller, frf, spec)
        if lowered is None:
            return None
        controller, factor = lowered
        a = analyze(controller, frf, spec)
    note = f"; gain x{factor:.3f} to meet the spec on the effective plant" if factor != 1.0 else ""
    return replace(d, discrete=controller, discrete_analysis=a, discrete_violations=[],
                   discrete_gain_factor=d.discrete_gain_factor * factor, notes=d.notes + note)


def carried_over(d: Design, frf: FRFData, options: DesignOptions) -> Design | None:
    """Design ``d``'s controller on other data ``frf`` with ``options``' spec, as a design of its own.

    The gain of both the designed and the drive's controller is lowered in 3 % steps until the
    drive's controller meets the spec on ``frf`` (the verification every method's design gets);
    the analyses, zeta and violations are ``frf``'s. None when no step meets the spec. The
    dashboard offers a joint's coupled-aware default this way next to its redesign on the
    effective plant (:func:`better_on`).
    """
    # the drive's controller verified as every method's design is (_verified), against options' spec
    discrete_frf = frf if options.discrete else band_limited(frf, options.ts_s)
    verified = _verified(replace(d, options=options), d.discrete, discrete_frf)
    if verified is None:
        return None
    factor = verified.discrete_gain_factor / d.discrete_gain_factor
    controller = Controller(d.controller.num * factor, d.controller.den, d.controller.ts_s)
    analysis = analyze(controller, frf, options.spec)
    note = (f"carried over from {d.frf.source or 'other data'}"
            + (f", gain x{factor:.3f} to meet the spec here" if factor != 1.0 else ", meets the spec here as designed"))
    return replace(verified, frf=frf, controller=controller, analysis=analysis, zeta_rad_s=_zeta_rad_s(analysis), synthesis=None,
                   violations=violations(analysis, options.spec), seconds=0.0, notes=f"{note}; {d.notes}" if d.notes else note)


def better_on(new: Design, incumbent: Design | None, frf: FRFData) -> tuple[Design, bool]:
    """The dashboard's step 3 of the coupled procedure (module docstring): ``new``, designed on
    ``frf``, or ``incumbent`` carried over to ``frf`` (:func:`carried_over`, with ``new``'s
    options), whichever reaches the higher zeta with its drive's controller meeting the spec.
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

    Both are verified on the data (gain lowered in 3 % steps until the spec holds there); of those
    that meet the spec the one with the higher zeta (the objective every method is judged by)
    stays. Returns the design and, when the current one stays, why.
    """
    candidates = [(new, "")]
    if current is not None:
        candidates.append((current, "the current design reaches a higher zeta on the new effective plant"))
    verified = [(_verified(d, d.discrete, frf), why) for d, why in candidates]
    verified = [(d, why) for d, why in verified if d is not None]
    if not verified:
        return new, ""
    return max(verified, key=lambda x: (_zeta_rad_s(x[0].discrete_analysis), x[1] == ""))


def design_coupled(configs: Sequence, options: DesignOptions | Mapping[int, DesignOptions], joints: Sequence[int] = tuple(range(1, N_JOINTS + 1)),
                   fixed: Mapping[int, Controller] | None = None, f_min_hz: float = DESIGN_BAND_MIN_HZ,
                   max_sweeps: int = MAX_SWEEPS, tol: float = CHANGE_TOL, source: str = "matrix data",
                   initial: Mapping[int, Design] | None = None,
                   progress: Callable[[str], None] | None = None) -> CoupledDesign:
    """Sequential loop closing on matrix data (see the module docstring).

    Parameters
    ----------
    configs : sequence
        Matrix configurations (``name``, ``freq_hz``, ``response[k, out, in]``), n = 7.
    options : DesignOptions, or mapping joint -> DesignOptions
        Per joint (the spec's alpha follows each drive's torque limit), the same for every method.
    joints : sequence of int
        The joints to design (1-based).
    fixed : mapping joint -> Controller, optional
        Discrete controllers of the joints not designed (they stay closed throughout).
    f_min_hz : float
        Lowest frequency of the design band.
    initial : mapping joint -> Design, optional
        Designs the joints start from (their discrete controllers are closed in the first sweep;
        default: open until the joint is designed).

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
    per_joint = dict(options) if isinstance(options, Mapping) else {j: options for j in range(1, N_JOINTS + 1)}
    methods = {o.method for o in per_joint.values()}
    if len(methods) != 1:
        raise ValueError(f"one method for all joints, got {sorted(methods)}")
    method = methods.pop()
    configs = list(configs)
    fixed = dict(fixed or {})
    joints = [int(j) for j in joints]
    missing = [j for j in range(1, N_JOINTS + 1) if j not in joints and j not in fixed]
    if missing:
        raise ValueError(f"joints {missing} are neither designed nor given a controller")
    omegas = [2 * np.pi * np.asarray(cfg.freq_hz) for cfg in configs]
    band = 2 * np.pi * np.asarray(configs[0].freq_hz)
    band = band[band >= 2 * np.pi * f_min_hz]
    designs: dict[int, Design] = {j: d for j, d in (initial or {}).items() if j in joints}
    controllers: dict[int, Controller] = {**{j: d.discrete for j, d in designs.items()}, **fixed}
    changes: list[float] = []
    notes: list[str] = []
    plants: dict[int, np.ndarray] = {}

    def responses() -> list[np.ndarray]:
        return [np.stack([controllers[j].evaluate(w) if j in controllers else np.zeros(w.size, complex)
                          for j in range(1, N_JOINTS + 1)], axis=1) for w in omegas]

    converged = False
    for sweep in range(max_sweeps):
        change = 0.0
        for j in joints:
            c = responses()
            if sweep or initial:
                current = [controllers.get(k) for k in range(1, N_JOINTS + 1)]
                others = [coupled.others_unstable_poles(cfg.freq_hz, cfg.response, current, j - 1) for cfg in configs]
                if any(others):
                    notes.append(f"sweep {sweep + 1}: joint {j} kept its design: the other loops closed without it "
                                 f"have unstable poles on configuration(s) "
                                 f"{', '.join(cfg.name for cfg, p in zip(configs, others) if p)}")
                    continue
            frf = effective_frf(configs, j, c, f_min_hz, source)
            plant = np.concatenate([cf.response for cf in frf.configs])
            if j in plants and np.max(np.abs(plant / plants[j] - 1.0)) <= tol:
                continue  # its plant has not moved since its last design: the design would not either
            plants[j] = plant
            try:
                # later sweeps start the synthesis from the joint's last design (the data moved a little);
                # where that does not stabilize its new effective plant, from the automatic start
                try:
                    d = design(frf, per_joint[j], initial=designs[j].controller if j in designs else None)
                except ValueError:
                    if j not in designs:
                        raise
                    d = design(frf, per_joint[j])
            except ValueError as exc:
                if j in controllers:
                    notes.append(f"sweep {sweep + 1}: joint {j} kept its design, the redesign failed: {exc}")
                    continue
                raise ValueError(f"joint {j}, method {method}, sweep {sweep + 1} of the coupled design: {exc}") from None
            d, kept = _choose(designs.get(j), d, frf)
            if progress is not None:
                progress(f"sweep {sweep + 1}, joint {j}: {method} on its effective plant, zeta "
                         f"{_zeta_rad_s(d.discrete_analysis):.3g} rad/s{'; ' + kept if kept else ''}")
            change = max(change, _response_change(d.discrete, controllers.get(j), band))
            controllers[j] = d.discrete
            designs[j] = d
        changes.append(change)
        if change <= tol:
            converged = True
            break
    if not converged:
        notes.append(f"not converged after {max_sweeps} sweeps: the last changed a controller by {changes[-1]:.1%}")
    order = [controllers[j] for j in range(1, N_JOINTS + 1)]
    check = coupled.check_decentralized(configs, order, [per_joint[j].spec if j in per_joint else None for j in range(1, N_JOINTS + 1)],
                                        labels=[str(j) for j in range(1, N_JOINTS + 1)], source=source)
    return CoupledDesign(method, designs, controllers, changes, converged, check, source,
                         time.perf_counter() - t0, notes)


def task_pole_radii(controllers: Mapping[int, Controller], transition_s: float = 0.4, step_s: float = 0.05,
                    params: RobotParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Largest closed-loop pole radius of the linearized arm at poses along the drumming task.

    :func:`fjrtune.robot.linearize.closed_loop_poles` (drive delay and gravity compensation
    included, no Coulomb friction) at the task's reference every ``step_s``.

    Returns
    -------
    t_s : ndarray (P,)
    radius : ndarray (P,)
        max |z| of the closed-loop poles; <= exp(-MIN_DECAY_1_S ts) ~ 0.998 means every mode decays
        at MIN_DECAY_1_S or faster.
    """
    from .drumming import link_drives
    from .linearize import closed_loop_poles
    from .model import build_arm

    params = params or load_params()
    arm = build_arm(params)
    t, q = task_poses(transition_s, step_s, params)
    bank = link_drives(controllers)
    return t, np.array([np.max(np.abs(closed_loop_poles(arm, params, qk, bank))) for qk in q])

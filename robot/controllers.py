"""Joint controllers for the simulated drives: from gains files, or synthesized from bundled FRFs.

A ``--gains`` argument may be one ``fjrtune.gains/1`` file (its ``frf.joint`` names the joint),
a ``fjrtune.gains-set/1`` file, or a folder of such files (``joint<J>.json``, or any ``*.json``
whose ``frf.joint`` names the joint). The simulator runs each file's ``discrete`` block.
"""

from __future__ import annotations

import errno
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Mapping

from fjrtune.solver.controller import Controller
from fjrtune.solver.frf_csv import symlink_loop_message
from fjrtune.solver.methods import DRIVE_TS_S, METHODS
from fjrtune.solver.gains import Gains, read_gains_any

from .params import N_JOINTS

if TYPE_CHECKING:
    import numpy as np

    from fjrtune.solver.specs import Spec

# The robot's default spec (robot_spec): an error this large at any frequency asks at most the
# drive's torque limit (|U| <= limit / FULL_TORQUE_ERROR_RAD), and T rolls off from ROLL_OFF_HZ.
FULL_TORQUE_ERROR_RAD = 0.01
ROLL_OFF_HZ = 40.0
ROBOT_ORDER = 2  # the arm's default controllers: order 2, no integrator (robot_options)
# The drumming task's load on each joint (docs/method.md, "The drumming task's stiffness"): the
# largest torque impulse of a strike on the joint, the integral of (J_tip^T f) dt over the contact,
# N m s (scripts/strike_load.py: fjrtune's and the heuristic's default controllers, 0.4 s and 1.0 s
# transitions, within 2 % of each other). Joint 1's axis is vertical and the tip lies on joint 7's
# axis: a strike's normal force gives them no torque.
STRIKE_IMPULSE_NMS = (0.0, 3.28, 0.28, 2.73, 0.022, 0.57, 0.0)
# The error a strike may leave: its error-time area (I / C(0) for an integrating joint, the final
# value of the integral of G S times the impulse) at most this error averaged over the beat.
STRIKE_ERROR_RAD = FULL_TORQUE_ERROR_RAD
# The stiffest design (Nm/rad) the synthesis reaches under the rest of the robot's spec on the
# joint's bundled FRFs from 0.5 Hz (order 2, zeros in the band), where that is below what the strikes
# ask: its continuation on K stops there (tests/test_robot_stiffness.py measures it again). None:
# the strikes' K is reached.
REACHED_STIFFNESS_NM_PER_RAD = (None, 213.0, None, 236.0, None, 51.0, None)
# The share of the reach a default asks: the effective plants the sweeps design on move.
REACH_SHARE = 0.9



def _check_discrete(gains: Gains, joint: int, where: str, ts_s: float) -> Controller:
    c = gains.discrete
    if c.ts_s is None or abs(c.ts_s - ts_s) > 1e-9 * ts_s:
        raise ValueError(f"{where}: joint {joint}'s discrete controller runs at ts={c.ts_s} s, the drives at "
                         f"{ts_s} s; re-export the gains at ts={ts_s} s")
    return c


def load_controllers(path: str | Path, ts_s: float = DRIVE_TS_S,
                     warn: Callable[[str], None] | None = None) -> dict[int, Controller]:
    """Discrete controllers per joint from a gains file, gains set or folder.

    ``warn``, when given, is called with one line per file block holding keys the gains format
    does not know (they are ignored).

    Raises
    ------
    ValueError
        A missing path, a bad file (with the file and the problem), a file that names no joint,
        a ``joint<J>.json`` whose gains are for another joint, two files for one joint, or a joint
        number outside 1..7.
    """
    path = Path(path)
    found: dict[int, tuple[Gains, str]] = {}

    def add(file: Path, name_joint: int | None) -> None:
        for joint, gains in read_gains_any(file, warn=warn).items():
            if joint is not None and name_joint is not None and joint != name_joint:
                raise ValueError(f"gains file '{file}' is named for joint {name_joint} but holds the gains of joint "
                                 f"{joint} (frf.joint or the set's key); rename the file or fix the joint")
            j = joint if joint is not None else name_joint
            if j is None:
                given = gains.frf.get("joint")
                what = "missing" if given is None else f"{str(given)[:20]!r}, not a joint number"
                raise ValueError(f"gains file '{file}': its frf.joint is {what}, so the joint is unknown; name the "
                                 "file joint<J>.json or set \"joint\": \"J\" in its frf block")
            if not 1 <= j <= N_JOINTS:
                raise ValueError(f"gains file '{file}': joint {j} is not a joint of the arm (1..{N_JOINTS})")
            if j in found:
                raise ValueError(f"gains for joint {j} given twice: '{found[j][1]}' and '{file}'")
            found[j] = (gains, str(file))

    if path.is_dir():
        files = sorted(path.glob("*.json"))
        if not files:
            raise ValueError(f"gains folder '{path}' holds no *.json gains files")
        for file in files:
            if file.is_dir():
                raise ValueError(f"gains folder '{path}': '{file.name}' is a folder, not a gains file; "
                                 "move or rename it")
            m = re.fullmatch(r"joint([0-9]{1,3})\.json", file.name)
            add(file, int(m.group(1)) if m else None)
    else:
        try:
            path.stat()
        except OSError as exc:  # Path.exists() says False for a symlink loop too
            if exc.errno == errno.ELOOP:
                raise ValueError(symlink_loop_message("gains path", str(path))) from None
            if exc.errno not in (errno.ENOENT, errno.ENOTDIR):
                raise ValueError(f"gains path '{path}': cannot be read ({exc.strerror})") from None
            raise ValueError(f"gains path '{path}' does not exist; give a gains file, a gains set or a folder of them") from None
        add(path, None)  # reads regular files only: a device or FIFO is refused unread
    return {j: _check_discrete(g, j, f"gains file '{src}'", ts_s) for j, (g, src) in sorted(found.items())}


def robot_spec(joint: int) -> "Spec":
    """The robot's default spec for ``joint`` (docs/arm.md, "The default spec").

    g_m = 2 and phi_m = 30 deg (the paper's margin circle sigma = 1, r_m = 0.5), M_t = 1.3,
    alpha = ``FULL_TORQUE_ERROR_RAD`` / the drive's torque limit (an error of 10 mrad at any
    frequency asks at most the drive's peak torque), a second-order roll-off of T from
    ``ROLL_OFF_HZ``, and the dynamic stiffness :func:`default_stiffness_nm_per_rad` (what the
    strikes ask, as far as the margins allow).
    """
    import math

    from fjrtune.solver.specs import Spec

    from .params import load_params

    limit = float(load_params().torque_limit_nm[int(joint) - 1])
    # the margins, M_t and the roll-off order are Spec's defaults
    return Spec(alpha=FULL_TORQUE_ERROR_RAD / limit, tau_s=1.0 / (2 * math.pi * ROLL_OFF_HZ),
                stiffness=default_stiffness_nm_per_rad(joint))


def strike_stiffness_nm_per_rad(joint: int) -> float:
    """The dynamic stiffness K the drumming task asks of ``joint``: K = I / (e T), the strike's
    torque impulse I (``STRIKE_IMPULSE_NMS``) over the error-time area it may leave, an error
    e = ``STRIKE_ERROR_RAD`` averaged over the beat T = ``drumming.BEAT_S`` (0 for a joint no
    strike loads: no bound)."""
    from .drumming import BEAT_S

    return STRIKE_IMPULSE_NMS[int(joint) - 1] / (STRIKE_ERROR_RAD * BEAT_S)


def default_stiffness_nm_per_rad(joint: int) -> float:
    """The stiffness bound of ``joint``'s default spec: what the strikes ask, or ``REACH_SHARE`` of
    the stiffest design the synthesis reaches where that is less (joints 2, 4 and 6)."""
    reach = REACHED_STIFFNESS_NM_PER_RAD[int(joint) - 1]
    task = strike_stiffness_nm_per_rad(joint)
    return task if reach is None else min(task, float(round(REACH_SHARE * reach)))



def robot_options(method: str, ts_s: float = DRIVE_TS_S) -> dict:
    """Per joint, the DesignOptions every method gets: :func:`robot_spec` (the baselines without its
    stiffness bound), order 2, no integrator, designed in s and Tustin-discretized at ``ts_s``, one
    descent (no multi-start)."""
    from fjrtune.solver.design import DesignOptions

    if method not in METHODS:
        raise ValueError(f"method {method!r} must be one of {', '.join(METHODS)}")
    from dataclasses import replace

    def spec(j: int) -> "Spec":
        # the baselines keep their own rules: neither tunes for a stiffness bound (their gains are
        # lowered to meet the spec, which a stiffness bound would only refuse)
        return robot_spec(j) if method == "fjrtune" else replace(robot_spec(j), stiffness=0.0)

    from .coupled_design import DESIGN_BAND_MIN_HZ

    # the controllers' zeros in the design band: the slowest closed-loop mode sits next to the lowest
    return {j: DesignOptions(spec=spec(j), order=ROBOT_ORDER, integrator=False, discrete=False, ts_s=ts_s, method=method,
                             multistart=False, min_zero_hz=DESIGN_BAND_MIN_HZ) for j in range(1, N_JOINTS + 1)}


def design_arm(method: str = "fjrtune", fixed: Mapping[int, Controller] | None = None, ts_s: float = DRIVE_TS_S,
               progress: Callable[..., None] | None = None):
    """The arm's controllers by ``method``, coupled-aware (:mod:`.coupled_design`).

    Each joint not in ``fixed`` is first designed SISO on its bundled FRFs (measured with the other
    joints held); when those designs, with ``fixed``, are stable together on the matrix data they are
    the start of the sequential loop closing, else it starts from open loops. Results without
    ``fixed`` are cached for the process.

    Parameters
    ----------
    method : str
        One of :data:`fjrtune.solver.methods.METHODS`.
    fixed : mapping joint -> Controller, optional
        Discrete controllers of joints not designed (closed throughout).
    ts_s : float
        The drives' sample time.
    progress : callable, optional
        ``progress(what, k, n)`` after each counted step: ``"joints designed on their bundled
        FRFs"``, k of the n joints designed, then per sweep of the loop closing ``"sweep s of at
        most m on the effective plants"``, k the joint's place in the sweep (the sweep's end
        tells n); ``progress(what)`` for a line of its own (how the loop closing starts, how it
        ended, designs reused from the cache).

    Returns
    -------
    CoupledDesign
    """
    if method not in METHODS:
        raise ValueError(f"method {method!r} must be one of {', '.join(METHODS)}")
    if fixed:
        return _design_arm(method, dict(fixed), ts_s, progress)
    key = (method, float(ts_s))
    if key not in _ARM_CACHE:
        _ARM_CACHE[key] = _design_arm(method, {}, ts_s, progress)
    elif progress is not None:
        progress("the arm's designs made earlier in this process reused")
    return _ARM_CACHE[key]


def _design_arm(method: str, fixed: dict[int, Controller], ts_s: float, progress: Callable[..., None] | None):
    from fjrtune.solver.design import design

    from ._bundled import load_frf
    from fjrtune.solver.multiloop import design_coupled

    from .coupled_design import DESIGN_BAND_MIN_HZ, default_matrix

    options = robot_options(method, ts_s)
    joints = tuple(j for j in range(1, N_JOINTS + 1) if j not in fixed)
    matrix = default_matrix()
    configs, source = matrix.configs, matrix.source
    start = {}
    for k, j in enumerate(joints, 1):
        try:
            start[j] = design(load_frf(j), options[j])
        except ValueError as exc:
            raise ValueError(f"joint {j}, method {method}: synthesis failed: {exc}") from None
        if progress is not None:
            progress("joints designed on their bundled FRFs", k, len(joints))
    start, how = _stable_start(configs, start, fixed)
    if progress is not None:
        progress(f"{how} on the matrix data ({source})")
    sweeps = None if progress is None else _SweepProgress(joints, progress)
    arm = design_coupled(matrix, options, joints, fixed=fixed, f_min_hz=DESIGN_BAND_MIN_HZ, initial=start,
                         progress=sweeps)
    if sweeps is not None:
        n = len(arm.sweep_changes)
        sweeps.end(n)
        progress(f"loops closed in {n} sweep{'s' if n != 1 else ''} ({'converged' if arm.converged else 'not converged'}), "
                 f"{'stable' if arm.check.stable else 'UNSTABLE'} together on the matrix data, {arm.seconds:.1f} s")
    return arm


class _SweepProgress:
    """The loop closing's lines (:func:`fjrtune.solver.multiloop.design_coupled`: ``"sweep s,
    joint j: ..."`` after each redesign) as counted steps: joint j's place among ``joints`` in
    sweep s. A joint whose plant did not move tells nothing, so a sweep's end (the next sweep's
    first line, or :meth:`end`) tells its last count, and a sweep that redesigned no joint is
    told by :meth:`end`; other lines pass on as they are."""

    _LINE = re.compile(r"sweep (\d+), joint (\d+):")

    def __init__(self, joints: tuple[int, ...], progress: Callable[..., None]) -> None:
        self.joints = joints
        self.progress = progress
        self.sweep = 0
        self.told = 0

    def what(self) -> str:
        from fjrtune.solver.multiloop import MAX_SWEEPS

        return f"sweep {self.sweep} of at most {MAX_SWEEPS} on the effective plants"

    def _close(self) -> None:
        if self.sweep and self.told < len(self.joints):
            self.told = len(self.joints)
            self.progress(self.what(), self.told, len(self.joints))

    def __call__(self, line: str) -> None:
        m = self._LINE.match(line)
        if m is None or int(m.group(2)) not in self.joints:
            self.progress(line)
            return
        sweep, place = int(m.group(1)), self.joints.index(int(m.group(2))) + 1
        if sweep != self.sweep:
            self._close()
            self.sweep, self.told = sweep, 0
        if place > self.told:
            self.told = place
            self.progress(self.what(), place, len(self.joints))

    def end(self, sweeps: int) -> None:
        """The loop closing is over after ``sweeps`` sweeps: the last one told goes to n, and each
        later one (its joints' plants had not moved: no line) is told whole."""
        self._close()
        while self.sweep < sweeps:
            self.sweep, self.told = self.sweep + 1, 0
            self._close()


def _stable_start(configs, start: dict, fixed: Mapping[int, Controller]) -> tuple[dict | None, str]:
    """The SISO designs as the start of the loop closing, their gains lowered together by
    :func:`fjrtune.solver.initial.back_off` until all loops are stable together on every
    configuration; None (start from open loops) when that does not happen. Also says what was done."""
    from dataclasses import replace

    from fjrtune.solver import coupled
    from fjrtune.solver.initial import back_off

    def scaled(factor: float) -> dict:
        return {j: replace(d, discrete=d.discrete.scaled(factor), discrete_gain_factor=d.discrete_gain_factor * factor)
                for j, d in start.items()}

    def stable(factor: float) -> bool:
        designs = scaled(factor)
        together = [fixed[j] if j in fixed else designs[j].discrete for j in range(1, N_JOINTS + 1)]
        return all(coupled.closed_loop_stability(c.freq_hz, c.response, together).stable for c in configs)

    factor = back_off(lambda factors: [stable(f) for f in factors])
    if factor is None:
        return None, "the SISO designs are not stable together even at 10 % gain: closing the loops one by one from open"
    return scaled(factor), ("the SISO designs are stable together: refining them" if factor == 1.0 else
                            f"the SISO designs are stable together with their gains x{factor:.3f}: refining them")


# design_arm's results without fixed joints, per (method, ts_s), for the process
_ARM_CACHE: dict[tuple[str, float], object] = {}


@dataclass
class ScheduledArm:
    """The arm's controllers with gain-scheduled joints (:func:`design_arm_scheduled`).

    Attributes
    ----------
    degree : int
        The schedules' degree in theta (1 affine, 2 quadratic).
    fixed : CoupledDesign
        fjrtune's fixed coupled-aware design it starts from (:func:`design_arm`).
    controllers : dict joint -> Controller or ScheduledController
        The drives' discrete controllers: a schedule on M(q)[j, j] where one was found and kept,
        else the fixed design's controller.
    designs : dict joint -> ScheduledDesign
        The scheduled designs kept, on the joints' effective plants.
    notes : list of str
        Per joint that runs its fixed design, why (the synthesis' own words).
    status : dict joint -> str
        Per joint one short line: scheduled over which theta, or why it runs its fixed design.
    check : CoupledCheck
        The whole-arm check on the matrix data, scheduled joints frozen at each pose's theta
        (:func:`.coupled_design.check_frozen`).
    source : str
    seconds : float
        The schedules' time (the fixed design's not included).
    """

    degree: int
    fixed: object
    controllers: dict
    designs: dict
    notes: list[str]
    status: dict[int, str]
    check: object
    source: str
    seconds: float

    _task_radius: float | None = field(default=None, init=False, repr=False)

    @property
    def scheduled_joints(self) -> tuple[int, ...]:
        return tuple(sorted(self.designs))

    def task_pole_radius(self) -> float:
        """The largest closed-loop pole radius of the linearized arm along the drumming task (0.4 s
        moves; :func:`.coupled_design.task_pole_radii`, scheduled joints frozen at each pose),
        computed once per arm (:func:`design_arm_scheduled` holds it to the bound): the designs
        themselves are cached per process."""
        if self._task_radius is None:
            from .coupled_design import task_pole_radii

            self._task_radius = float(task_pole_radii(self.controllers)[1].max())
        return self._task_radius

    def gains(self) -> dict:
        """Per joint its gains file: the scheduled design's (its ``scheduled`` block) or the fixed one's."""
        return {j: (self.designs[j].gains() if j in self.designs else d.gains()) for j, d in self.fixed.designs.items()}


def design_arm_scheduled(degree: int = 1, ts_s: float = DRIVE_TS_S,
                         progress: Callable[..., None] | None = None) -> ScheduledArm:
    """fjrtune's coupled-aware design with each joint's controller scheduled on theta = M(q)[j, j].

    From fjrtune's fixed coupled design (:func:`design_arm`), one sweep over the joints: joint j
    gets :func:`fjrtune.solver.scheduled_design.design_scheduled` with the robot's options
    (:func:`robot_options`) on its effective plant on the matrix data, the other loops closed at
    their current controllers (scheduled ones frozen at each pose), each configuration's theta the
    pose's M(q)[j, j] (:func:`.coupled_design.scheduled_effective_frf`). The schedule is kept
    when all loops stay stable together on every configuration; otherwise, or where no schedule
    is found (a theta that does not vary, none verified between the configurations), the joint
    runs its fixed design, and a note says why (``status``: one short line per joint). Last, the
    schedules kept must leave every mode of the linearized arm along the task decaying as fast as
    the fixed designs' bound asks (pole radius <= 0.998, :func:`_hold_task_radius`); a schedule
    that does not is dropped for its fixed design, and its line says so. Why the effective plants and not the bundled
    SISO FRFs: schedules designed on those (measured with the other joints held) are, like the
    fixed SISO designs, not stable together on the matrix data at their full gain (docs/arm.md).
    Results are cached for the process.

    Parameters
    ----------
    degree : int
        1 affine, 2 quadratic in theta.
    ts_s : float
    progress : callable, optional
        ``progress("joints scheduled on their effective plants", k, n)`` after each joint, and a
        line of its own for each joint that keeps its fixed design (told again when the cached
        designs are reused); the fixed design's lines first.

    Returns
    -------
    ScheduledArm
    """
    import time

    from fjrtune.solver.scheduled import SCHEDULE_DEGREES
    from fjrtune.solver.scheduled_design import design_scheduled

    from .coupled_design import (DESIGN_BAND_MIN_HZ, check_frozen, default_matrix, scheduled_effective_frf, stable_together,
                                 task_poses)

    if degree not in SCHEDULE_DEGREES:
        raise ValueError(f"schedule degree {degree!r} must be one of {', '.join(map(str, SCHEDULE_DEGREES))} (1 affine, 2 quadratic)")
    key = (int(degree), float(ts_s))
    if key in _SCHEDULED_CACHE:
        if progress is not None:
            progress("the arm's scheduled designs made earlier in this process reused")
            for note in _SCHEDULED_CACHE[key].notes:  # which joints run their fixed design, every time
                progress(note)
        return _SCHEDULED_CACHE[key]
    fixed = design_arm("fjrtune", None, ts_s, progress)
    t0 = time.perf_counter()
    matrix = default_matrix()
    options = robot_options("fjrtune", ts_s)
    controllers: dict = dict(fixed.controllers)
    designs, notes, status = {}, [], {}
    joints = tuple(range(1, N_JOINTS + 1))
    task_q = task_poses()[1]  # the task's poses: each joint's theta there, and the radius check
    task_thetas = _task_thetas(task_q)

    def keeps_fixed(j: int, why: str, short: str) -> None:
        notes.append(f"joint {j}: {why}: its fixed design runs")
        status[j] = f"fixed design: {short}"
        if progress is not None:
            progress(notes[-1])

    for k, j in enumerate(joints, 1):
        frf = scheduled_effective_frf(matrix, j, controllers, DESIGN_BAND_MIN_HZ, ts_s)
        spread = _theta_spread(frf)
        try:
            d = design_scheduled(frf, options[j], degree)
        except ValueError as exc:  # a theta that does not vary, or a spec the fixed design misses there
            th = {c.theta for c in frf.configs}
            keeps_fixed(j, f"no schedule ({exc})", f"theta is {th.pop():.4g} kg m^2 at every pose, nothing to schedule on"
                        if len(th) == 1 else f"no schedule: {_first_clause(str(exc))}")
        else:
            if d.discrete is None:
                keeps_fixed(j, f"no schedule found ({d.result.diagnosis})",
                            f"no schedule verified between the poses ({spread}; {_theta_mismatch(frf)})")
            else:
                trial = controllers | {j: d.discrete}
                together = stable_together(matrix, trial)
                if all(together):
                    controllers, designs[j] = trial, d
                    status[j] = _scheduled_line(j, d, frf, task_thetas[:, j - 1])
                else:
                    bad = ", ".join(cfg.name for cfg, ok in zip(matrix.configs, together) if not ok)
                    keeps_fixed(j, f"its schedule is not stable with the other loops on configuration(s) {bad}",
                                f"its schedule is not stable with the other loops at {bad}")
        if progress is not None:
            progress("joints scheduled on their effective plants", k, len(joints))
    controllers, radius = _hold_task_radius(matrix, fixed, controllers, designs, status, notes, ts_s, task_q, progress)
    check = check_frozen(matrix, controllers, [options[j].spec for j in joints])
    arm = ScheduledArm(int(degree), fixed, controllers, designs, notes, status, check, matrix.source or "matrix data",
                       time.perf_counter() - t0)
    arm._task_radius = radius
    if progress is not None:
        progress(f"joints {', '.join(map(str, arm.scheduled_joints)) or 'none'} scheduled on M(q)[j,j] (degree {degree}), "
                 f"{'stable' if check.stable else 'UNSTABLE'} together on the matrix data frozen at each pose, "
                 f"{arm.seconds:.1f} s")
    _SCHEDULED_CACHE[key] = arm
    return arm


def _task_thetas(q: np.ndarray) -> np.ndarray:
    """Every joint's theta = M(q)[j, j] at the task's poses ``q`` (those of :func:`.coupled_design.task_pole_radii`)."""
    from .model import build_arm, reflected_inertias
    from .params import load_params

    return reflected_inertias(build_arm(load_params()), q)


# A schedule whose frozen controllers along the task differ from one another by less than this
# (relative, on the joint's lines) acts there as one frozen controller: said in its line.
ONE_CONTROLLER_TOL = 0.01


def _scheduled_line(j: int, d, frf, task_theta: np.ndarray) -> str:
    """A scheduled joint's line: its verified theta, what it gives over the fixed design on the
    poses, and, when theta hardly moves along the task, that it acts there as one frozen controller."""
    import numpy as np

    lo, hi = d.discrete.theta_range
    gain = 100 * np.clip(np.array(d.result.zetas) / np.array(d.result.fixed_zetas) - 1, 0.0, None)
    pct = ["0" if g < 0.05 else f"{g:.1f}" if g < 1 else f"{g:.0f}" for g in (gain.min(), gain.max())]
    line = f"scheduled, verified for theta {lo:.4g}-{hi:.4g} kg m^2, zeta +{pct[0]}-{pct[1]} % over the fixed design on the poses"
    t_lo, t_hi = float(task_theta.min()), float(task_theta.max())
    w = 2 * np.pi * frf.configs[0].freq_hz
    at = [d.discrete.at(float(np.clip(t, lo, hi))).evaluate(w) for t in (t_lo, 0.5 * (t_lo + t_hi), t_hi)]
    moves = max(float(np.max(np.abs(c - at[1]) / np.abs(at[1]))) for c in (at[0], at[2]))
    if moves < ONE_CONTROLLER_TOL:
        span = f"{t_lo:.4g}" if f"{t_lo:.4g}" == f"{t_hi:.4g}" else f"{t_lo:.4g}-{t_hi:.4g}"
        line += f"; on this task M{j}{j} stays at {span} kg m^2: the schedule runs there as one frozen controller"
    return line


def _hold_task_radius(matrix, fixed, controllers: dict, designs: dict, status: dict, notes: list, ts_s: float,
                      q: np.ndarray, progress: Callable[..., None] | None) -> tuple[dict, float]:
    """Keep the schedules only while the linearized arm's largest pole radius along the task
    (:func:`.coupled_design.task_pole_radii`, what ``compare`` prints) holds the fixed designs'
    bound exp(-MIN_DECAY_1_S ts) ~ 0.998, and the loops stay stable together on the matrix data.

    Over the bound, schedules are dropped one at a time: each scheduled joint in turn is put back
    to its fixed design and the radius computed at the task's poses over the bound only (a few of
    its 124 linearizations per joint); of the fallbacks that lower the sum of those poses' excess
    over the bound, the one that lowers it most and that the matrix check accepts is taken (a
    later schedule was designed with the earlier ones closed), and the whole task is linearized
    again. When no single fallback helps, every joint runs its fixed design. ``q``: the task's
    poses (:func:`.coupled_design.task_poses`). Returns the controllers and the task's largest radius.
    """
    import numpy as np

    from .coupled_design import MIN_DECAY_1_S, pose_pole_radii, stable_together

    bound = float(np.exp(-MIN_DECAY_1_S * ts_s))
    radii = pose_pole_radii(controllers, q)

    def tell(j: int, note: str, short: str) -> None:
        notes.append(f"joint {j}: {note}: its fixed design runs")
        status[j] = f"fixed design: {short}"
        if progress is not None:
            progress(notes[-1])

    while radii.max() > bound and designs:
        over = radii > bound
        excess = float(np.sum(radii[over] - bound))
        trials = {j: controllers | {j: fixed.controllers[j]} for j in designs}
        left = {j: float(np.sum(np.maximum(pose_pole_radii(c, q[over]) - bound, 0.0))) for j, c in trials.items()}
        drop = next((j for j in sorted(left, key=left.get) if left[j] < excess and all(stable_together(matrix, trials[j]))), None)
        before = float(radii.max())
        if drop is None:  # the slow mode needs more than one schedule, or no fallback passes the matrix check
            for j in list(designs):
                designs.pop(j)
                controllers = controllers | {j: fixed.controllers[j]}
            radii = pose_pole_radii(controllers, q)
            for j in sorted(trials):
                tell(j, f"the schedules leave the linearized arm a mode along the task decaying slower than {MIN_DECAY_1_S:g} 1/s "
                        f"(largest pole radius {before:.5f} > {bound:.3f}), which no one joint's fixed design removes",
                     f"the schedules together left the arm a slow mode along the task (pole radius {before:.5f} > {bound:.3f})")
            break
        controllers = trials[drop]
        lo, hi = designs.pop(drop).discrete.theta_range
        radii = pose_pole_radii(controllers, q)
        tell(drop, f"its schedule (verified for theta {lo:.4g}-{hi:.4g} kg m^2) leaves the linearized arm a mode along the task "
                   f"decaying slower than {MIN_DECAY_1_S:g} 1/s (largest pole radius {before:.5f} > {bound:.3f}; "
                   f"{float(radii.max()):.5f} with its fixed design)",
             f"its schedule left the arm a slow mode along the task (pole radius {before:.5f} > {bound:.3f}; "
             f"{float(radii.max()):.5f} without it)")
    return controllers, float(radii.max())


def _theta_spread(frf) -> str:
    """The poses' theta as a user reads it: its range and how far it spreads."""
    th = [c.theta for c in frf.configs]
    lo, hi = min(th), max(th)
    return f"theta {lo:.4g}-{hi:.4g} kg m^2, x{hi / lo:.3g}" if lo > 0 else f"theta {lo:.4g}-{hi:.4g} kg m^2"


def _theta_mismatch(frf) -> str:
    """The two poses, neighbours in theta, whose FRFs differ most for their step in theta (median
    over the lines of |G_b - G_a| / |G_a|, per relative step of theta): where theta describes the
    plant least, the interpolation between poses the schedule is checked on is least reliable."""
    import numpy as np

    configs = sorted(frf.configs, key=lambda c: c.theta)
    worst = None
    for a, b in zip(configs[:-1], configs[1:]):
        if a.freq_hz.shape != b.freq_hz.shape or not np.allclose(a.freq_hz, b.freq_hz, rtol=1e-9, atol=0.0):
            continue
        step = abs(b.theta / a.theta - 1.0) if a.theta else abs(b.theta - a.theta)
        diff = float(np.median(np.abs(b.response - a.response) / np.abs(a.response)))
        if step > 0 and (worst is None or diff / step > worst[0]):
            worst = (diff / step, a.name, b.name, step, diff)
    if worst is None:
        return "the poses' FRFs are on different lines"
    _, a, b, step, diff = worst
    return f"{a} and {b}, {step:.2%} apart in theta, differ by {diff:.0%}"


def _first_clause(message: str) -> str:
    """A solver message's first clause (up to its first colon or semicolon), for one short line."""
    return re.split(r"[:;]", message, maxsplit=1)[0].strip()


# design_arm_scheduled's results per (degree, ts_s), for the process
_SCHEDULED_CACHE: dict[tuple[int, float], ScheduledArm] = {}


def design_controllers(method: str = "fjrtune", joints: tuple[int, ...] = tuple(range(1, N_JOINTS + 1)),
                       ts_s: float = DRIVE_TS_S, progress: Callable[..., None] | None = None,
                       fixed: Mapping[int, Controller] | None = None) -> dict[int, Controller]:
    """Each joint's discrete controller by ``method``, designed coupled-aware (:func:`design_arm`).

    ``fixed`` holds the controllers of joints given otherwise (e.g. a gains file); they stay closed
    while the others are designed. Returns the controllers of ``joints``.
    """
    try:
        arm = design_arm(method, fixed, ts_s, progress)
    except ImportError as exc:  # the synthesis front end is part of the solver
        raise ValueError(f"controller synthesis is not available ({exc}); pass --gains FILE_OR_DIR") from None
    return {j: arm.controllers[j] for j in joints}

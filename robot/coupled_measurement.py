"""Coupled FRF measurement: the 7 x 7 matrix G (motor torques -> link angles) of the simulated arm.

All joints are excited at once while every joint is under a feedback loop (by default motor-side
PD holding loops like :mod:`.measurement`'s; or the controllers of a gains set, on the link
angles). What such a closed-loop experiment measures directly is the map from the excitation r
to the plant input u (commanded torques) and output y (link angles); the plant follows from
n >= 7 experiments per frequency line with independent excitation vectors, the orthogonal
multisines of :mod:`.matrix_estimate` (Wernholt and Gunnarsson, IEEE Trans. Instrum. Meas.
57(4), 2008, for an industrial robot). The estimate converges to the best linear approximation
through the residual Coulomb friction as :mod:`.measurement`'s does.

G is the open-loop plant: it does not depend on which loops were closed during the experiment
(they only set the motion and the signal-to-noise ratio); the file records them (``loop.<j>``).
The motor-angle matrix H (torques -> motor angles) comes out of the same experiment; with it,
:func:`.matrix_model.closed_loop_plant` closes any set of loops (motor- or link-side) on the data.
The poses come from :mod:`.coupled_poses`; :mod:`.model_errors` compares the result with the
linearized model.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_all_start_methods, get_context
from typing import Callable, Mapping

import numpy as np

from fjrtune.solver.cancel import end_with_parent
from fjrtune.solver.controller import Controller
from fjrtune.solver.frf_matrix import FRFMatrixData

from ._coupled_poses import choose_coupled_configurations
from .drives import DriveBank, JointDrive, pd_controller, pd_gains
from ._linearize import closed_loop_poles
from ._matrix_estimate import MatrixEstimate, orthogonal_frf, orthogonal_multisines
from .measurement import EXCITATION_RMS_NM, HOLD_BANDWIDTH_HZ
from .model import Arm, build_arm, mass_matrix
from .params import N_JOINTS, RobotParams, load_params
from ._simulator import Simulator, equilibrium_state

N = N_JOINTS
LABELS = tuple(str(j) for j in range(1, N + 1))
# The lead-in lasts at least this many of the slowest closed-loop time constants (e^-5 < 1 %).
SETTLE_TIME_CONSTANTS = 5.0


@dataclass(frozen=True)
class CoupledOptions:
    """Settings of one coupled (all joints at once) measurement.

    Attributes
    ----------
    period_s, f_min_hz, f_max_hz, n_lines
        The multisine, as in :class:`.measurement.MeasurementOptions` (same lines by default).
    boost_below_hz : float
        Lines below this frequency get the flat amplitude times ``boost_below_hz / f``. Default
        the holding loops' bandwidth: below it a loop leaves a fraction ~(f / bandwidth)^2 of the
        excitation at the plant input, where the residual Coulomb friction's distortion would
        otherwise swamp it.
    n_blocks : int
        Blocks of n = 7 orthogonal experiments (independent random phases per block); >= 2
        gives the standard deviation of the estimate.
    n_periods : int
        Averaged periods per experiment.
    settle_s : float
        Cyclic prefix before each experiment's periods, discarded (transient); lengthened at a pose
        where the closed loop decays slower, to ``SETTLE_TIME_CONSTANTS`` of its slowest
        linearized closed-loop time constant (at most one period).
    excitation_rms_nm : tuple of 7 floats, optional
        Multisine rms per joint; default :data:`.measurement.EXCITATION_RMS_NM`.
    hold_bandwidth_hz : float
        Bandwidth of the default motor-side PD holding loops.
    """

    period_s: float = 10.0
    n_blocks: int = 4
    n_periods: int = 1
    settle_s: float = 2.0
    n_lines: int = 200
    f_min_hz: float = 0.1
    f_max_hz: float = 100.0
    excitation_rms_nm: tuple[float, ...] | None = None
    boost_below_hz: float = HOLD_BANDWIDTH_HZ
    hold_bandwidth_hz: float = HOLD_BANDWIDTH_HZ

    def __post_init__(self) -> None:
        for name in ("n_blocks", "n_periods", "n_lines"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"coupled measurement option {name}={value!r} must be an integer >= 1")
        if not 0.0 <= self.settle_s <= self.period_s:
            raise ValueError(f"coupled measurement option settle_s={self.settle_s!r} must lie in [0, period_s={self.period_s}]")
        if self.excitation_rms_nm is not None and len(self.excitation_rms_nm) != N:
            raise ValueError(f"excitation_rms_nm needs {N} values (one per joint), got {len(self.excitation_rms_nm)}")
        if not self.hold_bandwidth_hz > 0:
            raise ValueError(f"hold_bandwidth_hz={self.hold_bandwidth_hz!r} must be positive")

    @property
    def n_experiments(self) -> int:
        """Experiments per pose: ``n_blocks`` blocks of one per joint."""
        return self.n_blocks * N

    @property
    def simulated_s(self) -> float:
        """Simulated time per pose."""
        return self.n_experiments * (self.settle_s + self.n_periods * self.period_s)

    @property
    def rms_nm(self) -> tuple[float, ...]:
        """The multisine rms per joint in Nm (the default's when not given)."""
        return tuple(self.excitation_rms_nm) if self.excitation_rms_nm is not None else tuple(EXCITATION_RMS_NM)



@dataclass
class CoupledMeasurement:
    """The FRF matrices of the arm at several poses and how they were obtained.

    Attributes
    ----------
    frf : FRFMatrixData
        G, motor torques -> link angles (the file's content).
    motor : FRFMatrixData
        H, motor torques -> motor angles, from the same experiments (to close motor-side loops).
    std, motor_std : list of ndarray (K, 7, 7)
        Standard deviations of G and H per pose.
    poses : ndarray (n, 7)
    motor_velocity_rms_rad_s : list of ndarray (7,)
        Per pose, the rms motor velocities over the averaged periods.
    drives : list of DriveBank
        The loops closed during the measurement, per pose.
    simulated_s, wall_s : float
    """

    frf: FRFMatrixData
    motor: FRFMatrixData
    std: list[np.ndarray]
    motor_std: list[np.ndarray]
    poses: np.ndarray
    motor_velocity_rms_rad_s: list[np.ndarray] = field(default_factory=list)
    drives: list[DriveBank] = field(default_factory=list)
    simulated_s: float = 0.0
    wall_s: float = 0.0


def holding_drives(arm: Arm, params: RobotParams, q0: np.ndarray, bandwidth_hz: float = HOLD_BANDWIDTH_HZ,
                   controllers: Mapping[int, Controller] | None = None) -> DriveBank:
    """The loops closed during the measurement: ``controllers`` on the link angles of the joints
    they cover, motor-side PD holding loops of ``bandwidth_hz`` (as in :mod:`.measurement`) on
    the others."""
    controllers = dict(controllers or {})
    bad = [j for j in controllers if j not in range(1, N + 1)]
    if bad:
        raise ValueError(f"controllers given for joint(s) {bad}; joints are 1..{N}")
    m = mass_matrix(arm, arm.model.createData(), np.asarray(q0, dtype=float)).diagonal()
    drives = []
    for j in range(N):
        if j + 1 in controllers:
            c = controllers[j + 1]
            if c.ts_s is None or abs(c.ts_s - params.ts_s) > 1e-9 * params.ts_s:
                raise ValueError(f"joint {j + 1}'s controller runs at ts={c.ts_s} s, the drives at {params.ts_s} s; "
                                 f"give a discrete controller at {params.ts_s} s")
            drives.append(JointDrive(c, "link"))
        else:
            kp, kd = pd_gains(m[j] + params.motor_inertia_kgm2[j], bandwidth_hz)
            drives.append(JointDrive(pd_controller(kp, kd, params.ts_s), "motor"))
    return DriveBank.from_drives(drives)


def _describe(bank: DriveBank, bandwidth_hz: float) -> dict[str, str]:
    """Per joint label, the loop closed during the measurement, in words (``loop.<j>`` metadata)."""
    out = {}
    for j, d in enumerate(bank.drives):
        c = d.controller
        if d.feedback == "motor":
            out[LABELS[j]] = (f"motor-angle PD holding loop (robot.drives.pd_controller), {bandwidth_hz:g} Hz bandwidth "
                              "and damping 0.7 on M(q)[j,j] + B_j at each pose")
        else:
            coeffs = f"num [{' '.join(f'{v:.17g}' for v in c.num)}] den [{' '.join(f'{v:.17g}' for v in c.den)}]"
            out[LABELS[j]] = f"link-angle controller from the given gains, in z at ts {c.ts_s:g} s: {coeffs}"
    return out


def settle_s(arm: Arm, params: RobotParams, q0: np.ndarray, bank: DriveBank, options: CoupledOptions,
             where: str) -> float:
    """The lead-in at pose ``q0`` under ``bank``: ``options.settle_s``, or longer for a slowly
    decaying closed loop (:data:`SETTLE_TIME_CONSTANTS` of its slowest linearized time constant).

    Raises
    ------
    ValueError
        If the loops do not stabilize the linearized arm, or decay too slowly for one period.
    """
    radius = float(np.abs(closed_loop_poles(arm, params, q0, bank)).max())
    if radius >= 1.0:
        raise ValueError(f"{where}: the loops closed during the measurement do not stabilize the arm (linearized closed "
                         f"loop has a pole at |z| = {radius:.5f} >= 1); check the gains, or measure with the holding loops")
    tau = -params.ts_s / np.log(radius)
    need = SETTLE_TIME_CONSTANTS * tau
    if need > options.period_s:
        raise ValueError(f"{where}: the closed loop decays with a time constant of {tau:.2g} s, too slow for the "
                         f"{options.period_s:g} s period's lead-in; give better damped loops")
    return float(max(options.settle_s, np.ceil(need * 10.0) / 10.0))


# In a worker process of measure_coupled: where _measure_pose tells the parent how many of its
# experiments are simulated, (pose index, count); None when nobody listens.
_WORKER_REPORTS = None


def _worker_init(reports) -> None:
    """A pool worker's start: tied to the parent's life, and told where to report its progress."""
    global _WORKER_REPORTS
    end_with_parent()
    _WORKER_REPORTS = reports


def _experiments_done(index: int, block: int, tell: Callable[[int, int], None] | None):
    """The simulator's sample count as experiments done at pose ``index`` (``block`` samples
    each), told as ``tell(index, count)`` when the count grows; None when nobody listens."""
    if tell is None:
        return None
    told = [0]

    def samples(_what: str, k: int, _n: int) -> None:
        done = k // block
        if done > told[0]:
            told[0] = done
            tell(index, done)

    return samples


def _measure_pose(params: RobotParams, q0: np.ndarray, controllers: Mapping[int, Controller] | None,
                  options: CoupledOptions, seed: int, index: int, lead_s: float,
                  tell: Callable[[int, int], None] | None = None):
    """One pose: simulate every experiment back to back and estimate G and H (a worker's job).

    ``tell(index, count)`` hears how many experiments are simulated; in a pool worker the
    parent's queue does (``_WORKER_REPORTS``).
    """
    if tell is None and _WORKER_REPORTS is not None:
        tell = lambda i, k: _WORKER_REPORTS.put((i, k))  # noqa: E731 - one line, the worker's reporter
    arm = build_arm(params)
    bank = holding_drives(arm, params, q0, options.hold_bandwidth_hz, controllers)
    experiments = orthogonal_multisines(np.random.default_rng([seed, index, 7]), options.n_blocks, params.ts_s,
                                        options.period_s, options.f_min_hz, options.f_max_hz, options.n_lines,
                                        options.rms_nm, options.boost_below_hz)
    lead = int(round(lead_s / params.ts_s))
    ff = np.concatenate([np.stack([s.signal(options.n_periods, lead) for s in e], axis=1) for e in experiments])
    x0 = equilibrium_state(arm, params, q0)
    reference = np.zeros((ff.shape[0], 2 * N))
    reference[:] = x0[:2 * N]
    sim = Simulator(arm, params, seed=seed * 1000 + index)
    block = ff.shape[0] // len(experiments)
    res = sim.run(x0, bank, reference, ff, controller_state=bank.initial_state(),
                  progress=_experiments_done(index, block, tell))
    where = f"coupled measurement, pose {index + 1}"
    est = orthogonal_frf(res.tau_cmd, np.hstack([res.q_meas, res.theta_meas]), experiments, options.n_periods,
                         lead, where)
    kept = (np.arange(ff.shape[0]) % block) >= lead
    velocity_rms = np.sqrt(np.mean(res.theta_dot[kept] ** 2, axis=0))
    # the applied torque is the clipped drive torque plus the torque noise
    saturated = np.abs(res.tau_applied) >= params.torque_limit_nm - 5.0 * params.torque_noise_nm
    if np.any(saturated):
        j = int(np.argmax(saturated.sum(axis=0)))
        raise ValueError(f"{where}: joint {j + 1}'s torque reached its limit {params.torque_limit_nm[j]:g} Nm during the "
                         "measurement (the estimate would be biased); lower its excitation_rms_nm or stiffen the loops")
    return est, velocity_rms, bank, ff.shape[0] * params.ts_s


def _pool_context():
    """fork when this process runs a single thread (cheap, and a script needs no ``__main__`` guard);
    spawn otherwise (forking a multi-threaded process can deadlock in the child)."""
    single = threading.active_count() == 1 and "fork" in get_all_start_methods()
    return get_context("fork" if single else "spawn")


def _noise(est: MatrixEstimate) -> float:
    """Median over lines of ||std(G)||_F / ||G||_F."""
    link = slice(0, N)
    return float(np.median(np.linalg.norm(est.std[:, link], axis=(1, 2)) / np.linalg.norm(est.response[:, link], axis=(1, 2))))


def default_workers(n_configs: int) -> int:
    """Worker processes: one per configuration, at most the number of cores (at most 2 here)."""
    return max(1, min(int(n_configs), os.cpu_count() or 1))


def _metadata(params: RobotParams, options: CoupledOptions, seed: int, names: list[str], results: list,
              leads: list[float]) -> dict[str, str]:
    """The matrix file's metadata: how it was measured, the loops closed, and per pose its motor
    velocity rms and lead-in."""
    ests = [r[0] for r in results]
    freq = ests[0].freq_hz
    meta = {
        "units": "rad/Nm",
        "ts_s": repr(params.ts_s),
        "source": "fjrtune simulated flexible-joint Panda, coupled multisine measurement (all joints at once)",
        "input": "commanded motor torques on top of the drive's gravity compensation (before the 1-sample delay and "
                 "zero-order hold), columns",
        "output": "link encoder angles, rows",
        "theta": "per joint the reflected link inertia M(q)[j,j] in kg m^2 (other joints locked)",
        "excitation": f"orthogonal random-phase multisines on all {N} joints, {freq.size} lines {options.f_min_hz}-"
                      f"{options.f_max_hz} Hz, period {options.period_s} s, rms per joint "
                      f"{' '.join(f'{v:g}' for v in options.rms_nm)} Nm flat spectrum, amplitude x "
                      f"{options.boost_below_hz:g} Hz / f below {options.boost_below_hz:g} Hz; {options.n_blocks} "
                      f"block(s) of {N} experiments (phases phi_i + 2 pi i m / {N}), each a discarded lead-in "
                      f"(lead_in_s.<config>: {options.settle_s:g} s, or {SETTLE_TIME_CONSTANTS:g} slowest closed-loop "
                      f"time constants if longer) + {options.n_periods} period(s)",
        "estimate": "multiple-input best linear approximation: G = mean_b(Y R^-1) mean_b(U R^-1)^-1 over the blocks",
        "closed_loops": "every joint's loop was closed during the measurement, see loop.<joint>; G is the open-loop "
                        "plant (it does not depend on them)",
        "seed": str(seed),
        "noise_rel_std_median": ";".join(f"{n}={_noise(e):.3g}" for n, e in zip(names, ests))
        if options.n_blocks > 1 else "unknown (one block)",
        "motor_velocity_rms": "rms of the 7 motor velocities (rad/s) over the averaged periods, per configuration",
    }
    loops = _describe(results[0][2], options.hold_bandwidth_hz)
    meta.update({f"loop.{lab}": text for lab, text in loops.items()})
    for n, r, lead in zip(names, results, leads):
        meta[f"motor_velocity_rms.{n}"] = " ".join(f"{x:.5g}" for x in r[1])
        meta[f"lead_in_s.{n}"] = f"{lead:g}"
    return meta


def _run_poses(jobs: list[tuple], workers: int, per_pose: int, progress: Callable[[str, int, int], None] | None) -> list:
    """``_measure_pose`` of every job, in this process (one worker or one pose) or in a pool of
    ``workers``; with ``progress``, the experiments done over all poses as they come."""
    done = [0] * len(jobs)

    def tell(index: int, count: int) -> None:
        # a pose's count only grows: a worker's late report after its result changes nothing
        if count > done[index]:
            done[index] = count
            progress("multisine experiments simulated", sum(done), per_pose * len(jobs))

    if workers == 1 or len(jobs) == 1:
        return [_measure_pose(*job, tell=tell if progress is not None else None) for job in jobs]
    context = _pool_context()
    if progress is None:
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=end_with_parent) as pool:
            return list(pool.map(_measure_pose, *zip(*jobs)))
    # the workers put (pose, experiments done) on a queue; this process reads it while it waits
    reports = context.Queue()
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init,
                                 initargs=(reports,)) as pool:
            futures = [pool.submit(_measure_pose, *job) for job in jobs]
            pending = set(range(len(futures)))
            while pending:
                try:
                    tell(*reports.get(timeout=0.2))
                except queue.Empty:
                    pass
                for index in [i for i in pending if futures[i].done()]:
                    pending.discard(index)
                    if futures[index].exception() is None:
                        tell(index, per_pose)
            return [f.result() for f in futures]  # the first failure in pose order, as pool.map raises it
    finally:
        reports.close()
        reports.join_thread()


def measure_coupled(n_configs: int = 8, seed: int = 0, controllers: Mapping[int, Controller] | None = None,
                    options: CoupledOptions | None = None, params: RobotParams | None = None,
                    poses: np.ndarray | None = None, workers: int | None = None,
                    progress: Callable[[str, int, int], None] | None = None) -> CoupledMeasurement:
    """Measure the 7 x 7 FRF matrix (motor torques -> link angles) at ``n_configs`` poses.

    Parameters
    ----------
    n_configs : int
        Poses from :func:`.coupled_poses.choose_coupled_configurations`.
    seed : int
        Seeds the pose sampling, the phases and the torque noise.
    controllers : mapping joint (1..7) -> Controller, optional
        Discrete controllers closed on the link angles of the joints they cover during the
        measurement (e.g. :func:`.controllers.load_controllers`); the other joints get the
        motor-side PD holding loops of ``options.hold_bandwidth_hz``.
    options : CoupledOptions, optional
    params : RobotParams, optional
        Default: the bundled robot parameters.
    poses : ndarray (n, 7), optional
        Measure at these poses instead of choosing them.
    workers : int, optional
        Worker processes, one pose each (default :func:`default_workers`); 1 runs in this process.
    progress : callable, optional
        ``progress("multisine experiments simulated", k, n)`` as the experiments finish, counted
        over all poses (n = poses x ``options.n_experiments``; k grows to n, a step may be skipped
        when a worker's report comes after its pose's result).

    Returns
    -------
    CoupledMeasurement

    Raises
    ------
    ValueError
        Bad arguments, or :class:`.simulator.SimulationDiverged` when the loops do not hold the arm.
    """
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed {seed!r} must be an integer >= 0")
    options = options or CoupledOptions()
    params = params or load_params()
    t0 = time.perf_counter()
    if poses is None:
        poses = choose_coupled_configurations(build_arm(params), n_configs, seed)
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    if poses.ndim != 2 or poses.shape[1] != N or not np.all(np.isfinite(poses)):
        raise ValueError(f"poses must be finite joint angles of shape (n, {N}), got {poses.shape}")
    controllers = dict(controllers) if controllers else None
    arm = build_arm(params)
    leads = [settle_s(arm, params, q, holding_drives(arm, params, q, options.hold_bandwidth_hz, controllers), options,
                      f"coupled measurement, pose {i + 1}") for i, q in enumerate(poses)]
    workers = default_workers(len(poses)) if workers is None else max(1, int(workers))
    jobs = [(params, q, controllers, options, seed, i, lead) for i, (q, lead) in enumerate(zip(poses, leads))]
    results = _run_poses(jobs, workers, options.n_experiments, progress)
    data = arm.model.createData()
    names = [f"p{i + 1}" for i in range(len(poses))]
    thetas = [mass_matrix(arm, data, q).diagonal().copy() for q in poses]
    ests = [r[0] for r in results]
    freq = ests[0].freq_hz
    meta = _metadata(params, options, seed, names, results, leads)
    link = FRFMatrixData.from_arrays(freq, [e.response[:, :N] for e in ests], names, LABELS, thetas, list(poses),
                                     meta, "matrix")
    motor_meta = dict(meta, output="motor encoder angles, rows")
    motor = FRFMatrixData.from_arrays(freq, [e.response[:, N:] for e in ests], names, LABELS, thetas, list(poses),
                                      motor_meta, "matrix-motor")
    return CoupledMeasurement(
        frf=link, motor=motor, std=[e.std[:, :N] for e in ests], motor_std=[e.std[:, N:] for e in ests],
        poses=poses, motor_velocity_rms_rad_s=[r[1] for r in results], drives=[r[2] for r in results],
        simulated_s=float(sum(r[3] for r in results)), wall_s=time.perf_counter() - t0)


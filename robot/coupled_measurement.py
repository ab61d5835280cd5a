"""Coupled FRF measurement: the 7 x 7 matrix G (motor torques -> link angles) of the simulated arm.

All joints are excited at once while every joint is under a feedback loop (by default motor-side
PD holding loops like :mod:`.measurement`'s; or the controllers of a gains set, on the link
angles). What such a closed-loop experiment measures directly is the map from the excitation r
to the plant input u (commanded torques) and output y (link angles); the plant follows from
n >= 7 experiments per frequency line with independent excitation vectors (the multiple-input
best linear approximation; Pintelon and Schoukens, *System Identification*, 2nd ed., ch. 3;
Wernholt and Gunnarsson, IEEE Trans. Instrum. Meas. 57(4), 2008, for an industrial robot):

    G = Y U^-1 = (Y R^-1)(U R^-1)^-1,   Y, U, R: n x n matrices, one column per experiment.

Excitation: orthogonal random-phase multisines. Within a block of n experiments, joint i's
multisine in experiment m has the block's random phases phi_i(k) + 2 pi i m / n, so that at every
line R = diag(A e^(j phi)) F with F the n x n DFT matrix: R is perfectly conditioned and the
columns of G separate. Blocks have independent random phases; (Y R^-1) and (U R^-1) are averaged
over blocks before the division (the closed-loop indirect estimate, unbiased by the loop's
noise), so the estimate converges to the best linear approximation through the residual Coulomb
friction as :mod:`.measurement`'s does, and the spread of the per-block estimates gives its
standard deviation.

G is the open-loop plant: it does not depend on which loops were closed during the experiment
(they only set the motion and the signal-to-noise ratio); the file records them (``loop.<j>``).
The motor-angle matrix H (torques -> motor angles) comes out of the same experiment; with it,
:func:`closed_loop_plant` closes any set of loops (motor- or link-side) on the data.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_all_start_methods, get_context
from typing import Mapping, Sequence

import numpy as np
import pinocchio as pin

from fjrtune.solver.cancel import end_with_parent
from fjrtune.solver.controller import Controller
from fjrtune.solver.frf_matrix import FRFMatrixData

from .drives import DriveBank, JointDrive, pd_controller, pd_gains
from .linearize import closed_loop_poles, linear_model, zoh
from .measurement import EXCITATION_RMS_NM, HOLD_BANDWIDTH_HZ, LIMIT_MARGIN, MIN_TIP_HEIGHT_M
from .model import Arm, build_arm, mass_matrix
from .multisine import Multisine, random_phase_multisine
from .params import N_JOINTS, RobotParams, load_params
from .simulator import Simulator, equilibrium_state

N = N_JOINTS
LABELS = tuple(str(j) for j in range(1, N + 1))
# Candidate poses: the drumming task's joint-space box widened by this much on each side (rad).
WORKSPACE_MARGIN_RAD = 0.3
MAX_CONFIGS = 64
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
        return self.n_blocks * N

    @property
    def simulated_s(self) -> float:
        """Simulated time per pose."""
        return self.n_experiments * (self.settle_s + self.n_periods * self.period_s)

    @property
    def rms_nm(self) -> tuple[float, ...]:
        return tuple(self.excitation_rms_nm) if self.excitation_rms_nm is not None else tuple(EXCITATION_RMS_NM)


@dataclass(frozen=True)
class MatrixEstimate:
    """The matrix FRF at the excited lines of one pose.

    Attributes
    ----------
    freq_hz : ndarray (K,)
    response : ndarray (K, p, n)
        Output p per unit of input n.
    std : ndarray (K, p, n)
        Standard deviation of ``response`` from the spread of the per-block estimates (nan with
        one block).
    n_blocks : int
    """

    freq_hz: np.ndarray
    response: np.ndarray
    std: np.ndarray
    n_blocks: int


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


# ----------------------------------------------------------------------------- excitation
def orthogonal_multisines(rng: np.random.Generator, n_blocks: int, ts_s: float, period_s: float, f_min_hz: float,
                          f_max_hz: float, n_lines: int, rms_nm: Sequence[float],
                          boost_below_hz: float = 0.0) -> list[list[Multisine]]:
    """Orthogonal random-phase multisines: per experiment, one multisine per input.

    Parameters
    ----------
    rng : numpy Generator
        Draws each block's phases.
    n_blocks : int
        Blocks of n = ``len(rms_nm)`` experiments.
    rms_nm : sequence of float
        Per input, the rms of :func:`.multisine.random_phase_multisine` (same lines and boost).

    Returns
    -------
    list of list of Multisine
        ``n_blocks * n`` experiments in recording order, each a list of n multisines; in block
        b, experiment m, input i has phases phi_bi + 2 pi i m / n.
    """
    n = len(rms_nm)
    out = []
    for _ in range(int(n_blocks)):
        base = [random_phase_multisine(rng, ts_s, period_s, f_min_hz, f_max_hz, n_lines, rms, boost_below_hz)
                for rms in rms_nm]
        for m in range(n):
            out.append([dataclasses.replace(b, phases_rad=b.phases_rad + 2 * np.pi * i * m / n)
                        for i, b in enumerate(base)])
    return out


def orthogonal_frf(u: np.ndarray, y: np.ndarray, experiments: Sequence[Sequence[Multisine]], n_periods: int,
                   lead_samples: int, where: str = "record") -> MatrixEstimate:
    """Matrix FRF from blocks of orthogonal multisine experiments recorded back to back.

    Parameters
    ----------
    u : ndarray (T, n)
        Plant inputs (the commanded torques).
    y : ndarray (T, p)
        Plant outputs.
    experiments : sequence of sequences of Multisine
        As :func:`orthogonal_multisines` returns them: blocks of n experiments, n multisines each.
    n_periods, lead_samples : int
        Per experiment: ``lead_samples`` of cyclic prefix (dropped) and ``n_periods`` periods.
    where : str
        Name of the record for error messages.

    Returns
    -------
    MatrixEstimate
        G = mean_b(Y_b R_b^-1) mean_b(U_b R_b^-1)^-1 at the excited lines.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(experiments[0])
    first = experiments[0][0]
    n_per, lines = first.period_samples, first.lines
    if len(experiments) % n or any(len(e) != n for e in experiments):
        raise ValueError(f"{where}: {len(experiments)} experiments of {n} inputs; need whole blocks of {n} experiments")
    if any(s.period_samples != n_per or not np.array_equal(s.lines, lines) for e in experiments for s in e):
        raise ValueError(f"{where}: all multisines must share the period and the excited lines")
    block = int(lead_samples) + int(n_periods) * n_per
    n_exp = len(experiments)
    if u.shape != (n_exp * block, n) or y.shape[0] != u.shape[0]:
        raise ValueError(f"{where}: inputs {u.shape} and outputs {y.shape}; {n_exp} experiments of {lead_samples} + "
                         f"{n_periods} x {n_per} samples and {n} inputs need ({n_exp * block}, {n})")

    def spectra(x: np.ndarray) -> np.ndarray:
        """(experiments, lines, channels): period-averaged spectra at the excited lines."""
        seg = x.reshape(n_exp, block, -1)[:, int(lead_samples):]
        mean = seg.reshape(n_exp, int(n_periods), n_per, -1).mean(axis=1)
        return np.fft.rfft(mean, axis=1)[:, lines]

    n_blocks = n_exp // n
    # (blocks, K, channel, experiment in block)
    us = spectra(u).reshape(n_blocks, n, lines.size, n).transpose(0, 2, 3, 1)
    ys = spectra(y).reshape(n_blocks, n, lines.size, -1).transpose(0, 2, 3, 1)
    rs = np.array([[s.line_spectrum for s in e] for e in experiments]).reshape(n_blocks, n, n, lines.size)
    rs = rs.transpose(0, 3, 2, 1)

    def right_divide(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """a b^-1 over the leading axes."""
        return np.swapaxes(np.linalg.solve(np.swapaxes(b, -1, -2), np.swapaxes(a, -1, -2)), -1, -2)

    u_r, y_r = right_divide(us, rs), right_divide(ys, rs)
    if np.any(np.linalg.cond(u_r.mean(axis=0)) > 1e12):
        raise ValueError(f"{where}: the inputs do not separate at some line (U R^-1 is singular); is every "
                         "joint excited?")
    g = right_divide(y_r.mean(axis=0), u_r.mean(axis=0))
    if n_blocks > 1:
        per_block = right_divide(y_r, u_r)
        std = np.sqrt(np.sum(np.abs(per_block - per_block.mean(axis=0)) ** 2, axis=0) / ((n_blocks - 1) * n_blocks))
    else:
        std = np.full(g.shape, np.nan)
    return MatrixEstimate(first.freq_hz, g, std, n_blocks)


# ---------------------------------------------------------------------------------- model
def model_frf_matrix(arm: Arm, params: RobotParams, q0: np.ndarray, freq_hz: np.ndarray, coulomb: bool = True,
                     gravity_compensation: bool = True,
                     motor_velocity_rms_rad_s: float | np.ndarray = 0.0) -> np.ndarray:
    """The linearized arm's matrix FRF, commanded torques -> sampled [link angles; motor angles].

    The same plant as :func:`.linearize.measured_frf` (exact ZOH discretization, the drive
    delay, the drive's gravity compensation from the measured link angles as a static feedback,
    Coulomb friction as its equivalent damping), with no joint loop closed.

    Returns
    -------
    ndarray (K, 14, 7), complex
        Rows 0-6: link angles (G); rows 7-13: motor angles (H).
    """
    q0 = np.asarray(q0, dtype=float)
    a, b = linear_model(arm, params, q0, coulomb, motor_velocity_rms_rad_s)
    ad, bd = zoh(a, b, params.ts_s)
    z = np.exp(2j * np.pi * np.asarray(freq_hz, dtype=float) * params.ts_s)
    eye = np.eye(4 * N)
    p = np.linalg.solve(z[:, None, None] * eye - ad, np.broadcast_to(bd, (z.size, 4 * N, N)))[:, :2 * N]
    p = p * (z ** (-params.delay_samples))[:, None, None]
    if not gravity_compensation:
        return p
    dg = pin.computeGeneralizedGravityDerivatives(arm.model, arm.model.createData(), q0)
    feedback = np.zeros((N, 2 * N))
    feedback[:, :N] = dg  # applied = commanded + dg/dq q_meas
    # y = P (u + F y)  ->  y = (I - P F)^-1 P u
    return np.linalg.solve(np.eye(2 * N) - p @ feedback, p)


def closed_loop_plant(link: np.ndarray, motor: np.ndarray | None, bank: DriveBank, freq_hz: np.ndarray,
                      joint: int) -> np.ndarray:
    """Joint ``joint``'s plant, torque -> its link angle, with every other joint's loop of ``bank`` closed.

    With u_o = -C_o m_o for the other joints o, m_o their fed-back angles (link: rows of G, motor:
    rows of H) and u_j the joint's own input,

        g_eff = g_jj - g_jo (I + C_o F_oo)^-1 C_o F_oj,   F = G or H row by row,

    which is what a single-joint measurement with the others held measures (:mod:`.measurement`).

    Parameters
    ----------
    link : ndarray (K, 7, 7)
        G, torques -> link angles.
    motor : ndarray (K, 7, 7) or None
        H, torques -> motor angles; needed when a loop feeds back the motor angle.
    bank : DriveBank
        The loops (joint ``joint``'s own is ignored).
    freq_hz : ndarray (K,)
    joint : int
        1..7.

    Returns
    -------
    ndarray (K,), complex
    """
    j = int(joint) - 1
    others = [o for o in range(N) if o != j]
    rows = []
    for o in others:
        drive = bank.drives[o]
        if drive.feedback == "motor" and motor is None:
            raise ValueError(f"joint {o + 1}'s loop feeds back the motor angle: pass the motor-angle matrix H")
        rows.append((motor if drive.feedback == "motor" else link)[:, o, :])
    f = np.stack(rows, axis=1)  # (K, 6, 7): fed-back angles of the others per torque
    omega = 2 * np.pi * np.asarray(freq_hz, dtype=float)
    c = np.stack([bank.drives[o].controller.evaluate(omega) for o in others], axis=1)  # (K, 6)
    c_f = c[:, :, None] * f  # C_o F_o.
    lhs = np.eye(N - 1) + c_f[:, :, others]
    x = np.linalg.solve(lhs, c_f[:, :, j:j + 1])[:, :, 0]  # (I + C_o F_oo)^-1 C_o F_oj
    return link[:, j, j] - np.einsum("ko,ko->k", link[:, j, others], x)


# ---------------------------------------------------------------------------------- poses
def drumming_workspace(arm: Arm, margin_rad: float = WORKSPACE_MARGIN_RAD) -> tuple[np.ndarray, np.ndarray]:
    """Joint-space box of the drumming task (both transition speeds), widened by ``margin_rad``,
    inside the joint limits (a margin away from them)."""
    from .drumming import plan_drumming
    from .drums import load_drums

    plan = plan_drumming(arm, load_drums(), 1.0, 0.01)
    lo, hi = arm.lower_limits_rad, arm.upper_limits_rad
    span = hi - lo
    lo, hi = lo + LIMIT_MARGIN * span, hi - LIMIT_MARGIN * span
    return np.maximum(plan.q.min(axis=0) - margin_rad, lo), np.minimum(plan.q.max(axis=0) + margin_rad, hi)


def choose_coupled_configurations(arm: Arm, n_configs: int, seed: int = 0, n_samples: int = 3000) -> np.ndarray:
    """``n_configs`` poses spreading the link inertias of joints 1-3 over the drumming workspace.

    Candidates are drawn uniformly inside :func:`drumming_workspace` (stick tip above
    :data:`.measurement.MIN_TIP_HEIGHT_M`); in the space of (log M11, log M22, log M33), each
    axis scaled to unit range, the candidate of smallest M11 comes first and each next one is
    the candidate farthest from those already chosen (maximin), which takes the corners of the
    inertia range first. Returned sorted by M11, shape (n_configs, 7).
    """
    if isinstance(n_configs, bool) or int(n_configs) != n_configs or not 1 <= n_configs <= MAX_CONFIGS:
        raise ValueError(f"number of configurations {n_configs!r} must be an integer 1..{MAX_CONFIGS}")
    rng = np.random.default_rng(seed)
    lo, hi = drumming_workspace(arm)
    data = arm.model.createData()
    poses, inertia = [], []
    for q in lo + (hi - lo) * rng.random((n_samples, N)):
        pin.framesForwardKinematics(arm.model, data, q)
        if data.oMf[arm.tip_frame_id].translation[2] < MIN_TIP_HEIGHT_M:
            continue
        poses.append(q)
        inertia.append(pin.crba(arm.model, data, q).diagonal()[:3])
    poses_a = np.array(poses)
    x = np.log(np.array(inertia))
    x = (x - x.min(axis=0)) / np.maximum(np.ptp(x, axis=0), 1e-12)
    chosen = [int(np.argmin(x[:, 0]))]
    dist = np.linalg.norm(x - x[chosen[0]], axis=1)
    for _ in range(int(n_configs) - 1):
        pick = int(np.argmax(dist))
        chosen.append(pick)
        dist = np.minimum(dist, np.linalg.norm(x - x[pick], axis=1))
    chosen.sort(key=lambda i: x[i, 0])
    return poses_a[chosen]


# ----------------------------------------------------------------------------- the measurement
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


def _measure_pose(params: RobotParams, q0: np.ndarray, controllers: Mapping[int, Controller] | None,
                  options: CoupledOptions, seed: int, index: int, lead_s: float):
    """One pose: simulate every experiment back to back and estimate G and H (a worker's job)."""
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
    res = sim.run(x0, bank, reference, ff, controller_state=bank.initial_state())
    where = f"coupled measurement, pose {index + 1}"
    est = orthogonal_frf(res.tau_cmd, np.hstack([res.q_meas, res.theta_meas]), experiments, options.n_periods,
                         lead, where)
    block = ff.shape[0] // len(experiments)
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


def measure_coupled(n_configs: int = 8, seed: int = 0, controllers: Mapping[int, Controller] | None = None,
                    options: CoupledOptions | None = None, params: RobotParams | None = None,
                    poses: np.ndarray | None = None, workers: int | None = None) -> CoupledMeasurement:
    """Measure the 7 x 7 FRF matrix (motor torques -> link angles) at ``n_configs`` poses.

    Parameters
    ----------
    n_configs : int
        Poses from :func:`choose_coupled_configurations`.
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
    if workers == 1 or len(poses) == 1:
        results = [_measure_pose(*job) for job in jobs]
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=_pool_context(), initializer=end_with_parent) as pool:
            results = list(pool.map(_measure_pose, *zip(*jobs)))
    data = arm.model.createData()
    names = [f"p{i + 1}" for i in range(len(poses))]
    thetas = [mass_matrix(arm, data, q).diagonal().copy() for q in poses]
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
    link = FRFMatrixData.from_arrays(freq, [e.response[:, :N] for e in ests], names, LABELS, thetas, list(poses),
                                     meta, "matrix")
    motor_meta = dict(meta, output="motor encoder angles, rows")
    motor = FRFMatrixData.from_arrays(freq, [e.response[:, N:] for e in ests], names, LABELS, thetas, list(poses),
                                      motor_meta, "matrix-motor")
    return CoupledMeasurement(
        frf=link, motor=motor, std=[e.std[:, :N] for e in ests], motor_std=[e.std[:, N:] for e in ests],
        poses=poses, motor_velocity_rms_rad_s=[r[1] for r in results], drives=[r[2] for r in results],
        simulated_s=float(sum(r[3] for r in results)), wall_s=time.perf_counter() - t0)


@dataclass(frozen=True)
class ModelErrors:
    """A measured matrix against the linearized model at one pose, per line.

    Attributes
    ----------
    freq_hz : ndarray (K,)
    diagonal : ndarray (K, 7)
        |G_jj - G_jj,model| / |G_jj,model|.
    coupling : ndarray (K, 7, 7)
        |G_ij - G_ij,model| / sqrt(|G_ii,model G_jj,model|): every element's error on the scale
        of its row's and column's diagonal (0 on the diagonal itself).
    z : ndarray (K, 7, 7)
        |G - G_model| / std: the error in units of the estimate's standard deviation.
    """

    freq_hz: np.ndarray
    diagonal: np.ndarray
    coupling: np.ndarray
    z: np.ndarray


def model_errors(measurement: CoupledMeasurement, params: RobotParams | None = None) -> list[ModelErrors]:
    """Each pose's measured G against :func:`model_frf_matrix` at its pose and motor velocity rms.

    The model's Coulomb friction is its best linear approximation at the measured motor
    velocities (:func:`.linearize.coulomb_equivalent_damping`), which the estimate converges to.
    """
    params = params or load_params()
    arm = build_arm(params)
    out = []
    for c, std, v in zip(measurement.frf.configs, measurement.std, measurement.motor_velocity_rms_rad_s):
        g = model_frf_matrix(arm, params, c.pose, c.freq_hz, motor_velocity_rms_rad_s=v)[:, :N]
        diff = np.abs(c.response - g)
        diag = np.abs(np.diagonal(g, axis1=1, axis2=2))
        coupling = diff / np.sqrt(diag[:, :, None] * diag[:, None, :])
        coupling[:, np.arange(N), np.arange(N)] = 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            z = diff / std
        out.append(ModelErrors(c.freq_hz, np.diagonal(diff, axis1=1, axis2=2) / diag, coupling, z))
    return out

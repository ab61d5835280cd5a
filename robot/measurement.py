"""FRF measurement on the simulated arm: one joint at a time, multisine on its motor torque.

Protocol (like a measurement on the real robot):

- the drive compensates gravity from the measured link angles (like the Panda's torque
  interface), and every joint is under a motor-side PD loop: the measured
  joint's loop is low-bandwidth (``MEASURED_BANDWIDTH_HZ``), it only keeps the pose; the other
  joints are held by stiff loops (``HOLD_BANDWIDTH_HZ``). Motor-side (collocated) PD loops are
  stable for any gains on a flexible joint;
- random-phase multisines (0.1-100 Hz, 10 s period; ``n_realizations`` realizations back to
  back, each after a ``settle_s`` cyclic prefix that is discarded) are added to the measured
  joint's commanded torque, and G is averaged over realizations (:func:`.estimate.realizations_frf`).
  The residual Coulomb friction is not linear at these motions (motor velocities well above its
  smoothing velocity): it behaves as an extra viscous friction (its best linear approximation,
  which the average converges to; :func:`.linearize.coulomb_equivalent_damping` at the measured
  motor velocity rms) plus a periodic distortion. A Schroeder multisine stacks that distortion
  coherently on the lowest lines, where the pose-holding loop leaves only ~1 % of the excitation
  at the plant input, and period averaging cannot remove it; random phases spread it, averaging
  realizations shrinks it, and the lines below ``BOOST_BELOW_HZ`` get more amplitude;
- G = link angle / commanded motor torque of that joint. The commanded torque is the one the
  joint controller outputs (on top of the drive's gravity compensation), before the drive's
  one-sample delay and zero-order hold, so G holds both: a discrete controller C(z) closes the
  loop C G exactly at 1 kHz.

``theta`` of a configuration is the joint's reflected link inertia M(q)[j, j] (kg m^2): the
link-side inertia seen by that joint with the other joints locked.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pinocchio as pin

from fjrtune.solver.frf import FRFData

from .drives import DriveBank, JointDrive, pd_controller, pd_gains
from .estimate import PeriodicFRF, realizations_frf
from .model import Arm, build_arm, mass_matrix
from ._multisine import Multisine, random_phase_multisine
from .params import N_JOINTS, RobotParams, load_params
from ._simulator import Simulator, equilibrium_state

MEASURED_BANDWIDTH_HZ = 1.0
HOLD_BANDWIDTH_HZ = 5.0
# RMS of the multisine torque per joint (Nm): large enough above quantization and noise,
# small enough for small motions (the linearization holds) and no saturation.
EXCITATION_RMS_NM = (3.0, 3.0, 2.0, 2.0, 0.4, 0.4, 0.15)
# Below this frequency the line amplitudes grow as 1/f (the measured joint's 1 Hz loop leaves
# a fraction ~(f / 1 Hz)^2 of the excitation at the plant input there).
BOOST_BELOW_HZ = 1.0
# Keep sampled poses this fraction of each joint's range away from its limits.
LIMIT_MARGIN = 0.03
MIN_TIP_HEIGHT_M = 0.15


@dataclass(frozen=True)
class MeasurementOptions:
    """Settings of one FRF measurement."""

    period_s: float = 10.0
    n_realizations: int = 3
    n_periods: int = 1  # per realization
    settle_s: float = 2.0  # cyclic prefix before each realization's periods, discarded (transient)
    n_lines: int = 200
    f_min_hz: float = 0.1
    f_max_hz: float = 100.0
    excitation_rms_nm: float | None = None  # default EXCITATION_RMS_NM[joint - 1]
    boost_below_hz: float = BOOST_BELOW_HZ

    def __post_init__(self) -> None:
        for name in ("n_realizations", "n_periods"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"measurement option {name}={value!r} must be an integer >= 1")
        if not 0.0 <= self.settle_s <= self.period_s:
            raise ValueError(f"measurement option settle_s={self.settle_s!r} must lie in [0, period_s={self.period_s}]")

    @property
    def simulated_s(self) -> float:
        """Simulated time per pose."""
        return self.n_realizations * (self.settle_s + self.n_periods * self.period_s)


@dataclass
class JointMeasurement:
    """The FRFs of one joint and how they were obtained."""

    frf: FRFData
    poses: np.ndarray
    estimates: list[PeriodicFRF] = field(default_factory=list)
    motor_velocity_rms_rad_s: list[np.ndarray] = field(default_factory=list)  # per pose, all 7 motors
    simulated_s: float = 0.0
    wall_s: float = 0.0


def check_joint(joint: int) -> int:
    if isinstance(joint, bool) or int(joint) != joint or not 1 <= int(joint) <= N_JOINTS:
        raise ValueError(f"joint {joint!r} must be an integer 1..{N_JOINTS}")
    return int(joint)


def choose_configurations(arm: Arm, joint: int, n_configs: int, seed: int = 0, n_samples: int = 3000) -> np.ndarray:
    """``n_configs`` poses spanning the joint's reflected-inertia range (log-spaced targets).

    Poses are drawn uniformly inside the joint limits (a margin away from them), keeping those
    with the stick tip above ``MIN_TIP_HEIGHT_M``; for each log-spaced target between the smallest
    and largest M[j, j] found, the sample closest in log inertia is taken. Returned sorted by
    inertia, shape (n_configs, 7).
    """
    joint = check_joint(joint)
    if isinstance(n_configs, bool) or int(n_configs) != n_configs or not 1 <= n_configs <= 64:
        raise ValueError(f"number of configurations {n_configs!r} must be an integer 1..64")
    rng = np.random.default_rng(seed)
    lo, hi = arm.lower_limits_rad, arm.upper_limits_rad
    span = hi - lo
    lo, hi = lo + LIMIT_MARGIN * span, hi - LIMIT_MARGIN * span
    data = arm.model.createData()
    poses, inertia = [], []
    for q in lo + (hi - lo) * rng.random((n_samples, N_JOINTS)):
        pin.framesForwardKinematics(arm.model, data, q)
        if data.oMf[arm.tip_frame_id].translation[2] < MIN_TIP_HEIGHT_M:
            continue
        poses.append(q)
        inertia.append(pin.crba(arm.model, data, q)[joint - 1, joint - 1])
    poses_a, log_i = np.array(poses), np.log(np.array(inertia))
    targets = np.linspace(log_i.min(), log_i.max(), int(n_configs))
    chosen: list[int] = []
    for t in targets:
        order = np.argsort(np.abs(log_i - t))
        pick = next(int(i) for i in order if int(i) not in chosen)
        chosen.append(pick)
    chosen.sort(key=lambda i: log_i[i])
    return poses_a[chosen]


def measurement_drives(arm: Arm, params: RobotParams, q0: np.ndarray, joint: int) -> DriveBank:
    """Motor-side PD loops: low-bandwidth on ``joint``, stiff on the others."""
    data = arm.model.createData()
    m = mass_matrix(arm, data, q0).diagonal()
    drives = []
    for j in range(N_JOINTS):
        bw = MEASURED_BANDWIDTH_HZ if j == joint - 1 else HOLD_BANDWIDTH_HZ
        kp, kd = pd_gains(m[j] + params.motor_inertia_kgm2[j], bw)
        drives.append(JointDrive(pd_controller(kp, kd, params.ts_s), "motor"))
    return DriveBank.from_drives(drives)


def measure_pose(sim: Simulator, q0: np.ndarray, joint: int, excitations: list[Multisine],
                 options: MeasurementOptions) -> tuple[PeriodicFRF, np.ndarray, float]:
    """Run the protocol at one pose with the given realizations.

    Returns the estimate, the rms of the 7 motor velocities over the averaged periods (rad/s)
    and the wall time of the simulation.
    """
    arm, params = sim.arm, sim.params
    j = joint - 1
    x0 = equilibrium_state(arm, params, q0)
    bank = measurement_drives(arm, params, q0, joint)
    lead = int(round(options.settle_s / params.ts_s))
    signal = np.concatenate([e.signal(options.n_periods, lead) for e in excitations])
    n = signal.size
    reference = np.zeros((n, 2 * N_JOINTS))
    reference[:, N_JOINTS:] = x0[N_JOINTS:2 * N_JOINTS]
    feedforward = np.zeros((n, N_JOINTS))
    feedforward[:, j] = signal
    res = sim.run(x0, bank, reference, feedforward)
    est = realizations_frf(res.tau_cmd[:, j], res.q_meas[:, j], excitations, options.n_periods, lead,
                           where=f"joint {joint} measurement")
    block = n // len(excitations)
    kept = (np.arange(n) % block) >= lead
    velocity_rms = np.sqrt(np.mean(res.theta_dot[kept] ** 2, axis=0))
    return est, velocity_rms, res.wall_s


def measure_joint(joint: int, n_configs: int = 8, seed: int = 0, options: MeasurementOptions | None = None,
                  params: RobotParams | None = None, poses: np.ndarray | None = None,
                  progress: Callable[[str, int, int], None] | None = None) -> JointMeasurement:
    """Measure one joint's FRFs at ``n_configs`` configurations spread over its inertia range.

    Parameters
    ----------
    joint : int
        1..7.
    n_configs : int
    seed : int
        Seeds the pose sampling and the torque noise.
    options : MeasurementOptions, optional
    params : RobotParams, optional
        Default: the bundled robot parameters.
    poses : ndarray (n, 7), optional
        Measure at these poses instead of choosing them.
    progress : callable, optional
        ``progress("configurations measured", k, n)`` after each configuration.

    Returns
    -------
    JointMeasurement
        ``frf`` has metadata joint, units rad/Nm, ts_s, source, and theta = M(q)[j, j].
    """
    joint = check_joint(joint)
    options = options or MeasurementOptions()
    params = params or load_params()
    arm = build_arm(params)
    if poses is None:
        poses = choose_configurations(arm, joint, n_configs, seed)
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    rms = options.excitation_rms_nm if options.excitation_rms_nm is not None else EXCITATION_RMS_NM[joint - 1]
    data = arm.model.createData()
    t0 = time.perf_counter()
    estimates, velocities, thetas, wall = [], [], [], 0.0
    for i, q0 in enumerate(poses):
        sim = Simulator(arm, params, seed=seed * 1000 + i)
        phases = np.random.default_rng([seed, i])
        excitations = [random_phase_multisine(phases, params.ts_s, options.period_s, options.f_min_hz,
                                              options.f_max_hz, options.n_lines, rms, options.boost_below_hz)
                       for _ in range(options.n_realizations)]
        est, vel, w = measure_pose(sim, q0, joint, excitations, options)
        estimates.append(est)
        velocities.append(vel)
        wall += w
        thetas.append(float(mass_matrix(arm, data, q0)[joint - 1, joint - 1]))
        if progress is not None:
            progress("configurations measured", i + 1, len(poses))
    names = [f"p{i + 1}" for i in range(len(poses))]
    noise = ";".join(f"{n}={float(np.median(e.rel_std)):.3g}" for n, e in zip(names, estimates))
    n_lines = estimates[0].freq_hz.size
    meta = {
        "joint": str(joint),
        "units": "rad/Nm",
        "ts_s": repr(params.ts_s),
        "source": "fjrtune simulated flexible-joint Panda, multisine measurement",
        "input": "commanded motor torque on top of the drive's gravity compensation (before the 1-sample delay and zero-order hold)",
        "output": "link encoder angle",
        "theta": "reflected link inertia M(q)[j,j] in kg m^2 (other joints locked)",
        "excitation": f"random-phase multisine, {n_lines} lines {options.f_min_hz}-{options.f_max_hz} Hz, "
                      f"period {options.period_s} s, {rms} Nm rms flat spectrum, amplitude x {options.boost_below_hz:g} Hz / f "
                      f"below {options.boost_below_hz:g} Hz; {options.n_realizations} realizations of "
                      f"{options.settle_s:g} s discarded lead-in + {options.n_periods} period(s)",
        "estimate": "best linear approximation: mean over realizations of Y/R divided by mean of U/R",
        "seed": str(seed),
        "noise_rel_std_median": noise,
        "motor_velocity_rms": "rms of the 7 motor velocities (rad/s) over the averaged periods, per configuration; "
                              "the linearized model's Coulomb friction at these values is what the FRF converges to",
    }
    for n, q in zip(names, poses):
        meta[f"pose.{n}"] = " ".join(f"{v:.6f}" for v in q)
    for n, v in zip(names, velocities):
        meta[f"motor_velocity_rms.{n}"] = " ".join(f"{x:.5g}" for x in v)
    frf = FRFData.from_arrays([e.freq_hz for e in estimates], [e.response for e in estimates], names=names,
                              thetas=thetas, metadata=meta, source=f"joint{joint}")
    return JointMeasurement(frf=frf, poses=poses, estimates=estimates, motor_velocity_rms_rad_s=velocities,
                            simulated_s=len(poses) * options.simulated_s,
                            wall_s=time.perf_counter() - t0)

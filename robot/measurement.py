"""FRF measurement on the simulated arm: one joint at a time, multisine on its motor torque.

Protocol (like a measurement on the real robot):

- the drive compensates gravity from the measured link angles (like the Panda's torque
  interface), and every joint is under a motor-side PD loop: the measured
  joint's loop is low-bandwidth (``MEASURED_BANDWIDTH_HZ``), it only keeps the pose; the other
  joints are held by stiff loops (``HOLD_BANDWIDTH_HZ``). Motor-side (collocated) PD loops are
  stable for any gains on a flexible joint;
- a periodic Schroeder multisine (0.1-100 Hz, 10 s period) is added to the measured joint's
  commanded torque; the first period is discarded, the rest averaged (:mod:`.estimate`);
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

import numpy as np
import pinocchio as pin

from fjrtune.solver.frf import FRFData

from .drives import DriveBank, JointDrive, pd_controller, pd_gains
from .estimate import PeriodicFRF, periodic_frf
from .model import Arm, build_arm, mass_matrix
from .multisine import Multisine, schroeder_multisine
from .params import N_JOINTS, RobotParams, load_params
from .simulator import Simulator, equilibrium_state

MEASURED_BANDWIDTH_HZ = 1.0
HOLD_BANDWIDTH_HZ = 5.0
# RMS of the multisine torque per joint (Nm): large enough above quantization and noise,
# small enough for small motions (the linearization holds) and no saturation.
EXCITATION_RMS_NM = (3.0, 3.0, 2.0, 2.0, 0.4, 0.4, 0.15)
# Keep sampled poses this fraction of each joint's range away from its limits.
LIMIT_MARGIN = 0.03
MIN_TIP_HEIGHT_M = 0.15


@dataclass(frozen=True)
class MeasurementOptions:
    """Settings of one FRF measurement."""

    period_s: float = 10.0
    n_periods: int = 4
    discard_periods: int = 1
    n_lines: int = 200
    f_min_hz: float = 0.1
    f_max_hz: float = 100.0
    excitation_rms_nm: float | None = None  # default EXCITATION_RMS_NM[joint - 1]


@dataclass
class JointMeasurement:
    """The FRFs of one joint and how they were obtained."""

    frf: FRFData
    poses: np.ndarray
    estimates: list[PeriodicFRF] = field(default_factory=list)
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


def measure_pose(sim: Simulator, q0: np.ndarray, joint: int, excitation: Multisine,
                 options: MeasurementOptions) -> tuple[PeriodicFRF, float]:
    """Run the protocol at one pose; returns the estimate and the wall time of the simulation."""
    arm, params = sim.arm, sim.params
    j = joint - 1
    x0 = equilibrium_state(arm, params, q0)
    bank = measurement_drives(arm, params, q0, joint)
    n = excitation.period_samples * options.n_periods
    reference = np.zeros((n, 2 * N_JOINTS))
    reference[:, N_JOINTS:] = x0[N_JOINTS:2 * N_JOINTS]
    feedforward = np.zeros((n, N_JOINTS))
    feedforward[:, j] = excitation.signal(options.n_periods)
    res = sim.run(x0, bank, reference, feedforward)
    est = periodic_frf(res.tau_cmd[:, j], res.q_meas[:, j], excitation.period_samples, params.ts_s,
                       lines=excitation.lines, discard_periods=options.discard_periods,
                       where=f"joint {joint} measurement")
    return est, res.wall_s


def measure_joint(joint: int, n_configs: int = 8, seed: int = 0, options: MeasurementOptions | None = None,
                  params: RobotParams | None = None, poses: np.ndarray | None = None) -> JointMeasurement:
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
    excitation = schroeder_multisine(params.ts_s, options.period_s, options.f_min_hz, options.f_max_hz,
                                     options.n_lines, rms)
    data = arm.model.createData()
    t0 = time.perf_counter()
    estimates, thetas, wall = [], [], 0.0
    for i, q0 in enumerate(poses):
        sim = Simulator(arm, params, seed=seed * 1000 + i)
        est, w = measure_pose(sim, q0, joint, excitation, options)
        estimates.append(est)
        wall += w
        thetas.append(float(mass_matrix(arm, data, q0)[joint - 1, joint - 1]))
    names = [f"p{i + 1}" for i in range(len(poses))]
    noise = ";".join(f"{n}={float(np.median(e.rel_std)):.3g}" for n, e in zip(names, estimates))
    meta = {
        "joint": str(joint),
        "units": "rad/Nm",
        "ts_s": repr(params.ts_s),
        "source": "fjrtune simulated flexible-joint Panda, multisine measurement",
        "input": "commanded motor torque on top of the drive's gravity compensation (before the 1-sample delay and zero-order hold)",
        "output": "link encoder angle",
        "theta": "reflected link inertia M(q)[j,j] in kg m^2 (other joints locked)",
        "excitation": f"Schroeder multisine, {excitation.lines.size} lines {options.f_min_hz}-{options.f_max_hz} Hz, "
                      f"period {options.period_s} s, {options.n_periods} periods ({options.discard_periods} discarded), "
                      f"{rms} Nm rms",
        "seed": str(seed),
        "noise_rel_std_median": noise,
    }
    for n, q in zip(names, poses):
        meta[f"pose.{n}"] = " ".join(f"{v:.6f}" for v in q)
    frf = FRFData.from_arrays([e.freq_hz for e in estimates], [e.response for e in estimates], names=names,
                              thetas=thetas, metadata=meta, source=f"joint{joint}")
    return JointMeasurement(frf=frf, poses=poses, estimates=estimates,
                            simulated_s=len(poses) * options.n_periods * options.period_s,
                            wall_s=time.perf_counter() - t0)

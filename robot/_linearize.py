"""The flexible-joint arm linearized about a static pose, and its frequency responses.

About the equilibrium (q0, theta0 = q0 + K^-1 g(q0)), with small deviations:

    M(q0) dq'' + dg/dq(q0) dq = K (dtheta - dq) + D (dtheta' - dq')
    B dtheta'' + K (dtheta - dq) + D (dtheta' - dq') + (fv + fc / v_eps) dtheta' = du

(Coriolis terms vanish at zero velocity). Coulomb friction fc tanh(theta' / v_eps) enters as an
equivalent viscous friction (:func:`coulomb_equivalent_damping`): its slope at rest fc / v_eps
for vanishing motion, or, for a motor velocity of Gaussian distribution (a random-phase
multisine), E[d friction / d theta'] (Bussgang): the best linear approximation of the friction,
which is what a multisine FRF measurement converges to. The drive's gravity compensation g(q_meas) is a static feedback dg/dq(q0) dq_meas inside the command
(``gravity_compensation``). The continuous model is discretized exactly with a zero-order hold at the drive's sample time and the
drive delay is added, so :func:`measured_frf` is what :mod:`.measurement` should measure up to
nonlinearity and noise.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import scipy.linalg

from .drives import DriveBank
from .model import Arm, mass_matrix
from .params import N_JOINTS, RobotParams

N = N_JOINTS


def coulomb_equivalent_damping(params: RobotParams, motor_velocity_rms_rad_s: float | np.ndarray = 0.0) -> np.ndarray:
    """Equivalent viscous friction (Nm s/rad, per joint) of the smoothed Coulomb friction.

    fc E[sech^2(v / v_eps)] / v_eps for a motor velocity v ~ N(0, rms^2): by Bussgang's theorem
    the best linear approximation of fc tanh(v / v_eps) under Gaussian motion; rms 0 gives the
    slope at rest fc / v_eps.
    """
    rms = np.broadcast_to(np.asarray(motor_velocity_rms_rad_s, dtype=float), (N,))
    if np.any(~np.isfinite(rms)) or np.any(rms < 0):
        raise ValueError(f"motor velocity rms {rms.tolist()} rad/s must be finite and >= 0")
    x = np.linspace(-8.0, 8.0, 4001)  # standard normal variable; the step resolves sech^2 up to rms ~ 100 v_eps
    pdf = np.exp(-0.5 * x**2) / np.sqrt(2 * np.pi)
    e = np.exp(-2.0 * np.abs(np.outer(rms / params.coulomb_velocity_rad_s, x)))
    slope_share = np.trapezoid(pdf * 4.0 * e / (1.0 + e) ** 2, x, axis=1)  # sech^2, overflow-free
    return params.coulomb_friction_nm / params.coulomb_velocity_rad_s * slope_share


def linear_model(arm: Arm, params: RobotParams, q0: np.ndarray, coulomb: bool = True,
                 motor_velocity_rms_rad_s: float | np.ndarray = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A, B): state [dq, dtheta, dq', dtheta'], input the motor torques.

    ``coulomb`` False drops the Coulomb friction; otherwise it enters by
    :func:`coulomb_equivalent_damping` at ``motor_velocity_rms_rad_s`` (scalar or per joint).
    """
    data = arm.model.createData()
    q0 = np.asarray(q0, dtype=float)
    m = mass_matrix(arm, data, q0)
    dg = pin.computeGeneralizedGravityDerivatives(arm.model, data, q0).copy()
    k = np.diag(params.stiffness_nm_per_rad)
    d = np.diag(params.damping_nms_per_rad)
    fric = params.viscous_friction_nms_per_rad + (coulomb_equivalent_damping(params, motor_velocity_rms_rad_s) if coulomb else 0.0)
    binv = np.diag(1.0 / params.motor_inertia_kgm2)
    minv = np.linalg.inv(m)
    a = np.zeros((4 * N, 4 * N))
    a[:N, 2 * N:3 * N] = np.eye(N)
    a[N:2 * N, 3 * N:] = np.eye(N)
    a[2 * N:3 * N, :N] = -minv @ (k + dg)
    a[2 * N:3 * N, N:2 * N] = minv @ k
    a[2 * N:3 * N, 2 * N:3 * N] = -minv @ d
    a[2 * N:3 * N, 3 * N:] = minv @ d
    a[3 * N:, :N] = binv @ k
    a[3 * N:, N:2 * N] = -binv @ k
    a[3 * N:, 2 * N:3 * N] = binv @ d
    a[3 * N:, 3 * N:] = -binv @ (d + np.diag(fric))
    b = np.zeros((4 * N, N))
    b[3 * N:] = binv
    return a, b


def zoh(a: np.ndarray, b: np.ndarray, ts_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization."""
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a
    big[:n, n:] = b
    e = scipy.linalg.expm(big * ts_s)
    return e[:n, :n], e[:n, n:]


def _frozen_at_pose(arm: Arm, bank: DriveBank, q0: np.ndarray) -> DriveBank:
    """``bank`` with its scheduled joints frozen at theta = M(q0)[j, j] (the bank itself without any)."""
    if not bank.scheduled_joints:
        return bank
    return bank.frozen(np.diag(mass_matrix(arm, arm.model.createData(), np.asarray(q0, dtype=float))))


def _gravity_gain(arm: Arm, q0: np.ndarray) -> np.ndarray:
    data = arm.model.createData()
    return pin.computeGeneralizedGravityDerivatives(arm.model, data, np.asarray(q0, dtype=float)).copy()


def measured_frf(arm: Arm, params: RobotParams, q0: np.ndarray, joint: int, bank: DriveBank,
                 freq_hz: np.ndarray, coulomb: bool = True, gravity_compensation: bool = True,
                 motor_velocity_rms_rad_s: float | np.ndarray = 0.0) -> np.ndarray:
    """Commanded torque -> sampled link angle of ``joint`` with the other joints under ``bank``.

    The loop of ``joint`` itself is left open (the indirect estimate removes it); the others'
    discrete controllers act on their measured angles with the drive delay, as in the simulator.
    Coulomb friction as in :func:`linear_model`; pass the measurement's motor velocity rms to
    compare with a multisine measurement. Scheduled joints are frozen at M(q0)[j, j].
    """
    j = int(joint) - 1
    bank = _frozen_at_pose(arm, bank, q0)
    a, b = linear_model(arm, params, q0, coulomb, motor_velocity_rms_rad_s)
    ad, bd = zoh(a, b, params.ts_s)
    z = np.exp(2j * np.pi * np.asarray(freq_hz, dtype=float) * params.ts_s)
    delay = z ** (-params.delay_samples)
    out = np.empty(z.size, dtype=complex)
    eye = np.eye(4 * N)
    # controller matrix C(z): 7 x 14 on [link angles; motor angles]
    ctrl = [(d.controller, (i if d.feedback == "link" else N + i)) for i, d in enumerate(bank.drives)]
    # the drive adds dg/dq dq_meas to every command: as "-C y" that is C = -dg/dq on the link angles
    c_grav = np.zeros((N, 2 * N))
    if gravity_compensation:
        c_grav[:, :N] = -_gravity_gain(arm, q0)
    for i, zi in enumerate(z):
        p = np.linalg.solve(zi * eye - ad, bd)[: 2 * N] * delay[i]  # 14 x 7, sampled [q; theta]
        c = c_grav.astype(complex)
        for r, (cont, colx) in enumerate(ctrl):
            if r != j:
                # += : the gravity feedback on the same link angle stays (the drive adds both)
                c[r, colx] += np.polyval(cont.num, zi) / np.polyval(cont.den, zi)
        # y = P (w e_j - C y)  ->  y = (I + P C)^-1 P e_j w
        y = np.linalg.solve(np.eye(2 * N) + p @ c, p[:, j])
        out[i] = y[j]
    return out


def locked_resonances_hz(arm: Arm, params: RobotParams, q0: np.ndarray, joint: int,
                         gravity_compensation: bool = True) -> np.ndarray:
    """Undamped natural frequencies with every motor but ``joint``'s locked (its motor free).

    The link side stays flexible in every joint; the free motor receives the drive's gravity
    compensation dg/dq dq (without delay). Sorted, in Hz.
    """
    j = int(joint) - 1
    data = arm.model.createData()
    m = mass_matrix(arm, data, np.asarray(q0, dtype=float))
    dg = pin.computeGeneralizedGravityDerivatives(arm.model, data, np.asarray(q0, dtype=float)).copy()
    k = params.stiffness_nm_per_rad
    # coordinates: 7 link angles + the free motor angle
    mass = np.zeros((N + 1, N + 1))
    mass[:N, :N] = m
    mass[N, N] = params.motor_inertia_kgm2[j]
    stiff = np.zeros((N + 1, N + 1))
    stiff[:N, :N] = np.diag(k) + dg
    stiff[N, N] = k[j]
    stiff[j, N] = stiff[N, j] = -k[j]
    if gravity_compensation:
        stiff[N, :N] -= dg[j]
    w2 = np.sort(np.real(scipy.linalg.eigvals(stiff, mass)))
    return np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi)


def closed_loop_poles(arm: Arm, params: RobotParams, q0: np.ndarray, bank: DriveBank, coulomb: bool = False,
                      gravity_compensation: bool = True) -> np.ndarray:
    """Eigenvalues (z-plane) of the linearized arm under ``bank`` at pose ``q0``, drive delay included.

    All magnitudes < 1 means the controllers stabilize the arm at that pose. A scheduled joint
    is frozen at the pose's M(q0)[j, j] (what its drive runs there while the arm rests).
    """
    bank = _frozen_at_pose(arm, bank, q0)
    a, b = linear_model(arm, params, q0, coulomb)
    ad, bd = zoh(a, b, params.ts_s)
    nc = bank.n_states
    g = bank.G
    cc, dc, ac, bc = g[:N, :nc], g[:N, nc:].copy(), g[N:, :nc], g[N:, nc:]
    if gravity_compensation:  # u = ... + dg/dq m_q, and the bank's output is D (r - m)
        dc[:, :N] -= _gravity_gain(arm, q0)
    cm = np.zeros((2 * N, 4 * N))
    cm[:, :2 * N] = np.eye(2 * N)
    nd = N * params.delay_samples
    n = 4 * N + nd + nc
    big = np.zeros((n, n))
    big[:4 * N, :4 * N] = ad
    if nd:
        big[:4 * N, 4 * N + nd - N:4 * N + nd] = bd          # oldest delayed command is applied
        big[4 * N:4 * N + N, 4 * N + nd:] = cc
        big[4 * N:4 * N + N, :4 * N] = -dc @ cm
        for i in range(1, params.delay_samples):              # shift register
            big[4 * N + i * N:4 * N + (i + 1) * N, 4 * N + (i - 1) * N:4 * N + i * N] = np.eye(N)
    else:
        big[:4 * N, :4 * N] += -bd @ dc @ cm
        big[:4 * N, 4 * N:] = bd @ cc
    big[4 * N + nd:, 4 * N + nd:] = ac
    big[4 * N + nd:, :4 * N] = -bc @ cm
    return np.linalg.eigvals(big)

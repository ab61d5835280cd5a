"""The linearized arm's matrix FRF, and one joint's plant with the other joints' loops closed on
a matrix FRF (measured or modelled)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .drives import DriveBank
from ._linearize import linear_model, zoh
from .model import Arm
from .params import N_JOINTS, RobotParams

N = N_JOINTS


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


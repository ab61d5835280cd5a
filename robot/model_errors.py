"""A coupled measurement against the linearized model, pose by pose and line by line."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .coupled_measurement import CoupledMeasurement
from .matrix_model import model_frf_matrix
from .model import build_arm
from .params import N_JOINTS, RobotParams, load_params

N = N_JOINTS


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
    """Each pose's measured G against :func:`.matrix_model.model_frf_matrix` at its pose and motor velocity rms.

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

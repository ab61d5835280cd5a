"""Robot parameters of the flexible-joint Panda, read from ``static_data/robot_params.json``.

All motor-side quantities are referred to the link side (after the gear). Units are in the names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ._json_file import load_json

N_JOINTS = 7
PARAMS_FORMAT = "fjrtune.robot-params/1"

_JOINT_ARRAYS = (
    "stiffness_nm_per_rad",
    "damping_nms_per_rad",
    "motor_inertia_kgm2",
    "viscous_friction_nms_per_rad",
    "coulomb_friction_nm",
    "torque_limit_nm",
    "torque_noise_nm",
)
_POSITIVE = ("stiffness_nm_per_rad", "motor_inertia_kgm2", "torque_limit_nm")


@dataclass(frozen=True)
class RobotParams:
    """Per-joint drive parameters (arrays of shape (7,)) and sensing/actuation settings.

    Parameters
    ----------
    stiffness_nm_per_rad, damping_nms_per_rad : ndarray
        Joint spring K and spring damping D.
    motor_inertia_kgm2 : ndarray
        Reflected rotor inertia B.
    viscous_friction_nms_per_rad, coulomb_friction_nm : ndarray
        Motor-side friction fv theta' + fc tanh(theta' / coulomb_velocity_rad_s).
    torque_limit_nm : ndarray
        Motor torque saturation.
    torque_noise_nm : ndarray
        Standard deviation of the white torque noise added every sample.
    coulomb_velocity_rad_s : float
        Smoothing velocity of the Coulomb friction.
    ts_s : float
        Control sample time.
    delay_samples : int
        Samples between a measurement and the application of the torque computed from it, minus one
        (1: computed at k, applied during sample k + 1).
    motor_counts_per_rev, link_counts_per_rev : int
        Encoder resolutions (link-side referred); 0 disables quantization.
    stick_mass_kg, stick_length_m, stick_radius_m : float
        The drumstick.
    """

    stiffness_nm_per_rad: np.ndarray
    damping_nms_per_rad: np.ndarray
    motor_inertia_kgm2: np.ndarray
    viscous_friction_nms_per_rad: np.ndarray
    coulomb_friction_nm: np.ndarray
    torque_limit_nm: np.ndarray
    torque_noise_nm: np.ndarray
    coulomb_velocity_rad_s: float = 0.01
    ts_s: float = 0.001
    delay_samples: int = 1
    motor_counts_per_rev: int = 1638400
    link_counts_per_rev: int = 1048576
    stick_mass_kg: float = 0.08
    stick_length_m: float = 0.35
    stick_radius_m: float = 0.008

    def __post_init__(self) -> None:
        for name in _JOINT_ARRAYS:
            arr = np.array(getattr(self, name), dtype=float).reshape(-1)
            if arr.shape != (N_JOINTS,):
                raise ValueError(f"robot parameter '{name}' needs {N_JOINTS} values, got {arr.size}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"robot parameter '{name}' has non-finite values: {arr.tolist()}")
            low_ok = np.all(arr > 0) if name in _POSITIVE else np.all(arr >= 0)
            if not low_ok:
                sign = "> 0" if name in _POSITIVE else ">= 0"
                raise ValueError(f"robot parameter '{name}' must be {sign} for every joint, got {arr.tolist()}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        for name in ("coulomb_velocity_rad_s", "ts_s", "stick_mass_kg", "stick_length_m", "stick_radius_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"robot parameter '{name}' must be a positive number, got {value!r}")
        for name in ("delay_samples", "motor_counts_per_rev", "link_counts_per_rev"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 0:
                raise ValueError(f"robot parameter '{name}' must be an integer >= 0, got {value!r}")
            object.__setattr__(self, name, int(value))

    @property
    def motor_resolution_rad(self) -> float:
        """Motor encoder step (link-side referred), 0 when not quantized."""
        return 2 * math.pi / self.motor_counts_per_rev if self.motor_counts_per_rev else 0.0

    @property
    def link_resolution_rad(self) -> float:
        """Link encoder step, 0 when not quantized."""
        return 2 * math.pi / self.link_counts_per_rev if self.link_counts_per_rev else 0.0

    def ideal(self) -> "RobotParams":
        """The same robot without damping, friction, noise and quantization (for identities)."""
        z = np.zeros(N_JOINTS)
        return replace(
            self,
            damping_nms_per_rad=z,
            viscous_friction_nms_per_rad=z,
            coulomb_friction_nm=z,
            torque_noise_nm=z,
            motor_counts_per_rev=0,
            link_counts_per_rev=0,
        )

    def with_values(self, **changes: Any) -> "RobotParams":
        """A copy with some fields replaced."""
        return replace(self, **changes)


def default_params_path() -> Path:
    """The bundled ``robot_params.json``."""
    return Path(str(resources.files("fjrtune.static_data") / "robot_params.json"))


def load_params(path: str | Path | None = None) -> RobotParams:
    """Read robot parameters (default: the bundled file).

    Raises
    ------
    ValueError
        If the file is missing, not JSON, or a value is missing or out of range.
    """
    path = Path(path) if path is not None else default_params_path()
    where = f"robot parameters '{path}'"
    doc = load_json(path, where)
    if not isinstance(doc, dict) or doc.get("format") != PARAMS_FORMAT:
        raise ValueError(f"{where}: 'format' must be {PARAMS_FORMAT!r}")
    try:
        joints = doc["joints"]
        enc = doc["encoders"]
        stick = doc["drumstick"]
        kwargs = {name: joints[name] for name in _JOINT_ARRAYS}
        return RobotParams(
            **kwargs,
            coulomb_velocity_rad_s=joints["coulomb_velocity_rad_s"],
            ts_s=doc["ts_s"],
            delay_samples=doc["delay_samples"],
            motor_counts_per_rev=enc["motor_counts_per_rev"],
            link_counts_per_rev=enc["link_counts_per_rev"],
            stick_mass_kg=stick["mass_kg"],
            stick_length_m=stick["length_m"],
            stick_radius_m=stick["radius_m"],
        )
    except KeyError as exc:
        raise ValueError(f"{where}: missing key {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None

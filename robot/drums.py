"""Drum heads: planar circular contact patches for the drumstick tip (``static_data/drums.json``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ._json_file import load_json

DRUMS_FORMAT = "fjrtune.drums/1"


@dataclass(frozen=True)
class Drum:
    """One drum head.

    Parameters
    ----------
    name : str
    centre_m : ndarray (3,)
        Centre of the head (world frame).
    normal : ndarray (3,)
        Outward unit normal of the head (normalized on construction).
    radius_m : float
    stiffness_n_per_m, damping_ns_per_m : float
        Contact law f = max(0, k d + c d'), d the penetration below the head.
    """

    name: str
    centre_m: np.ndarray
    normal: np.ndarray
    radius_m: float
    stiffness_n_per_m: float
    damping_ns_per_m: float

    def __post_init__(self) -> None:
        c = np.array(self.centre_m, dtype=float).reshape(-1)
        n = np.array(self.normal, dtype=float).reshape(-1)
        if c.shape != (3,) or n.shape != (3,) or not np.all(np.isfinite(c)) or not np.all(np.isfinite(n)):
            raise ValueError(f"drum '{self.name}': centre_m and normal need 3 finite numbers each")
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            raise ValueError(f"drum '{self.name}': normal must be non-zero")
        for key in ("radius_m", "stiffness_n_per_m"):
            if not getattr(self, key) > 0:
                raise ValueError(f"drum '{self.name}': {key} must be > 0, got {getattr(self, key)!r}")
        if not self.damping_ns_per_m >= 0:
            raise ValueError(f"drum '{self.name}': damping_ns_per_m must be >= 0")
        object.__setattr__(self, "centre_m", c)
        object.__setattr__(self, "normal", n / norm)

    def height(self, p: np.ndarray) -> float:
        """Signed distance of point ``p`` above the head plane."""
        return float(np.dot(np.asarray(p) - self.centre_m, self.normal))

    def radial(self, p: np.ndarray) -> float:
        """Distance of ``p`` from the drum axis."""
        d = np.asarray(p) - self.centre_m
        return float(np.linalg.norm(d - np.dot(d, self.normal) * self.normal))

    @staticmethod
    def restitution(stiffness_n_per_m: float, damping_ns_per_m: float, mass_kg: float) -> float:
        """Coefficient of restitution of the linear spring-damper contact for a mass ``mass_kg``."""
        zeta = damping_ns_per_m / (2 * math.sqrt(stiffness_n_per_m * mass_kg))
        if zeta >= 1:
            return 0.0
        return math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))


def default_drums_path() -> Path:
    return Path(str(resources.files("fjrtune.static_data") / "drums.json"))


def load_drums(path: str | Path | None = None) -> tuple[Drum, ...]:
    """Read the drum layout (default: the bundled ``drums.json``)."""
    path = Path(path) if path is not None else default_drums_path()
    where = f"drum layout '{path}'"
    doc = load_json(path, where)
    if not isinstance(doc, dict) or doc.get("format") != DRUMS_FORMAT or not isinstance(doc.get("drums"), list):
        raise ValueError(f"{where}: expected {{'format': {DRUMS_FORMAT!r}, 'drums': [...]}}")
    drums = []
    for i, d in enumerate(doc["drums"]):
        try:
            drums.append(Drum(str(d["name"]), d["centre_m"], d["normal"], float(d["radius_m"]),
                              float(d["stiffness_n_per_m"]), float(d["damping_ns_per_m"])))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{where}: drum {i + 1} is missing or has a bad value ({exc})") from None
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    return tuple(drums)

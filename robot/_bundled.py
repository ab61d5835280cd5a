"""The bundled FRFs ``static_data/frf/joint<J>.csv``, measured on the simulated arm."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from fjrtune.solver.frf import FRFData

from .measurement import check_joint


def frf_path(joint: int) -> Path:
    """Path of joint ``joint``'s bundled FRF file."""
    return Path(str(resources.files("fjrtune.static_data") / "frf" / f"joint{check_joint(joint)}.csv"))


def load_frf(joint: int) -> FRFData:
    """Joint ``joint``'s bundled FRFs (about 8 configurations)."""
    path = frf_path(joint)
    if not path.exists():
        raise ValueError(f"bundled FRF file '{path}' is missing; regenerate it with "
                         "'python -m fjrtune.robot.regenerate_data'")
    return FRFData.from_csv(path)

"""The poses FRF configurations were measured in, from the FRF metadata (``pose.<name>``)."""

from __future__ import annotations

import numpy as np

from fjrtune.solver.frf import FRFData

from .params import N_JOINTS


def pose(frf: FRFData, name: str) -> np.ndarray | None:
    """The 7 joint angles (rad) of configuration ``name``, or None if the data does not say.

    Raises
    ------
    ValueError
        If the metadata entry exists but does not hold seven numbers.
    """
    text = frf.metadata.get(f"pose.{name}")
    if text is None:
        return None
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise ValueError(f"FRF metadata 'pose.{name}': {text!r} is not a list of numbers") from None
    if len(values) != N_JOINTS or not np.all(np.isfinite(values)):
        raise ValueError(f"FRF metadata 'pose.{name}': needs {N_JOINTS} finite joint angles in rad, got {len(values)}")
    return np.asarray(values)


def poses(frf: FRFData) -> dict[str, np.ndarray]:
    """All configurations' poses that the metadata gives."""
    out = {}
    for name in frf.names:
        q = pose(frf, name)
        if q is not None:
            out[name] = q
    return out

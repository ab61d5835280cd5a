"""The poses FRF configurations were measured in, from the FRF metadata (``pose.<name>``)."""

from __future__ import annotations

import numpy as np

from fjrtune.solver.frf import FRFData
from fjrtune.solver.frf_matrix import parse_pose


def pose(frf: FRFData, name: str) -> np.ndarray | None:
    """The arm's joint angles (rad) in configuration ``name``, or None if the data does not say.

    The metadata entry is read by the one pose parser, :func:`fjrtune.solver.frf_matrix.parse_pose`
    (the one FRF matrix files are read with).

    Raises
    ------
    ValueError
        If the metadata entry exists but is not a pose of the arm (its message names the entry).
    """
    text = frf.metadata.get(f"pose.{name}")
    if text is None:
        return None
    return parse_pose(text, f"FRF metadata 'pose.{name}'")

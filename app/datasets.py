"""The FRF data a dashboard starts with: the bundled joints, each replaceable by a given file."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Sequence

from fjrtune.robot.params import N_JOINTS
from fjrtune.solver.frf import FRFData


def bundled_frf_paths() -> list[Path]:
    """The bundled per-joint FRF files ``static_data/frf/joint1.csv`` .. ``joint7.csv`` that exist."""
    root = resources.files("fjrtune.static_data").joinpath("frf")
    paths = [Path(str(root.joinpath(f"joint{j}.csv"))) for j in range(1, N_JOINTS + 1)]
    return [p for p in paths if p.is_file()]


_BUNDLED_IDS: dict[int, FRFData] = {}  # id -> the bundled FRFs load_datasets read (kept alive so ids stay theirs)


def is_bundled(frf: FRFData) -> bool:
    """True for a bundled joint FRF read by :func:`load_datasets`: the arm's own measurement, whose
    counterpart the bundled matrix data is (not data given with ``--frf`` or uploaded)."""
    return _BUNDLED_IDS.get(id(frf)) is frf


def load_datasets(frf_paths: Sequence[str | Path] = ()) -> dict[int, FRFData]:
    """FRF data per joint: the bundled 7 joints, each replaced by a given file for its joint.

    A file's joint is its ``# joint: J`` header; a file without one is taken for the joint of
    its position on the command line (first file joint 1, ...).

    Raises
    ------
    ValueError
        For a file that cannot be read or parsed (the message names file, line, problem).
    """
    from .export import upload_joint

    datasets: dict[int, FRFData] = {}
    for path in bundled_frf_paths():
        frf = FRFData.from_csv(path)
        datasets[int(path.stem.removeprefix("joint"))] = frf
        _BUNDLED_IDS[id(frf)] = frf
    if not datasets:
        # Until the robot's measured data is bundled: the solver's generated benchmark joint.
        from fjrtune.solver.plants import benchmark_family

        _, frf = benchmark_family()
        datasets[3] = FRFData(frf.configs, {**frf.metadata, "joint": "3"}, "benchmark_family (generated)")
    joints = list(range(1, N_JOINTS + 1))
    for k, path in enumerate(frf_paths, start=1):
        frf = FRFData.from_csv(path)
        datasets[upload_joint(frf, joints, fallback=k)] = frf
    return dict(sorted(datasets.items()))

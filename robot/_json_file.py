"""Reading the robot's JSON data files (parameters, drum layout) with one clear error per problem."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fjrtune.solver.frf_csv import parse_json


def load_json(path: Path, where: str) -> Any:
    """The parsed JSON document at ``path``; ValueError naming ``where`` (and the line) on failure."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{where}: cannot be read ({exc.strerror})") from None
    # line ends as text mode reads them (\r\n and \r as \n), so error lines count the same
    return parse_json(data.replace(b"\r\n", b"\n").replace(b"\r", b"\n"), where)

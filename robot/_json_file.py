"""Reading the robot's JSON data files (parameters, drum layout) with one clear error per problem."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def load_json(path: Path, where: str) -> Any:
    """The parsed JSON document at ``path``; ValueError naming ``where`` (and the line) on failure."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{where}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{where}: not UTF-8 text; save it as UTF-8") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}, line {exc.lineno}: invalid JSON ({exc.msg})") from None
    except RecursionError:
        raise ValueError(f"{where}: JSON nested too deeply") from None
    except ValueError:  # an integer of more digits than Python converts (its only other error)
        raise ValueError(f"{where}: invalid JSON (a number of thousands of digits)") from None

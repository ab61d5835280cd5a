"""Gains files: the tuned controller as JSON (``fjrtune.gains/1``), one joint or a set of joints.

Coefficients are highest power first; s in rad/s. The ``discrete`` block is the controller to run
on a drive at sample time ``ts`` (s). The ``signals`` block says what the controller maps: the
error e = r - y (the FRF's output unit, rad of link angle for the arm) to the command u = C e (its
input unit, Nm of motor torque), so that a drive can wire it without guessing a sign or a unit.
"""

from __future__ import annotations

import errno
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from .controller import Controller
from .specs import Spec
from .frf_csv import parse_json, read_limited, symlink_loop_message

GAINS_FORMAT = "fjrtune.gains/1"
GAINS_SET_FORMAT = "fjrtune.gains-set/1"
MAX_GAINS_BYTES = 5_000_000
# Coefficients per polynomial: designs have at most 8 (order 6 plus the integrator).
MAX_COEFFICIENTS = 16
# The largest coefficient a controller in z may have once divided by den[0]. On the unit circle
# |num(z)| <= sum |num_i|: a drive's coefficients are of the order of its gain (the sample's
# designs, in s or z: ~1e5). The loop computations multiply the loops' gains (det(I + G C) over
# 7 joints: |G C|^7), so gains past ~1e44 overflow a float there (1e308 coefficients gave numpy
# RuntimeWarnings and an error blaming the FRF data); 1e30 keeps a wide margin to both.
MAX_Z_COEFFICIENT = 1e30
# The keys each block of a gains file has (docs/formats.md, "Gains file"); others are reported by
# read_gains_any's ``warn`` (a misspelt "gmm" would otherwise drop the spec without a word).
# ``achieved`` and a set's ``coupled`` are results, free in form.
_KNOWN_KEYS = {
    "": ("format", "method", "signals", "controller", "discrete", "spec", "achieved", "frf", "scheduled"),
    "signals": ("e", "u", "convention"),
    "controller": ("variable", "ts", "num", "den"),
    "discrete": ("ts", "method", "num", "den"),
    "spec": ("gm", "pm_deg", "mt", "alpha", "n", "tau_s", "stiffness", "order", "integrator", "discrete", "ts_s"),
    "frf": ("source", "sha256", "configs", "joint", "provenance"),
    "scheduled": ("variable", "center", "scale", "degree", "theta_range", "controller_variable", "ts", "num", "den", "discrete"),
}
_SET_KEYS = ("format", "joints", "coupled")
# The FRF formats' units (docs/formats.md): link angle per motor torque.
DEFAULT_OUTPUT_UNIT, DEFAULT_INPUT_UNIT = "rad", "Nm"
SIGN_CONVENTION = "e = r - y (reference minus measured output), u = C e (the command to the drive)"
# '# units: rad/Nm' read as output unit / input unit
_UNITS = re.compile(r"\s*([^/\s][^/]*?)\s*/\s*([^/\s][^/]*?)\s*")


def signals_block(units: str | None = None) -> dict[str, str]:
    """The gains file's ``signals`` block for FRF data whose ``# units:`` metadata is ``units``.

    Parameters
    ----------
    units : str, optional
        The data's FRF units, output per input (``"rad/Nm"``); None or another form: the FRF
        formats' own units, rad of link angle per Nm of motor torque.

    Returns
    -------
    dict
        ``e``: the unit of the error e = r - y (the FRF's output unit), ``u``: the unit of the
        command u = C e (its input unit), ``convention``: the signs.
    """
    found = _UNITS.fullmatch(units) if isinstance(units, str) else None
    out_unit, in_unit = (found.group(1), found.group(2)) if found else (DEFAULT_OUTPUT_UNIT, DEFAULT_INPUT_UNIT)
    return {"e": out_unit, "u": in_unit, "convention": SIGN_CONVENTION}


# Joint numbers are short decimal numbers ("3" or "03"); anything longer is not a joint.
_JOINT_KEY = re.compile(r"[0-9]{1,3}")


@dataclass(frozen=True)
class Gains:
    """The contents of one ``fjrtune.gains/1`` file.

    Parameters
    ----------
    controller : Controller
        The designed controller (continuous or discrete, as synthesized).
    discrete : Controller
        The discrete controller to run on the drive.
    discrete_method : str
        How ``discrete`` was obtained: ``"tustin"``, ``"tustin-prewarp"`` or ``"direct"``.
    method : str
        Design method (``fjrtune``, ``model``, ``heuristic``).
    spec, achieved, frf : dict
        As stored in the file (see docs/formats.md).
    signals : dict
        The units of e and u and the sign convention (:func:`signals_block`; a file without the
        block gets the formats' rad -> Nm).
    scheduled : dict or None
        A gain-scheduled design (``fjrtune synth --schedule``): the ``scheduled`` block of
        docs/formats.md, its ``discrete`` part the drive's. ``controller`` and ``discrete`` then
        hold the fixed design it started from, valid on every configuration.
    """

    controller: Controller
    discrete: Controller
    discrete_method: str = "tustin"
    method: str = "fjrtune"
    spec: Mapping[str, Any] = field(default_factory=dict)
    achieved: Mapping[str, Any] = field(default_factory=dict)
    frf: Mapping[str, Any] = field(default_factory=dict)
    signals: Mapping[str, str] = field(default_factory=signals_block)
    scheduled: Mapping[str, Any] | None = None

    def scheduled_controllers(self) -> tuple["ScheduledController", "ScheduledController"] | None:
        """The scheduled design and the drive's discrete form of it (None without a schedule)."""
        from .scheduled import ScheduledController

        if not self.scheduled:
            return None
        return (ScheduledController.from_dict(dict(self.scheduled), "scheduled"),
                ScheduledController.from_dict(dict(self.scheduled["discrete"]), "scheduled.discrete"))

    def stored_spec(self) -> Spec | None:
        """The ``spec`` block as a :class:`~fjrtune.solver.specs.Spec` (:meth:`Spec.from_dict`);
        None when the file stores none.

        Raises
        ------
        ValueError
            For a block the spec cannot be built from: the missing keys, or the bad key and value.
        """
        return Spec.from_dict(self.spec) if self.spec else None

    def to_dict(self) -> dict:
        """The JSON document."""
        ctrl: dict[str, Any] = {"variable": self.controller.variable}
        if self.controller.ts_s is not None:
            ctrl["ts"] = self.controller.ts_s
        ctrl["num"] = [float(v) for v in self.controller.num]
        ctrl["den"] = [float(v) for v in self.controller.den]
        return {
            "format": GAINS_FORMAT,
            "method": self.method,
            "signals": dict(self.signals),
            "controller": ctrl,
            "discrete": {
                "ts": self.discrete.ts_s,
                "method": self.discrete_method,
                "num": [float(v) for v in self.discrete.num],
                "den": [float(v) for v in self.discrete.den],
            },
            "spec": dict(self.spec),
            "achieved": dict(self.achieved),
            "frf": dict(self.frf),
        } | ({"scheduled": dict(self.scheduled)} if self.scheduled else {})

    @classmethod
    def from_dict(cls, doc: Any, where: str = "gains", warn: Callable[[str], None] | None = None) -> "Gains":
        """Parse a JSON document; ValueError names ``where`` and the bad key.

        ``warn``, when given, is called with one line per block that holds keys the format does not
        know (they are ignored).
        """
        if not isinstance(doc, dict):
            raise ValueError(f"{where}: expected a JSON object")
        if doc.get("format") != GAINS_FORMAT:
            raise ValueError(f"{where}: 'format' is {doc.get('format')!r}, expected {GAINS_FORMAT!r}")
        if warn is not None:
            for block, known in _KNOWN_KEYS.items():
                keys = doc if not block else doc.get(block)
                if isinstance(keys, dict):
                    _warn_unknown(keys, known, f"{block}." if block else "", where, warn)
        ctrl = _block(doc, "controller", where)
        variable = ctrl.get("variable")
        if variable not in ("s", "z"):
            raise ValueError(f"{where}: controller.variable is {variable!r}, expected 's' or 'z'")
        ts = _ts(ctrl, f"{where}: controller") if variable == "z" else None
        disc = _block(doc, "discrete", where)
        controller = _controller(ctrl, ts, f"{where}: controller")
        discrete = _controller(disc, _ts(disc, f"{where}: discrete"), f"{where}: discrete")
        return cls(
            controller=controller,
            discrete=discrete,
            discrete_method=str(disc.get("method", "tustin")),
            method=str(doc.get("method", "fjrtune")),
            spec=_optional_block(doc, "spec", where),
            achieved=_optional_block(doc, "achieved", where),
            frf=_optional_block(doc, "frf", where),
            signals=_signals(doc, where),
            scheduled=_scheduled_block(doc, where),
        )


def _scheduled_block(doc: dict, where: str) -> dict | None:
    """The ``scheduled`` block, checked (its controller and its ``discrete`` part parse), or None."""
    from .scheduled import ScheduledController

    if "scheduled" not in doc:
        return None
    block = doc["scheduled"]
    ScheduledController.from_dict(block, f"{where}: scheduled")
    if not isinstance(block.get("discrete"), dict):
        raise ValueError(f"{where}: scheduled.discrete (the drive's scheduled controller) is missing")
    ScheduledController.from_dict(block["discrete"], f"{where}: scheduled.discrete")
    return dict(block)


def _signals(doc: dict, where: str) -> dict[str, str]:
    """The ``signals`` block: the formats' units when missing; each entry a short text."""
    block = _optional_block(doc, "signals", where)
    out = signals_block()
    for key in ("e", "u", "convention"):
        if key in block:
            value = block[key]
            if not isinstance(value, str) or not value.strip() or len(value) > 200:
                raise ValueError(f"{where}: signals.{key} is {_short(value)}; it must be a short text such as "
                                 f"{out[key]!r}")
            out[key] = value
    return out


def _warn_unknown(doc: dict, known: tuple[str, ...], prefix: str, where: str, warn: Callable[[str], None]) -> None:
    """One line naming the keys of ``doc`` not in ``known`` (the first few), when there are any."""
    unknown = [key for key in doc if key not in known]
    if not unknown:
        return
    shown = ", ".join(f"'{prefix}{_key_text(key)}'" for key in unknown[:3])
    more = f" and {len(unknown) - 3} more" if len(unknown) > 3 else ""
    what = "key" if len(unknown) == 1 else "keys"
    warn(f"{where}: unknown {what} {shown}{more} ignored; the known keys{' of ' + prefix[:-1] if prefix else ''} are "
         f"{', '.join(known)} (check the spelling)")


def _key_text(key: str) -> str:
    """A JSON key for a one-line message: escaped (no newline gets through), cut short."""
    text = json.dumps(key)[1:-1]
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"


def _block(doc: dict, key: str, where: str) -> dict:
    block = doc.get(key)
    if not isinstance(block, dict):
        raise ValueError(f"{where}: missing '{key}' object")
    return block


def _optional_block(doc: dict, key: str, where: str) -> dict:
    """An optional object (``spec``, ``achieved``, ``frf``): missing or null gives {}."""
    block = doc.get(key)
    if block is None:
        return {}
    if not isinstance(block, dict):
        raise ValueError(
            f"{where}: '{key}' must be a JSON object {{...}}, got {_short(block)}; "
            f"fix it or remove the '{key}' entry"
        )
    return dict(block)


def _number(v: Any) -> float | None:
    """A JSON number as a finite float, or None (not a number, non-finite, or too large for a float)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        x = float(v)
    except OverflowError:  # an integer of hundreds of digits
        return None
    return x if math.isfinite(x) else None


def _short(value: Any) -> str:
    """A JSON value for a message, cut short."""
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"


def _coeffs(block: dict, key: str, where: str) -> list[float]:
    values = block.get(key)
    if not isinstance(values, list) or not values:
        raise ValueError(f"{where}.{key} must be a non-empty list of numbers")
    if len(values) > MAX_COEFFICIENTS:
        raise ValueError(f"{where}.{key} has {len(values)} coefficients, at most {MAX_COEFFICIENTS}; re-export the gains")
    out = []
    for v in values:
        x = _number(v)
        if x is None:
            raise ValueError(f"{where}.{key} has the value {_short(v)}; coefficients must be finite numbers")
        out.append(x)
    return out


def _controller(block: dict, ts: float | None, where: str) -> Controller:
    num, den = _coeffs(block, "num", where), _coeffs(block, "den", where)
    try:
        with np.errstate(all="ignore"):  # normalizing by den[0] may overflow: checked below
            controller = Controller(num, den, ts)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    if not (np.all(np.isfinite(controller.num)) and np.all(np.isfinite(controller.den))):
        raise ValueError(f"{where}: the coefficients overflow when divided by den[0] = {next(d for d in den if d != 0):g}; "
                         "re-export the gains")
    if ts is not None:
        for key, poly in (("num", controller.num), ("den", controller.den)):
            worst = float(np.max(np.abs(poly)))
            if worst > MAX_Z_COEFFICIENT:
                lead = next(d for d in den if d != 0)
                scaled = "" if lead == 1.0 else f" (divided by den[0] = {lead:g})"
                raise ValueError(
                    f"{where}.{key} has the coefficient {worst:.3g}{scaled}, more than the {MAX_Z_COEFFICIENT:g} a "
                    "controller in z may have: its response overflows a float in the loop computations; re-export "
                    "the gains"
                )
    return controller


def _ts(block: dict, where: str) -> float:
    ts = _number(block.get("ts"))
    if ts is None or ts <= 0:
        raise ValueError(f"{where}.ts must be a positive sample time in s, got {_short(block.get('ts'))}")
    return ts


def _load_json(path: str | Path) -> Any:
    path = Path(path)
    try:
        path.stat()
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ValueError(symlink_loop_message("gains file", str(path))) from None
        raise ValueError(f"gains file '{path}': cannot be read ({exc.strerror})") from None
    # read_limited refuses what is no regular file (a folder, /dev/zero, a FIFO) and what is over
    # the limit, before reading it
    data = read_limited(path, MAX_GAINS_BYTES, "gains file", source=str(path),
                        fix="a gains file is a few kB: check that this is the gains file")
    return parse_json(data, f"gains file '{path}'", "gains file")


def write_gains(path: str | Path, gains: Gains) -> None:
    """Write one gains file."""
    Path(path).write_text(json.dumps(gains.to_dict(), indent=2) + "\n", encoding="utf-8")


def read_gains(path: str | Path) -> Gains:
    """Read one ``fjrtune.gains/1`` file; ValueError with file and problem on bad input."""
    return Gains.from_dict(_load_json(path), where=f"gains file '{path}'")


def gains_set_to_dict(joints: Mapping[int, Gains], coupled: Mapping[str, Any] | None = None) -> dict:
    """All joints in one document: ``{"format": "fjrtune.gains-set/1", "joints": {"1": {...}}}``.

    ``coupled``, when given, is stored as the set's ``coupled`` block: the check of all loops
    closed together on matrix FRF data (:meth:`fjrtune.solver.coupled.CoupledCheck.to_dict`).
    """
    doc: dict[str, Any] = {"format": GAINS_SET_FORMAT, "joints": {str(j): g.to_dict() for j, g in sorted(joints.items())}}
    if coupled is not None:
        doc["coupled"] = dict(coupled)
    return doc


def read_gains_any(path: str | Path, warn: Callable[[str], None] | None = None) -> dict[int | None, Gains]:
    """Read a single gains file or a gains set.

    Parameters
    ----------
    path : str or Path
    warn : callable, optional
        Called with one line per block that holds keys the format does not know (ignored, e.g. a
        misspelling).

    Returns
    -------
    dict
        Joint number -> Gains. A single file maps its ``frf.joint`` (or None when unknown).
    """
    return gains_from_doc(_load_json(path), f"gains file '{path}'", warn)


def read_gains_bytes(content: bytes, name: str, warn: Callable[[str], None] | None = None) -> dict[int | None, Gains]:
    """:func:`read_gains_any` for a file's contents (an upload named ``name``), at most
    ``MAX_GAINS_BYTES``."""
    where = f"gains file '{name}'"
    if len(content) > MAX_GAINS_BYTES:
        raise ValueError(f"{where} is {len(content)} bytes, more than a gains file's {MAX_GAINS_BYTES}; "
                         "check that this is the gains file")
    return gains_from_doc(parse_json(content, where, "gains file"), where, warn)


def gains_from_doc(doc: Any, where: str, warn: Callable[[str], None] | None = None) -> dict[int | None, Gains]:
    """A parsed single gains file or gains set as joint number -> Gains (see :func:`read_gains_any`)."""
    if isinstance(doc, dict) and doc.get("format") == GAINS_SET_FORMAT:
        joints = doc.get("joints")
        if not isinstance(joints, dict) or not joints:
            raise ValueError(f"{where}: 'joints' must be an object of joint number -> gains")
        if warn is not None:
            _warn_unknown(doc, _SET_KEYS, "", where, warn)
        out: dict[int | None, Gains] = {}
        keys: dict[int, str] = {}
        for key, value in joints.items():
            if not _JOINT_KEY.fullmatch(key):
                raise ValueError(f"{where}: joint key {_short(key)} must be a joint number such as \"3\"")
            j = int(key)
            if j in keys:
                raise ValueError(f"{where}: joint keys {_short(keys[j])} and {_short(key)} both mean joint {j}; keep one")
            keys[j] = key
            out[j] = Gains.from_dict(value, where=f"{where}, joint {key}", warn=warn)
        return out
    frf = doc.get("frf") if isinstance(doc, dict) else None
    joint = _joint_number(frf.get("joint")) if isinstance(frf, dict) else None
    # a problem in the file names its joint, as in a set
    gains = Gains.from_dict(doc, where=where if joint is None else f"{where}, joint {joint}", warn=warn)
    return {joint_of(gains): gains}


def joint_of(gains: Gains) -> int | None:
    """The joint number in ``frf.joint`` (a short decimal number, or an integer), else None."""
    return _joint_number(gains.frf.get("joint"))


def _joint_number(joint: Any) -> int | None:
    if isinstance(joint, int) and not isinstance(joint, bool) and 0 <= joint < 1000:
        return joint
    return int(joint) if isinstance(joint, str) and _JOINT_KEY.fullmatch(joint.strip()) else None

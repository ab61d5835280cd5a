"""Saved tuning files (``fjrtune.tuning/1``): a tab's joint data, settings and design in one file.

A tuning file lets a user stop and carry on later, or hand a tuning to a colleague: it holds the
joint's FRF data (embedded as its FRF CSV text, so nothing else is needed to load it), every
setting the design depends on, the configuration shown, and the design as its gains document.
Loading it back shows that design on that data without designing again (:func:`loaded_design`
analyses the saved controller on the data), so the page shows what was saved.

An exported gains file can be loaded the same way onto the tab's current joint: its spec and
controller, on the joint's current data.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from typing import Any

from fjrtune.solver.analysis import analyze
from fjrtune.solver.design import Design, band_limited, design_zeta_rad_s, frf_digest, violations
from fjrtune.solver.frf import MAX_FRF_BYTES, FRFData
from fjrtune.solver.frf_csv import parse_json
from fjrtune.solver.gains import GAINS_FORMAT, GAINS_SET_FORMAT, Gains
from fjrtune.solver.limits import check_design_size
from fjrtune.solver.methods import DRIVE_TS_S
from fjrtune.solver.specs import Spec

from .settings import TuneSettings

TUNING_FORMAT = "fjrtune.tuning/1"
# The embedded FRF CSV may reach the FRF limit; JSON adds an escape per line and the gains.
MAX_TUNING_BYTES = 2 * MAX_FRF_BYTES
_KEYS = ("format", "joint", "config", "settings", "frf", "gains")
_SETTINGS_KEYS = tuple(f.name for f in fields(TuneSettings))
# Settings a file saved before they existed may lack: their defaults then (schedule off).
_OPTIONAL_SETTINGS = ("schedule",)


@dataclass(frozen=True)
class TuningFile:
    """The contents of a ``fjrtune.tuning/1`` file.

    Attributes
    ----------
    joint : int
    config : str
        The configuration the tab showed.
    settings : TuneSettings
    frf : FRFData
        The joint's data (its own FRF; with ``settings.closed`` the design was made on its
        effective plant, which the loading tab makes from its matrix data again).
    gains : Gains
        The design.
    """

    joint: int
    config: str
    settings: TuneSettings
    frf: FRFData
    gains: Gains


def tuning_json(joint: int, config: str, settings: TuneSettings, frf: FRFData, gains: Gains) -> bytes:
    """A tab's joint as a ``fjrtune.tuning/1`` document (UTF-8 JSON)."""
    doc = {
        "format": TUNING_FORMAT,
        "joint": int(joint),
        "config": config,
        "settings": {f.name: getattr(settings, f.name) for f in fields(TuneSettings)},
        "frf": {"source": frf.source, "csv": frf.to_text()},
        "gains": gains.to_dict(),
    }
    return (json.dumps(doc, indent=1) + "\n").encode("utf-8")


def read_tuning(content: bytes, name: str) -> TuningFile:
    """Parse an uploaded tuning file named ``name``.

    Raises
    ------
    ValueError
        Naming the file and what is wrong: not a tuning file (a gains file is named as one), a
        bad block or value, FRF data the FRF CSV parser refuses (its line), or a design that is
        not of the embedded data.
    """
    where = f"tuning file '{name}'"
    if len(content) > MAX_TUNING_BYTES:
        raise ValueError(f"{where} is {len(content)} bytes, over the {MAX_TUNING_BYTES // 2**20} MiB limit of a tuning file")
    doc = parse_json(content, where, "tuning file")
    fmt = doc.get("format") if isinstance(doc, dict) else None
    if fmt in (GAINS_FORMAT, GAINS_SET_FORMAT):
        raise ValueError(f"{where} is a gains file ({fmt}), not a tuning file")
    if fmt != TUNING_FORMAT:
        raise ValueError(f"{where}: not a fjrtune tuning file ('format' is {_short(fmt)}, expected {TUNING_FORMAT!r}); "
                         "save one with the dashboard's 'Save tuning'")
    unknown = [k for k in doc if k not in _KEYS]
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(map(_short, unknown[:3]))}; a tuning file has {', '.join(_KEYS)}")
    joint = doc.get("joint")
    if isinstance(joint, bool) or not isinstance(joint, int) or not 1 <= joint <= 999:
        raise ValueError(f"{where}: 'joint' is {_short(joint)}, expected a joint number such as 3")
    config = doc.get("config")
    if not isinstance(config, str):
        raise ValueError(f"{where}: 'config' is {_short(config)}, expected the name of a configuration")
    settings = _settings(doc.get("settings"), where)
    frf = _frf(doc.get("frf"), where)
    block = doc.get("gains")
    gains = Gains.from_dict(block, where=f"{where}, gains")
    digest = gains.frf.get("sha256")
    if not settings.closed and digest is not None and digest != frf_digest(frf):
        raise ValueError(f"{where}: its design is of other data than the FRF it embeds (gains.frf.sha256 differs); "
                         "save the tuning again")
    return TuningFile(joint, config, settings, frf, gains)


def is_json(content: bytes) -> bool:
    """Whether an upload is a JSON object (a tuning or gains file), not CSV: its first character,
    past a BOM and white space, is ``{`` (no FRF CSV starts so)."""
    head = bytes(content[:4096]).lstrip(b"\xef\xbb\xbf \t\r\n")
    return head.startswith(b"{")


def json_kind(content: bytes, name: str) -> str:
    """``"tuning"`` or ``"gains"`` (a gains file or set) for an uploaded JSON file.

    Raises
    ------
    ValueError
        For a file that is neither (naming its ``format``), or no valid JSON (the line).
    """
    if len(content) > MAX_TUNING_BYTES:
        raise ValueError(f"'{name}' is {len(content)} bytes, over the {MAX_TUNING_BYTES // 2**20} MiB limit of a tuning file")
    doc = parse_json(content, f"'{name}'", "tuning file")
    fmt = doc.get("format") if isinstance(doc, dict) else None
    if fmt == TUNING_FORMAT:
        return "tuning"
    if fmt in (GAINS_FORMAT, GAINS_SET_FORMAT):
        return "gains"
    raise ValueError(f"'{name}' is JSON but neither a saved tuning file ({TUNING_FORMAT}) nor a gains file "
                     f"({GAINS_FORMAT} or {GAINS_SET_FORMAT}): its 'format' is {_short(fmt)}")


def _short(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"


def _settings(block: Any, where: str) -> TuneSettings:
    if not isinstance(block, dict):
        raise ValueError(f"{where}: missing 'settings' object")
    unknown = [k for k in block if k not in _SETTINGS_KEYS]
    missing = [k for k in _SETTINGS_KEYS if k not in block and k not in _OPTIONAL_SETTINGS]
    if unknown or missing:
        raise ValueError(f"{where}: settings " + "; ".join(
            part for part in (f"unknown {', '.join(map(_short, unknown[:3]))}" if unknown else "",
                              f"missing {', '.join(missing)}" if missing else "") if part)
                         + f"; expected {', '.join(_SETTINGS_KEYS)}")
    for key, value in block.items():
        if key in ("integrator", "compare", "closed"):
            ok = isinstance(value, bool)
        elif key in ("method", "schedule"):
            ok = isinstance(value, str)
        else:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not ok:
            raise ValueError(f"{where}: settings.{key} is {_short(value)}, of the wrong type")
    try:
        return TuneSettings(**block)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{where}: settings: {exc}") from None


def _frf(block: Any, where: str) -> FRFData:
    if not isinstance(block, dict) or not isinstance(block.get("csv"), str):
        raise ValueError(f"{where}: missing 'frf' object with the FRF CSV text as 'csv'")
    source = block.get("source")
    source = source if isinstance(source, str) and source.strip() else "tuning file data"
    try:
        frf = FRFData.from_text(block["csv"], source=source)
        check_design_size(frf)
    except ValueError as exc:
        raise ValueError(f"{where}, embedded FRF: {exc}") from None
    return frf


def gains_settings(gains: Gains, current: TuneSettings, where: str) -> TuneSettings:
    """``current`` with a gains file's spec, controller structure and method.

    Raises
    ------
    ValueError
        When the file stores no spec, or one the dashboard cannot design with (the reason).
    """
    spec = gains.stored_spec() if gains.spec else None
    if spec is None:
        raise ValueError(f"{where}: no 'spec' block, so the design cannot be shown against its spec; "
                         "export the gains again with fjrtune")
    block = gains.spec
    order = block.get("order", current.order)
    integrator = block.get("integrator", current.integrator)
    if isinstance(order, bool) or not isinstance(order, int) or not isinstance(integrator, bool):
        raise ValueError(f"{where}: spec.order {_short(order)} or spec.integrator {_short(integrator)} is of the wrong type "
                         "(an integer and true/false)")
    try:
        return TuneSettings(**{f.name: getattr(spec, f.name) for f in fields(Spec)}, order=order,
                            integrator=bool(integrator), method=gains.method, compare=current.compare, closed=current.closed)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def loaded_design(gains: Gains, frf: FRFData, settings: TuneSettings, min_zero_hz: float | None, note: str) -> Design:
    """A saved design as a solver ``Design`` on ``frf``: its controllers analysed on the data, not
    designed again.

    Raises
    ------
    ValueError
        When the drive's controller is for another sample time than the dashboard's drives, or
        the data cannot be analysed with it.
    """
    ts = gains.discrete.ts_s
    if ts is None or abs(ts - DRIVE_TS_S) > 1e-12:
        raise ValueError(f"its drive controller is for a sample time of {ts} s; the dashboard's drives run at {DRIVE_TS_S} s")
    options = settings.options(settings.method, min_zero_hz)
    spec = options.spec
    controller = gains.controller
    analysis = analyze(controller, frf if controller.ts_s is None else band_limited(frf, controller.ts_s), spec)
    discrete_analysis = analyze(gains.discrete, band_limited(frf, ts), spec)
    factor = gains.achieved.get("discrete_gain_factor", 1.0)
    return Design(
        options=options, frf=frf, controller=controller, discrete=gains.discrete, discrete_method=gains.discrete_method,
        analysis=analysis, discrete_analysis=discrete_analysis, zeta_rad_s=design_zeta_rad_s(analysis),
        synthesis=None, violations=violations(analysis, spec), discrete_violations=violations(discrete_analysis, spec),
        seconds=0.0, notes=note,
        discrete_gain_factor=float(factor) if isinstance(factor, (int, float)) and not isinstance(factor, bool) else 1.0,
    )

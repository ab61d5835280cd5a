"""What the dashboard reads and writes: FRF uploads, gains files, the C header for a drive.

The C header carries each joint's discrete controller as second-order sections (biquads)
``{b0, b1, b2, a1, a2}`` with ``a0 = 1``, in z^-1, to run in direct form II transposed at the
controller's sample time (1 kHz for the paper's drives).
"""

from __future__ import annotations

import json
import re
from typing import Mapping

import numpy as np
from scipy import signal

from fjrtune.solver.controller import Controller
from fjrtune.solver.methods import DRIVE_TS_S
from fjrtune.solver.frf import MAX_FRF_BYTES, FRFData
from fjrtune.solver.gains import Gains, gains_set_to_dict
from fjrtune.solver.limits import check_design_size



def read_frf_upload(filename: str, content: bytes, max_bytes: int = MAX_FRF_BYTES) -> FRFData:
    """Validate and parse an uploaded FRF CSV file.

    The size is checked before anything is parsed (viser puts no cap on uploads), and the parsed
    data against the design limits (:mod:`fjrtune.solver.limits`), so that a file too large to
    design on is refused at upload rather than when the design runs.

    Parameters
    ----------
    filename : str
        The name the browser gave; it becomes ``FRFData.source``.
    content : bytes
        The file contents.
    max_bytes : int
        Size limit.

    Returns
    -------
    FRFData

    Raises
    ------
    ValueError
        Naming the file, and the line and problem for a malformed file, or the limit it exceeds.
    """
    name = filename or "upload.csv"
    if len(content) == 0:
        raise ValueError(f"FRF file '{name}': the file is empty")
    frf = FRFData.from_text(content, source=name, max_bytes=max_bytes)  # refuses it over max_bytes
    check_design_size(frf)
    return frf


def upload_joint(frf: FRFData, joints: list[int], fallback: int) -> int:
    """The joint an uploaded file is for: its ``# joint:`` header, else ``fallback``.

    Raises
    ------
    ValueError
        If the header names a joint the robot does not have.
    """
    value = frf.joint
    if value is None or not str(value).strip():
        return fallback
    text = str(value).strip()
    digits = re.fullmatch(r"(?:joint|j)?\s*(\d+)", text, flags=re.IGNORECASE)
    if digits is None or int(digits.group(1)) not in joints:
        raise ValueError(
            f"FRF file '{frf.source}': '# joint: {text}' names no joint of this robot "
            f"(have {', '.join(map(str, joints))})"
        )
    return int(digits.group(1))


def gains_json(gains: Gains) -> bytes:
    """One joint's ``fjrtune.gains/1`` document."""
    return (json.dumps(gains.to_dict(), indent=2) + "\n").encode("utf-8")


def gains_set_json(joints: Mapping[int, Gains]) -> bytes:
    """All joints in one ``fjrtune.gains-set/1`` document."""
    return (json.dumps(gains_set_to_dict(dict(joints)), indent=2) + "\n").encode("utf-8")


def biquads(controller: Controller) -> np.ndarray:
    """Second-order sections of a discrete controller.

    Returns
    -------
    ndarray (K, 6)
        Rows ``[b0, b1, b2, 1, a1, a2]`` (scipy's ``sos`` layout) whose product in z^-1 is the
        controller; the overall gain is in the first section.
    """
    if controller.ts_s is None:
        raise ValueError("biquads need a discrete controller (in z); discretize it first")
    num, den = np.asarray(controller.num, float), np.asarray(controller.den, float)
    # Equal lengths: both polynomials in z of the same degree, so dividing by z^n gives the
    # coefficients in z^-1 without shifting the numerator (a strictly proper C has a delay).
    num = np.concatenate([np.zeros(den.size - num.size), num])
    if den.size == 1:
        return np.array([[num[0] / den[0], 0.0, 0.0, 1.0, 0.0, 0.0]])
    return signal.tf2sos(num, den, pairing="nearest")


def sos_response(sos: np.ndarray, omega_rad_s: np.ndarray, ts_s: float) -> np.ndarray:
    """Frequency response of second-order sections at z = exp(j w ts)."""
    zinv = np.exp(-1j * np.asarray(omega_rad_s) * ts_s)
    h = np.ones_like(zinv)
    for b0, b1, b2, a0, a1, a2 in sos:
        h = h * (b0 + b1 * zinv + b2 * zinv**2) / (a0 + a1 * zinv + a2 * zinv**2)
    return h


def c_header(controllers: Mapping[int, Controller], source: str = "", ts_s: float = DRIVE_TS_S) -> str:
    """A C header with every joint's discrete controller as biquads, for a drive at ``ts_s``.

    Parameters
    ----------
    controllers : mapping of joint number to Controller
        Discrete controllers (in z); each must have sample time ``ts_s``.
    source : str
        Where the design came from (put in the comment).
    ts_s : float
        The drive's sample time.

    Returns
    -------
    str
        The header text. ``fjrtune_joint<J>_sos[k] = {b0, b1, b2, a1, a2}`` (a0 = 1) and
        ``fjrtune_biquad_step`` run one sample in direct form II transposed.
    """
    if not controllers:
        raise ValueError("no controllers to write")
    lines = [
        "/* Generated by fjrtune. Joint controllers C(z) = u/e as cascaded biquads (second-order",
        " * sections) {b0, b1, b2, a1, a2} with a0 = 1, coefficients of z^-1, for direct form II",
        " * transposed. Run every joint's cascade once per sample (FJRTUNE_TS_S seconds).",
    ]
    if source:
        lines.append(f" * Design: {source.replace('*/', '* /')}")
    lines += [" */", "#ifndef FJRTUNE_GAINS_H", "#define FJRTUNE_GAINS_H", "", f"#define FJRTUNE_TS_S {ts_s!r}", ""]
    names = []
    for joint, controller in sorted(controllers.items()):
        if controller.ts_s is None or abs(controller.ts_s - ts_s) > 1e-12 * ts_s:
            raise ValueError(f"joint {joint}: controller sample time {controller.ts_s} s is not the drive's {ts_s} s")
        sos = biquads(controller)
        names.append((joint, sos.shape[0]))
        num = ", ".join(f"{v:.17g}" for v in controller.num)
        den = ", ".join(f"{v:.17g}" for v in controller.den)
        lines.append(f"/* Joint {joint}: num(z) = [{num}], den(z) = [{den}] (highest power first) */")
        lines.append(f"#define FJRTUNE_JOINT{joint}_SECTIONS {sos.shape[0]}")
        lines.append(f"static const double fjrtune_joint{joint}_sos[{sos.shape[0]}][5] = {{")
        for b0, b1, b2, _a0, a1, a2 in sos:
            lines.append("    {" + ", ".join(f"{v:.17g}" for v in (b0, b1, b2, a1, a2)) + "},")
        lines += ["};", ""]
    lines += [
        "typedef struct { double z1, z2; } fjrtune_biquad_state;",
        "",
        "/* One sample of one section, direct form II transposed. */",
        "static inline double fjrtune_biquad_step(const double c[5], fjrtune_biquad_state *s, double x)",
        "{",
        "    double y = c[0] * x + s->z1;",
        "    s->z1 = c[1] * x - c[3] * y + s->z2;",
        "    s->z2 = c[2] * x - c[4] * y;",
        "    return y;",
        "}",
        "",
        "/* One sample of a cascade of n sections; state holds n entries, zeroed at start. */",
        "static inline double fjrtune_cascade_step(const double (*sos)[5], int n, fjrtune_biquad_state *state, double x)",
        "{",
        "    for (int k = 0; k < n; ++k) x = fjrtune_biquad_step(sos[k], &state[k], x);",
        "    return x;",
        "}",
        "",
        "#endif /* FJRTUNE_GAINS_H */",
        "",
    ]
    return "\n".join(lines)

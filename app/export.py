"""What the dashboard reads and writes: FRF uploads, gains files, the C header for a drive.

The C header carries each joint's discrete controller as second-order sections (biquads)
``{b0, b1, b2, a1, a2}`` with ``a0 = 1``, in z^-1, to run in direct form II transposed at the
controller's sample time (1 kHz for the paper's drives), with what a drive engineer needs beside
the numbers: the units of e and u and the signs (u = C e, e = r - y), where each joint's design
came from, the spec it was designed for and what its drive controller reaches.

The all-joints files are the set on the tab's screen, the set its whole-arm line checked
(:func:`checked_set`): nothing is redesigned on export. A joint running a schedule is written with
its ``scheduled`` block (the gains) and its drive schedule (the header), and the ``coupled`` block
says how the check closed it (its schedule frozen at each configuration's theta, or its fixed
design when the matrix data carry no theta).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np
from scipy import signal

from fjrtune.solver.controller import Controller
from fjrtune.solver.methods import DRIVE_TS_S
from fjrtune.solver.frf import MAX_FRF_BYTES, FRFData
from fjrtune.solver.gains import SIGN_CONVENTION, Gains, gains_set_to_dict, signals_block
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


def gains_set_json(joints: Mapping[int, Gains], coupled: Mapping[str, Any] | None = None) -> bytes:
    """All joints in one ``fjrtune.gains-set/1`` document, with the whole-arm check as its
    ``coupled`` block when given."""
    return (json.dumps(gains_set_to_dict(dict(joints), coupled), indent=2) + "\n").encode("utf-8")


def provenance(outcome: Any) -> str:
    """Where a tab's design came from, in words: the data it was designed on (the effective plant
    on the matrix data, or the joint's own file as measured) and the method."""
    req = outcome.request
    method = req.settings.method
    if outcome.design_frf is not None:
        text = (f"{method} design in the dashboard on {outcome.design_frf.source or 'its effective plant'}, other joints "
                f"closed (its own FRF {req.frf.source or 'data'} not used)")
    else:
        text = f"{method} design in the dashboard on {req.frf.source or 'uploaded data'} as measured"
    if outcome.choice:  # why the design shown is not the redesign there (a default kept, a loaded file)
        text += f"; {outcome.choice}"
    return text


def outcome_gains(outcome: Any) -> Gains:
    """A tab's design as its gains file: the design's, with its provenance and the data's units."""
    gains = outcome.gains()
    units = outcome.data.metadata.get("units") or outcome.request.frf.metadata.get("units")
    return replace(gains, frf={**gains.frf, "provenance": provenance(outcome)}, signals=signals_block(units))


@dataclass(frozen=True)
class DriveJoint:
    """One joint of the C header: the drive's controller and what it was designed for.

    Attributes
    ----------
    controller : Controller
        The discrete controller C(z) = u/e the drive runs.
    provenance : str
        Where the design came from (:func:`provenance`).
    spec : mapping
        The gains file's ``spec`` block (empty: unknown).
    zeta_rad_s : float or None
        The design's zeta on its data.
    gain_margin, phase_margin_deg : float or None
        The smallest over the configurations of ``controller`` on the design data (None: infinite
        or unknown).
    discrete_gain_factor : float
        The gain applied after Tustin so that C(z) meets the spec on the data (1: none).
    signals : mapping
        The units of e and u (:func:`fjrtune.solver.gains.signals_block`).
    scheduled : ScheduledController or None
        The drive's gain-scheduled controller (in z at the drive's sample time), written beside
        ``controller`` (the fixed design, valid on every configuration).
    """

    controller: Controller
    provenance: str = ""
    spec: Mapping[str, Any] = field(default_factory=dict)
    zeta_rad_s: float | None = None
    gain_margin: float | None = None
    phase_margin_deg: float | None = None
    discrete_gain_factor: float = 1.0
    signals: Mapping[str, str] = field(default_factory=signals_block)
    scheduled: Any = None

    @classmethod
    def of(cls, design: Any, provenance: str, signals: Mapping[str, str] | None = None) -> "DriveJoint":
        """A solver ``Design``'s drive controller, margins from its ``discrete_analysis``."""
        gms = [a.gain_margin for a in design.discrete_analysis]
        pms = [a.phase_margin_deg for a in design.discrete_analysis]
        return cls(
            controller=design.discrete, provenance=provenance, spec=design.options.to_dict(),
            zeta_rad_s=float(design.zeta_rad_s), gain_margin=_smallest_finite(gms), phase_margin_deg=_smallest_finite(pms),
            discrete_gain_factor=float(design.discrete_gain_factor), signals=signals or signals_block(),
        )


def _smallest_finite(values: list) -> float | None:
    finite = [float(v) for v in values if v is not None and np.isfinite(v)]
    return min(finite) if finite else None


@dataclass(frozen=True)
class CheckedSet:
    """The set of joint designs a tab shows and its whole-arm line checked, as exported.

    Attributes
    ----------
    gains : dict joint -> Gains
    drive : dict joint -> DriveJoint
    coupled : dict or None
        The check's ``coupled`` block (:meth:`fjrtune.solver.coupled.CoupledCheck.to_dict`), with
        a ``scheduled`` entry per scheduled joint saying how it was checked
        (:meth:`fjrtune.app.coupled.ScheduleUse.to_dict`); None without matrix data.
    coupled_line : str
        The verdict in one plain line ("" without one).
    """

    gains: dict[int, Gains]
    drive: dict[int, DriveJoint]
    coupled: dict | None
    coupled_line: str


def checked_set(outcomes: Mapping[int, Any], verdict: Any, default_designs: Mapping[int, Any]) -> CheckedSet:
    """The exported set: the tab's current designs and, with a whole-arm verdict, the defaults it
    closed the other joints with, and the verdict as the ``coupled`` block.

    Parameters
    ----------
    outcomes : mapping joint -> DesignOutcome
        The tab's designs for its current data and settings.
    verdict : CoupledVerdict or None
        The whole-arm verdict the tab shows; it must be of exactly these designs (else ValueError:
        the caller waits for the check of the current set). None: no matrix data, the tab's
        designs alone.
    default_designs : mapping joint -> Design
        The method's coupled-aware default designs (``design_arm(method).designs``), for the
        joints the tab has not designed; a default without its design is exported as its
        controller alone.

    Raises
    ------
    ValueError
        When the verdict is of another set (a design or a check still running, or a check of a
        joint's fixed design while it runs a schedule, or the other way round), or nothing is
        designed.
    """
    if verdict is None:
        if not outcomes:
            raise ValueError("no joint has a design yet; wait for the first design to finish")
        return CheckedSet({j: outcome_gains(o) for j, o in sorted(outcomes.items())},
                          {j: _drive_of(o) for j, o in sorted(outcomes.items())}, None, "")
    checked = verdict.request.designs
    schedules = verdict.request.schedules
    if set(checked) != set(outcomes) or any(checked[j] is not o.design for j, o in outcomes.items()) \
            or any(schedules.get(j) is not (o.scheduled if o.schedule is not None else None) for j, o in outcomes.items()):
        raise ValueError("the whole-arm check of the designs on screen has not finished")
    gains, drive = {}, {}
    method = verdict.request.method
    for j, controller in sorted(verdict.controllers.items()):
        if j in outcomes:
            gains[j], drive[j] = outcome_gains(outcomes[j]), _drive_of(outcomes[j])
            continue
        default = default_designs.get(j)
        if default is not None and np.array_equal(default.discrete.num, controller.num) \
                and np.array_equal(default.discrete.den, controller.den):
            text = f"{method} coupled-aware default, designed on {default.frf.source or 'its effective plant'} (not in this tab)"
            g = default.gains()
            gains[j] = replace(g, frf={**g.frf, "joint": j, "provenance": text})
            drive[j] = DriveJoint.of(default, text)
        else:
            text = f"{method} coupled-aware default (not designed in this tab)"
            gains[j] = Gains(controller, controller, "direct", method, frf={"joint": j, "provenance": text})
            drive[j] = DriveJoint(controller, text, {}, signals=signals_block())
    block = verdict.check.to_dict()
    uses = verdict.schedules
    if uses:
        names = [c.name for c in verdict.matrix.configs]
        block["scheduled"] = {str(j): use.to_dict(names) for j, use in sorted(uses.items())}
    return CheckedSet(gains, drive, block, coupled_line(verdict))


def _drive_of(outcome: Any) -> DriveJoint:
    """A tab's design for the header: its drive's controller and, running a schedule, the drive's
    schedule beside it."""
    drive = DriveJoint.of(outcome.design, provenance(outcome), outcome_gains(outcome).signals)
    if outcome.schedule is not None:
        drive = replace(drive, scheduled=outcome.scheduled.discrete)
    return drive


def coupled_line(verdict: Any) -> str:
    """The whole-arm verdict in one plain line for a file (no markup), with how each scheduled
    joint was checked."""
    from .coupled import schedule_text

    check = verdict.check
    state = "stable" if check.stable else "UNSTABLE"
    worst = check.least_damped
    mode = "" if worst is None else f"; least damped mode {worst[0]} {worst[1].freq_hz:.2f} Hz, decay {worst[1].decay_1_s:.2f} 1/s"
    scheduled = f"; {schedule_text(verdict)}" if verdict.schedules else ""
    return (f"whole arm {state} on {verdict.matrix.source} ({len(check.configs)} configurations, all loops closed "
            f"together{scheduled}){mode}")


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


def _comment(text: str) -> str:
    """``text`` safe inside a C block comment: one line, no comment end."""
    return re.sub(r"[\x00-\x1f\x7f]+", " ", str(text)).replace("*/", "* /")


def _number_text(value: float | None, unit: str = "") -> str:
    return "infinite" if value is None else f"{value:.4g}{unit}"


def _spec_text(spec: Mapping[str, Any]) -> str:
    """The spec block in one line, with units."""
    if not spec:
        return "not recorded"
    parts = [f"g_m {spec.get('gm')}", f"phi_m {spec.get('pm_deg')} deg", f"M_t {spec.get('mt')}",
             f"alpha {spec.get('alpha')} rad/Nm" if spec.get("alpha") else "alpha off",
             f"K {spec.get('stiffness')} Nm/rad" if spec.get("stiffness") else "K off",
             f"W_T roll-off n {spec.get('n')}, tau {spec.get('tau_s')} s" if spec.get("n") and spec.get("tau_s") else "roll-off off"]
    if "order" in spec:
        parts.append(f"order {spec['order']}{' with integrator' if spec.get('integrator') else ''}")
    return ", ".join(parts)


_DFI_LINES = [
    "/* One sample of C(z) = b(z) / a(z) (a[0] = 1, highest power of z first, order n) in direct form I:",
    " * e_hist[i] = e[k-1-i], u_hist[i] = u[k-1-i] (n entries each, zeroed at start). Its state is the",
    " * past signals, which do not jump when a schedule moves the coefficients. */",
    "static inline double fjrtune_dfi_step(const double *b, const double *a, int n, double *e_hist, double *u_hist, double e)",
    "{",
    "    double u = b[0] * e;",
    "    for (int i = 1; i <= n; ++i) u += b[i] * e_hist[i - 1] - a[i] * u_hist[i - 1];",
    "    for (int i = n - 1; i > 0; --i) { e_hist[i] = e_hist[i - 1]; u_hist[i] = u_hist[i - 1]; }",
    "    if (n > 0) { e_hist[0] = e; u_hist[0] = u; }",
    "    return u;",
    "}",
    "",
]


def _schedule_lines(joint: int, sched: Any, ts_s: float) -> list[str]:
    """The C of one joint's schedule: its terms and ``fjrtune_joint<J>_coefficients(theta, b, a)``."""
    if sched.ts_s is None or abs(sched.ts_s - ts_s) > 1e-12 * ts_s:
        raise ValueError(f"joint {joint}: scheduled controller sample time {sched.ts_s} s is not the drive's {ts_s} s")
    order = sched.den[0].size - 1
    pad = [np.concatenate([np.zeros(order + 1 - n.size), n]) for n in sched.num]
    lo, hi = sched.theta_range

    def table(name: str, terms: list) -> list[str]:
        rows = ["    {" + ", ".join(f"{v:.17g}" for v in t) + "}," for t in terms]
        return [f"static const double fjrtune_joint{joint}_{name}[{len(terms)}][{order + 1}] = {{", *rows, "};"]

    p = f"FJRTUNE_JOINT{joint}_SCHEDULE"
    return [
        f"/* Joint {joint}, gain-scheduled on theta (docs/formats.md, \"scheduled\"): C(z; theta) = b(z) / a(z), each",
        f" * coefficient a polynomial of degree {sched.degree} in x = (theta - {sched.center:.17g}) / {sched.scale:.17g}: row k of",
        " * _num and _den holds the coefficients of x^k (highest power of z first). Verified for theta in",
        f" * [{lo:.17g}, {hi:.17g}]; fjrtune_joint{joint}_coefficients clamps theta to it. Run it with",
        " * fjrtune_dfi_step. */",
        f"#define {p}_ORDER {order}",
        f"#define {p}_DEGREE {sched.degree}",
        *table("num", pad),
        *table("den", list(sched.den)),
        f"static inline void fjrtune_joint{joint}_coefficients(double theta, double b[{order + 1}], double a[{order + 1}])",
        "{",
        f"    if (theta < {lo:.17g}) theta = {lo:.17g};",
        f"    if (theta > {hi:.17g}) theta = {hi:.17g};",
        f"    double x = (theta - {sched.center:.17g}) / {sched.scale:.17g}, p = 1.0;",
        f"    for (int i = 0; i <= {p}_ORDER; ++i) b[i] = a[i] = 0.0;",
        f"    for (int k = 0; k <= {p}_DEGREE; ++k, p *= x)",
        f"        for (int i = 0; i <= {p}_ORDER; ++i) {{ b[i] += p * fjrtune_joint{joint}_num[k][i]; a[i] += p * fjrtune_joint{joint}_den[k][i]; }}",
        "    double a0 = a[0];",
        f"    for (int i = 0; i <= {p}_ORDER; ++i) {{ b[i] /= a0; a[i] /= a0; }}",
        "}",
        "",
    ]


def c_header(joints: Mapping[int, DriveJoint], coupled: str = "", ts_s: float = DRIVE_TS_S) -> str:
    """A C header with every joint's discrete controller as biquads, for a drive at ``ts_s``.

    Parameters
    ----------
    joints : mapping of joint number to DriveJoint
        Discrete controllers (in z), each at sample time ``ts_s``, with their provenance, spec and
        what they reach.
    coupled : str
        The whole-arm check of this set in one line ("" without one).
    ts_s : float
        The drive's sample time.

    Returns
    -------
    str
        The header text. ``fjrtune_joint<J>_sos[k] = {b0, b1, b2, a1, a2}`` (a0 = 1) and
        ``fjrtune_biquad_step`` run one sample in direct form II transposed.
    """
    if not joints:
        raise ValueError("no controllers to write")
    lines = [
        "/* Generated by fjrtune. Joint controllers C(z) = u/e as cascaded biquads (second-order",
        " * sections) {b0, b1, b2, a1, a2} with a0 = 1, coefficients of z^-1, for direct form II",
        " * transposed. Run every joint's cascade once per sample (FJRTUNE_TS_S seconds).",
        f" * Signs: {_comment(SIGN_CONVENTION)}.",
        " * Units: per joint below (the arm's: e in rad of link angle, u in Nm of motor torque).",
    ]
    if coupled:
        lines.append(f" * Checked: {_comment(coupled)}.")
    lines += [" */", "#ifndef FJRTUNE_GAINS_H", "#define FJRTUNE_GAINS_H", "", f"#define FJRTUNE_TS_S {ts_s!r}", ""]
    for joint, item in sorted(joints.items()):
        controller = item.controller
        if controller.ts_s is None or abs(controller.ts_s - ts_s) > 1e-12 * ts_s:
            raise ValueError(f"joint {joint}: controller sample time {controller.ts_s} s is not the drive's {ts_s} s")
        sos = biquads(controller)
        num = ", ".join(f"{v:.17g}" for v in controller.num)
        den = ", ".join(f"{v:.17g}" for v in controller.den)
        e_unit, u_unit = item.signals.get("e", "rad"), item.signals.get("u", "Nm")
        lines += [
            f"/* Joint {joint}: u [{_comment(u_unit)}] = C(z) e [{_comment(e_unit)}].",
            f" * Design: {_comment(item.provenance or 'not recorded')}.",
            f" * Spec: {_comment(_spec_text(item.spec))}.",
            f" * Reached: zeta {_number_text(item.zeta_rad_s, ' rad/s')}; this C(z) on the design data: smallest gain "
            f"margin {_number_text(item.gain_margin)}, smallest phase margin {_number_text(item.phase_margin_deg, ' deg')}; "
            f"discrete gain factor {item.discrete_gain_factor:.6g} (after Tustin; 1: none).",
            f" * num(z) = [{num}], den(z) = [{den}] (highest power first). */",
            f"#define FJRTUNE_JOINT{joint}_SECTIONS {sos.shape[0]}",
            f"static const double fjrtune_joint{joint}_sos[{sos.shape[0]}][5] = {{",
        ]
        for b0, b1, b2, _a0, a1, a2 in sos:
            lines.append("    {" + ", ".join(f"{v:.17g}" for v in (b0, b1, b2, a1, a2)) + "},")
        lines += ["};", ""]
        if item.scheduled is not None:
            lines += _schedule_lines(joint, item.scheduled, ts_s)
    lines += _DFI_LINES if any(item.scheduled is not None for item in joints.values()) else []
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

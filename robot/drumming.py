"""The drumming task: strike D1 -> D2 -> D3 -> D4, two strikes per drum at 120 BPM.

Plan: rest at the approach pose of D1 (stick tip ``APPROACH_HEIGHT_M`` above the head), then per
drum two strokes 0.5 s apart, each a quintic down to ``STRIKE_DEPTH_M`` below the head arriving
with tip speed ``STRIKE_SPEED_M_S`` and a mirrored quintic back up (the reference rebounds like a
stick); a rest-to-rest quintic of ``transition_s`` (0.4 s fast, 1.0 s slow) moves between drums.

Each joint runs its discrete controller on the link angle; the drive compensates gravity from the
measured link angles (as when the FRFs were measured), and the rigid inverse dynamics of the
reference (without gravity) is fed forward unless ``feedforward=False``. Reported: per joint
the RMS tracking error outside and inside the strike windows (+-``WINDOW_S`` around the planned
strikes) and the maximum error; per strike the timing error, the impact speed, the peak force and
the strike-point error (distance of the first contact point from the drum centre).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
import pinocchio as pin

from fjrtune.solver.cancel import CancelToken
from fjrtune.solver.controller import Controller
from fjrtune.solver.scheduled import ScheduledController

from .drives import DriveBank, JointDrive
from .drums import Drum, load_drums
from .model import Arm, build_arm, reflected_inertias
from .params import N_JOINTS, RobotParams, load_params
from ._simulator import SimResult, Simulator, equilibrium_state
from ._trajectory import NOMINAL_POSE_RAD, Segment, ik, sample, tip_velocity_to_joint

DRUMMING_FORMAT = "fjrtune.drumming/1"
BEAT_S = 0.5                # 120 BPM
STROKE_DOWN_S = 0.25
APPROACH_HEIGHT_M = 0.08
STRIKE_DEPTH_M = 0.01
STRIKE_SPEED_M_S = 0.6
LEAD_IN_S = 0.25
TAIL_S = 0.75
WINDOW_S = 0.05
# contacts on one drum closer than this belong to one strike (stick bounce)
BOUNCE_GAP_S = 0.1


@dataclass(frozen=True)
class PlannedStrike:
    drum: int
    time_s: float


@dataclass(frozen=True)
class DrumPlan:
    """The sampled reference and the planned strikes."""

    t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    strikes: tuple[PlannedStrike, ...]
    transition_s: float

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] + (self.t_s[1] - self.t_s[0]))

    def window_mask(self, half_width_s: float = WINDOW_S) -> np.ndarray:
        """True for samples within +-half_width_s of a planned strike."""
        mask = np.zeros(self.t_s.size, dtype=bool)
        for s in self.strikes:
            mask |= np.abs(self.t_s - s.time_s) <= half_width_s
        return mask


def plan_drumming(arm: Arm, drums: Sequence[Drum], transition_s: float = 0.4, ts_s: float = 0.001) -> DrumPlan:
    """Joint-space reference striking every drum twice in order."""
    if not (isinstance(transition_s, (int, float)) and math.isfinite(transition_s) and 0.1 <= transition_s <= 10):
        raise ValueError(f"transition {transition_s!r} s must be a number in [0.1, 10] s (the paper uses 0.4 and 1.0)")
    if not drums:
        raise ValueError("the drumming task needs at least one drum")
    segments: list[Segment] = []
    strikes: list[PlannedStrike] = []
    t = LEAD_IN_S
    prev_approach = None
    zero = np.zeros(N_JOINTS)
    for i, drum in enumerate(drums):
        seed = NOMINAL_POSE_RAD.copy()
        seed[0] = math.atan2(drum.centre_m[1], drum.centre_m[0])
        q_app = ik(arm, drum.centre_m + APPROACH_HEIGHT_M * drum.normal, seed if prev_approach is None else prev_approach)
        q_app = ik(arm, drum.centre_m + APPROACH_HEIGHT_M * drum.normal, q_app, nominal=q_app)
        q_hit = ik(arm, drum.centre_m - STRIKE_DEPTH_M * drum.normal, q_app, nominal=q_app)
        v_hit = tip_velocity_to_joint(arm, q_hit, -STRIKE_SPEED_M_S * drum.normal)
        if prev_approach is not None:
            segments.append(Segment(t, t + transition_s, prev_approach, q_app, zero, zero))
            t += transition_s
        elif not segments:
            first = q_app
        for _ in range(2):
            segments.append(Segment(t, t + STROKE_DOWN_S, q_app, q_hit, zero, v_hit))
            # the reference reaches the head plane STRIKE_DEPTH_M before its lowest point
            strikes.append(PlannedStrike(i, t + STROKE_DOWN_S - STRIKE_DEPTH_M / STRIKE_SPEED_M_S))
            segments.append(Segment(t + STROKE_DOWN_S, t + BEAT_S, q_hit, q_app, -v_hit, zero))
            t += BEAT_S
        prev_approach = q_app
    duration = t + TAIL_S
    lead = Segment(0.0, LEAD_IN_S, first, first, zero, zero)
    tt, q, qd, qdd = sample([lead] + segments, ts_s, duration)
    return DrumPlan(tt, q, qd, qdd, tuple(strikes), float(transition_s))


@dataclass
class StrikeReport:
    drum: str
    planned_time_s: float
    time_s: float | None
    impact_velocity_m_s: float | None
    peak_force_n: float | None
    position_error_m: float | None

    @property
    def timing_error_s(self) -> float | None:
        return None if self.time_s is None else self.time_s - self.planned_time_s

    def to_dict(self) -> dict:
        return {"drum": self.drum, "time_s": self.time_s, "planned_time_s": self.planned_time_s,
                "impact_velocity_m_s": self.impact_velocity_m_s, "peak_force_n": self.peak_force_n,
                "position_error_m": self.position_error_m}


@dataclass
class JointReport:
    joint: int
    rms_no_impact_rad: float
    rms_impact_rad: float
    max_abs_error_rad: float

    def to_dict(self) -> dict:
        return {"joint": self.joint, "rms_no_impact_rad": self.rms_no_impact_rad,
                "rms_impact_rad": self.rms_impact_rad, "max_abs_error_rad": self.max_abs_error_rad}


@dataclass(frozen=True)
class DrumConsistency:
    """How alike the two strikes on one drum are: the paper's acoustic consistency (Fig. 13).

    Two strikes sound alike when they land with the same force at the same point of the beat, so
    the mismatch is the difference of their peak forces and of their timing errors (the second
    strike's interval from the first, minus the planned beat). None where a strike was missed.
    """

    drum: str
    peak_force_n: tuple[float | None, ...]
    timing_error_s: tuple[float | None, ...]

    @staticmethod
    def _spread(values: tuple[float | None, ...]) -> float | None:
        if len(values) < 2 or any(v is None for v in values):
            return None
        return float(max(values) - min(values))

    @property
    def force_mismatch_n(self) -> float | None:
        """max - min of the strikes' peak forces (N)."""
        return self._spread(self.peak_force_n)

    @property
    def force_mismatch_rel(self) -> float | None:
        """The force mismatch relative to the mean peak force."""
        d = self.force_mismatch_n
        return None if d is None else d / float(np.mean(self.peak_force_n))

    @property
    def timing_mismatch_s(self) -> float | None:
        """max - min of the strikes' timing errors (s)."""
        return self._spread(self.timing_error_s)

    def to_dict(self) -> dict:
        return {"drum": self.drum, "peak_force_n": list(self.peak_force_n), "timing_error_s": list(self.timing_error_s),
                "force_mismatch_n": self.force_mismatch_n, "force_mismatch_rel": self.force_mismatch_rel,
                "timing_mismatch_s": self.timing_mismatch_s}


def acoustic_consistency(strikes: Sequence[StrikeReport]) -> list[DrumConsistency]:
    """Per drum, in the order struck, the consistency of its strikes."""
    by_drum: dict[str, list[StrikeReport]] = {}
    for s in strikes:
        by_drum.setdefault(s.drum, []).append(s)
    return [DrumConsistency(d, tuple(s.peak_force_n for s in ss), tuple(s.timing_error_s for s in ss))
            for d, ss in by_drum.items()]


@dataclass
class DrummingResult:
    plan: DrumPlan
    sim: SimResult
    drums: tuple[Drum, ...]
    joints: list[JointReport]
    strikes: list[StrikeReport]
    method: str | None = None
    sim_arm: Arm | None = None
    feedforward: bool = True

    @property
    def realtime_factor(self) -> float:
        return self.sim.realtime_factor

    @property
    def t_s(self) -> np.ndarray:
        return self.plan.t_s

    @property
    def q(self) -> np.ndarray:
        """Link angles (n, 7)."""
        return self.sim.q

    @property
    def q_ref(self) -> np.ndarray:
        return self.plan.q

    def theta_rates(self) -> list[tuple[float, float, float]]:
        """Per joint, theta = M(q)[j, j] along the run (the simulated link angles): its smallest
        and largest value (kg m^2) and the largest relative rate |d theta / dt| / theta (1/s).

        A scheduled drive's frozen-loop checks stand for the moving loop while theta changes slowly
        against the loop's crossover; this says how slowly it changes on the task.
        """
        arm = self.sim_arm if self.sim_arm is not None else build_arm(load_params())
        theta = reflected_inertias(arm, self.sim.q)
        rate = np.abs(np.gradient(theta, self.sim.t_s, axis=0)) / theta
        return [(float(theta[:, j].min()), float(theta[:, j].max()), float(rate[:, j].max())) for j in range(theta.shape[1])]

    @property
    def consistency(self) -> list[DrumConsistency]:
        """Per drum, how alike its two strikes are (:func:`acoustic_consistency`)."""
        return acoustic_consistency(self.strikes)

    @property
    def strike_windows(self) -> list[tuple[float, float]]:
        """(start, end) of every strike window, s."""
        return [(s.time_s - WINDOW_S, s.time_s + WINDOW_S) for s in self.plan.strikes]

    def to_dict(self) -> dict:
        """The ``fjrtune.drumming/1`` JSON document."""
        doc = {"format": DRUMMING_FORMAT}
        if self.method is not None:
            doc["method"] = self.method
        doc.update({
            "transition_s": self.plan.transition_s,
            "feedforward": self.feedforward,
            "duration_s": self.plan.duration_s,
            "realtime_factor": self.realtime_factor,
            "joints": [j.to_dict() for j in self.joints],
            "strikes": [s.to_dict() for s in self.strikes],
            "acoustic": [c.to_dict() for c in self.consistency],
        })
        return doc


def group_strikes(sim: SimResult) -> list[tuple[int, float, float, float, np.ndarray]]:
    """Contacts merged into strikes: (drum, time, impact speed, peak force, contact point)."""
    out: list[list] = []
    for c in sorted(sim.contacts, key=lambda c: c.start_s):
        prev = next((g for g in reversed(out) if g[0] == c.drum), None)
        if prev is not None and c.start_s - prev[5] < BOUNCE_GAP_S:
            prev[3] = max(prev[3], c.peak_force_n)
            prev[5] = c.end_s
            continue
        out.append([c.drum, c.start_s, c.impact_velocity_m_s, c.peak_force_n, c.point_m, c.end_s])
    return [(g[0], g[1], g[2], g[3], g[4]) for g in out]


def evaluate(plan: DrumPlan, sim: SimResult, drums: Sequence[Drum]) -> tuple[list[JointReport], list[StrikeReport]]:
    """Tracking and strike metrics of one run."""
    err = plan.q - sim.q
    inside = plan.window_mask()
    joints = []
    for j in range(N_JOINTS):
        e = err[:, j]
        joints.append(JointReport(
            joint=j + 1,
            rms_no_impact_rad=float(np.sqrt(np.mean(e[~inside] ** 2))),
            rms_impact_rad=float(np.sqrt(np.mean(e[inside] ** 2))) if inside.any() else float("nan"),
            max_abs_error_rad=float(np.max(np.abs(e))),
        ))
    detected = group_strikes(sim)
    used: set[int] = set()
    strikes = []
    for ps in plan.strikes:
        best = None
        for k, (drum, t, v, f, point) in enumerate(detected):
            if k in used or drum != ps.drum or not (ps.time_s - 0.2 <= t <= ps.time_s + 0.25):
                continue
            if best is None or abs(t - ps.time_s) < abs(detected[best][1] - ps.time_s):
                best = k
        d = drums[ps.drum]
        if best is None:
            strikes.append(StrikeReport(d.name, ps.time_s, None, None, None, None))
            continue
        used.add(best)
        drum, t, v, f, point = detected[best]
        rel = point - d.centre_m
        lateral = rel - np.dot(rel, d.normal) * d.normal
        strikes.append(StrikeReport(d.name, ps.time_s, float(t), float(v), float(f), float(np.linalg.norm(lateral))))
    return joints, strikes


def link_drives(controllers: Mapping[int, Controller | ScheduledController]) -> DriveBank:
    """Link-angle feedback drives from one discrete controller per joint (keys 1..7), fixed or
    scheduled on the joint's M(q)[j, j]."""
    missing = [j for j in range(1, N_JOINTS + 1) if j not in controllers]
    if missing:
        raise ValueError(f"no controller for joint(s) {', '.join(map(str, missing))}; give one per joint 1..{N_JOINTS}")
    return DriveBank.from_drives([JointDrive(controllers[j], "link") for j in range(1, N_JOINTS + 1)])


def run_drumming(controllers: Mapping[int, Controller | ScheduledController], transition_s: float = 0.4, feedforward: bool = True,
                 params: RobotParams | None = None, drums: Sequence[Drum] | None = None, seed: int = 0,
                 method: str | None = None, plan: DrumPlan | None = None, cancel: CancelToken | None = None,
                 progress: Callable[[str, int, int], None] | None = None) -> DrummingResult:
    """Simulate the drumming task with the given joint controllers.

    Parameters
    ----------
    controllers : mapping joint (1..7) -> Controller or ScheduledController
        Discrete controllers (in z) at the drive's sample time, acting on the link-angle error; a
        scheduled one runs frozen at the joint's M(q_meas)[j, j] every sample
        (:class:`.drives.ScheduledDrives`).
    transition_s : float
        Duration of the moves between drums.
    feedforward : bool
        Feed forward the rigid inverse dynamics M q''_ref + c + B q''_ref + fv q'_ref (gravity is the drive's).
    cancel : CancelToken, optional
        Stops the simulation (:class:`fjrtune.solver.cancel.Cancelled`) within 0.5 s of simulated time.
    progress : callable, optional
        ``progress("drums played", k, n)`` as the simulation passes each drum's last strike
        (its window included), k = 1..n, n the number of drums.
    """
    params = params or load_params()
    drums = tuple(drums) if drums is not None else load_drums()
    for j, c in controllers.items():
        if c.ts_s is None:
            raise ValueError(f"joint {j}: controller must be discrete (z) at ts={params.ts_s} s")
        if abs(c.ts_s - params.ts_s) > 1e-12:
            raise ValueError(f"joint {j}: controller sample time {c.ts_s} s differs from the drive's {params.ts_s} s; "
                             "re-discretize it at the drive rate")
    arm = build_arm(params)
    bank = link_drives(controllers)
    plan = plan or plan_drumming(arm, drums, transition_s, params.ts_s)
    data = arm.model.createData()
    n = plan.t_s.size
    ff = np.zeros((n, N_JOINTS))
    if feedforward:
        for k in range(n):
            ff[k] = (pin.rnea(arm.model, data, plan.q[k], plan.qd[k], plan.qdd[k])
                     - pin.computeGeneralizedGravity(arm.model, data, plan.q[k]))
        ff += params.motor_inertia_kgm2 * plan.qdd + params.viscous_friction_nms_per_rad * plan.qd
    reference = np.zeros((n, 2 * N_JOINTS))
    reference[:, :N_JOINTS] = plan.q
    x0 = equilibrium_state(arm, params, plan.q[0])
    reference[:, N_JOINTS:] = x0[N_JOINTS:2 * N_JOINTS]
    sim = Simulator(arm, params, drums, seed=seed)
    res = sim.run(x0, bank, reference, ff, cancel=cancel, progress=_drums_played(plan, progress))
    joints, strikes = evaluate(plan, res, drums)
    return DrummingResult(plan, res, drums, joints, strikes, method, arm, feedforward)


def _drums_played(plan: DrumPlan, progress: Callable[[str, int, int], None] | None):
    """The simulator's sample count as drums played for ``progress`` (None without one): a drum
    counts once the simulation is past its last strike's window, the user's notion of how far
    the task is; each count is told once."""
    if progress is None:
        return None
    last: dict[int, float] = {}
    for s in plan.strikes:
        last[s.drum] = max(last.get(s.drum, s.time_s), s.time_s)
    ends = sorted(t + WINDOW_S for t in last.values())
    ts = float(plan.t_s[1] - plan.t_s[0])
    told = [0]

    def samples(_what: str, k: int, n: int) -> None:
        played = len(ends) if k >= n else sum(k * ts >= e for e in ends)
        for count in range(told[0] + 1, played + 1):
            progress("drums played", count, len(ends))
        told[0] = max(told[0], played)

    return samples


def format_report(result: DrummingResult) -> str:
    """The per-joint and per-strike tables as text."""
    lines = [f"drumming, transition {result.plan.transition_s:g} s"
             + (f", method {result.method}" if result.method else "")
             + f": {result.plan.duration_s:.2f} s simulated, real-time factor {result.realtime_factor:.1f}x",
             "", "joint  rms outside strikes [mrad]  rms in strike windows [mrad]  max |error| [mrad]"]
    for j in result.joints:
        lines.append(f"{j.joint:5d}  {1e3 * j.rms_no_impact_rad:26.3f}  {1e3 * j.rms_impact_rad:28.3f}  {1e3 * j.max_abs_error_rad:18.3f}")
    lines += ["", "drum  planned [s]  timing error [ms]  impact speed [m/s]  peak force [N]  strike-point error [mm]"]
    for s in result.strikes:
        if s.time_s is None:
            lines.append(f"{s.drum:>4}  {s.planned_time_s:11.3f}  missed (no contact)")
        else:
            lines.append(f"{s.drum:>4}  {s.planned_time_s:11.3f}  {1e3 * s.timing_error_s:17.1f}  {s.impact_velocity_m_s:18.3f}"
                         f"  {s.peak_force_n:14.1f}  {1e3 * s.position_error_m:23.1f}")
    lines += ["", "acoustic consistency: mismatch between the two strikes on each drum",
              "drum  peak force mismatch [N]  [%]  timing mismatch [ms]"]
    for c in result.consistency:
        lines.append(format_consistency(c))
    return "\n".join(lines)


def format_consistency(c: DrumConsistency) -> str:
    """One drum's row of the acoustic-consistency table."""
    if c.force_mismatch_n is None:
        return f"{c.drum:>4}  a strike missed"
    return f"{c.drum:>4}  {c.force_mismatch_n:23.1f}  {100 * c.force_mismatch_rel:3.0f}  {1e3 * c.timing_mismatch_s:20.1f}"


def run(controllers: Mapping[int, Controller], transition_s: float = 0.4, **kwargs) -> DrummingResult:
    """Shorthand for :func:`run_drumming`."""
    return run_drumming(controllers, transition_s, **kwargs)

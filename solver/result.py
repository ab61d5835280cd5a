"""The outcome of a synthesis: how it ended, its iterations, the constraints binding at its
result, and what each start of a multi-start reached."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from .analysis import ConfigAnalysis
from .controller import Controller, Structure
from ._loop_data import TOP_LOOP_GAIN


class Status(str, enum.Enum):
    """How a synthesis ended (a ``str``, so it compares and serializes as its value)."""

    CONVERGED = "converged"  # a step valid on every point gained less than the tolerance
    ITERATION_LIMIT = "iteration_limit"
    SOLVER_FAILED = "solver_failed"  # a subproblem could not be solved; the best so far is kept
    INFEASIBLE = "infeasible"  # no controller meeting the spec was found
    REJECTED = "rejected"  # the final Nyquist test rejected iterates; an earlier one is returned
    TIME_BUDGET = "time_budget"  # stopped at its time budget with the best so far
    ABANDONED = "abandoned"  # its caller stopped it (a cancelled multi-start)
    # the data's low end limits the design: a configuration's loop crosses over below the lowest
    # line (or not at all), or |W_S S| <= 1 binds at the lowest frequency it is held at, so that
    # zeta measures the data's floor, not the loop (docs/method.md, "The low end of the data")
    DATA_LIMITED = "data_limited"


@dataclass(frozen=True)
class IterationRecord:
    """One iteration: zeta reached, wall time, the last subproblem's solve in words (a
    :class:`fjrtune.solver._conic.Solve` as text; ``initial`` for the start), step length accepted,
    working-set points per cone kind, the controller after the iteration, and the subproblems
    solved (more than one when constraint generation added points)."""

    iteration: int
    zeta_rad_s: float
    seconds: float
    status: str
    step: float
    working_points: int
    controller: Controller | None = None
    solves: int = 1


@dataclass(frozen=True)
class Binding:
    """A constraint at (or nearly at) its bound: activity = left side / right side."""

    constraint: str
    config: str
    freq_hz: float
    activity: float

    def describe(self) -> str:
        """One line in words."""
        what = {
            "margin": "margin circle",
            "T": "|W_T T| <= 1",
            "U": "|W_U U| <= 1",
            "GS": "|K G S| <= 1 (dynamic stiffness)",
            "S": "|W_S S| <= 1 (bandwidth)",
            "rolloff": f"roll-off |L| <= {TOP_LOOP_GAIN} at the top of the data",
        }[self.constraint]
        where = "w -> 0" if self.freq_hz == 0.0 else f"{self.freq_hz:.3g} Hz"
        return f"{what} at {where} on configuration '{self.config}' ({100 * self.activity:.1f}% of bound)"


@dataclass(frozen=True)
class StartOutcome:
    """What one start of a multi-start reached.

    Attributes
    ----------
    name : str
        Where the start came from (``automatic``, ``band 2``, ``heuristic``, ``model``,
        ``tustin``, ``last design``, ``given``).
    initial : Controller or None
        The start's controller (None when it could not be built).
    zeta_rad_s : float
        zeta reached from it (0 when infeasible).
    status : Status
    seconds : float
    note : str
    """

    name: str
    initial: Controller | None
    zeta_rad_s: float
    status: Status
    seconds: float
    note: str = ""

    def to_dict(self) -> dict:
        """The gains file's ``achieved.starts`` entry."""
        return {"name": self.name, "zeta_rad_s": self.zeta_rad_s, "status": self.status.value,
                "seconds": self.seconds, **({"note": self.note} if self.note else {})}


@dataclass(frozen=True)
class SynthesisResult:
    """Outcome of :func:`synthesize` (one start) or :func:`fjrtune.solver.multistart.search`.

    Attributes
    ----------
    controller : Controller or None
        Best feasible controller found (None when ``feasible`` is False).
    zeta_rad_s : float
        Sensitivity crossover zeta reached: |zeta/(j w) S| <= 1 on all data.
    feasible : bool
        False when no controller meeting the spec was found.
    status : Status
    diagnosis : str or None
        In words: why it stopped early, why iterates were rejected, or why the spec cannot be met.
    history : list of IterationRecord
        Iteration 0 is the start (after any gain back-off or restore).
    binding : list of Binding
        Constraints within 2 % of their bound at the result, worst first.
    seconds : float
        Wall time of the whole synthesis.
    initial : Controller or None
        The start the winning descent began from.
    structure : Structure
    analysis : list of ConfigAnalysis
        ``controller`` on every configuration (empty when infeasible).
    starts : list of StartOutcome
        Every start's outcome (one entry for a single start).
    warnings : list of str
        Things the user must know (e.g. iterates rejected by the final Nyquist test).
    """

    controller: Controller | None
    zeta_rad_s: float
    feasible: bool
    status: Status
    diagnosis: str | None
    history: list[IterationRecord]
    binding: list[Binding]
    seconds: float
    initial: Controller | None = None
    structure: Structure = field(default_factory=Structure)
    analysis: list[ConfigAnalysis] = field(default_factory=list)
    starts: list[StartOutcome] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

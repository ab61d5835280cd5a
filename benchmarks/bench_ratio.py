"""fjrtune's zeta against the paper's formulation on random plant families: the distribution of the ratio.

The larger sweep of tests/test_synthesis_property.py (issue 8, point 4). For each family kind
(fjrtune.solver.plants.random_family: two- and three-mass joints with 0-3 samples of delay, 3-8
configurations, 5x-400x inertia spread, 1 % noise; type-0 flexible transmissions with discrete
designs and an integrator), cases of seeds seed0, seed0 + 1, ...: orders 2, 3, 4 in turn, a spec
from fjrtune.solver.plants.random_spec (sigma uniform in [1, 1.3]), the design from
fjrtune.solver.design.design, the paper's formulation (fjrtune.solver._reference) from each of the
design's starts, and the design checked on the true model (fjrtune.solver._true_plant_check.true_check).

ratio = fjrtune's zeta / the best zeta of a valid reference result (stable and within the spec on
the data lines); the property tests ask ratio >= 0.99. fjrtune holds the spec between the lines
too (docs/method.md, "Between the lines"), the reference on the lines only, so each case also
says whether that best reference design meets the spec on the true model.

Run: ``python benchmarks/bench_ratio.py [--cases 12] [--n-freq 150] [--kinds two_mass,three_mass,type0]``.
Prints one line per case, then per kind: the ratio's min, quartiles, median and max, how many are
below 0.99, the cases without a valid reference, design failures (DesignError, or an exception),
true-model failures (of fjrtune's design and of the best reference design), and wall times.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

from fjrtune.solver.design import DesignError, DesignOptions, design
from fjrtune.solver.plants import FAMILY_KINDS, random_family, random_spec
from fjrtune.solver._reference import synthesize_reference
from fjrtune.solver._true_plant_check import true_check

RATIO = 0.99  # the property tests' bound (issue 8, point 4)
TS_S = 0.001


@dataclass
class Case:
    kind: str
    seed: int
    order: int
    integrator: bool
    sigma: float
    zeta_rad_s: float = float("nan")
    best_reference_rad_s: float = float("nan")
    starts: int = 0
    design_s: float = 0.0
    reference_s: float = 0.0
    true_ok: bool = False
    reference_true_ok: bool | None = None  # the best valid reference result on the true model
    failure: str = ""

    @property
    def ratio(self) -> float:
        return self.zeta_rad_s / self.best_reference_rad_s


def run_case(kind: str, seed: int, order: int, n_freq: int) -> Case:
    """One case: family, spec, design, reference from every start, true-model check."""
    rng = np.random.default_rng(seed)
    plants, frf = random_family(rng, kind, n_freq=n_freq, ts_s=TS_S)
    spec = random_spec(rng, frf)
    integrator = kind == "type0" or (seed // 3) % 2 == 1
    # budget_s: every start runs to convergence however loaded the machine, so the result does
    # not depend on timing (the default 10 s budget is for interactive use)
    options = DesignOptions(spec=spec, order=order, integrator=integrator, discrete=kind == "type0", ts_s=TS_S, budget_s=600.0)
    case = Case(kind, seed, order, integrator, spec.sigma)
    t0 = time.perf_counter()
    try:
        d = design(frf, options)
    except DesignError as exc:
        case.design_s = time.perf_counter() - t0
        case.failure = f"design failed: {str(exc)[:120]}"
        return case
    except Exception as exc:  # a crash of the synthesis is a finding too: record it, go on
        case.design_s = time.perf_counter() - t0
        case.failure = f"design raised {type(exc).__name__}: {str(exc)[:120]}"
        return case
    case.design_s = time.perf_counter() - t0
    case.zeta_rad_s = d.zeta_rad_s
    result = d.synthesis
    starts = [s.initial for s in getattr(result, "starts", None) or [] if s.initial is not None] or [result.initial]
    # the same start descended with other step caps is one start for the reference
    starts = list({(tuple(c.num), tuple(c.den)): c for c in starts}.values())
    case.starts = len(starts)
    t0 = time.perf_counter()
    # design() bounds continuous poles below half the drive's Nyquist frequency (solver/design.py).
    refs = [synthesize_reference(frf, spec, options.structure, s, max_pole_rad_s=0.5 * np.pi / TS_S) for s in starts]
    case.reference_s = time.perf_counter() - t0
    valid = [r for r in refs if r.valid]
    if valid:
        best = max(valid, key=lambda r: r.zeta_rad_s)
        case.best_reference_rad_s = best.zeta_rad_s
        # the reference holds the spec on the lines only: does its best design hold between them?
        case.reference_true_ok = true_check(best.controller, plants, spec, frf, noise=0.01).ok
    else:
        case.failure = "no valid reference: " + "; ".join(r.violations[0] for r in refs if r.violations)[:120]
    check = true_check(d.controller, plants, spec, frf, noise=0.01)
    case.true_ok = check.ok
    if not check.ok:
        case.failure = (case.failure + "; " if case.failure else "") + f"true model: {check.violations[0][:140]} ({len(check.violations)} in all)"
    return case


def summary(cases: list[Case], label: str) -> None:
    ratios = np.array([c.ratio for c in cases if np.isfinite(c.ratio)])
    design_s = np.array([c.design_s for c in cases])
    ref_s = np.array([c.reference_s for c in cases])
    print(f"\n{label}: {len(cases)} cases, {ratios.size} with a ratio")
    if ratios.size:
        q = np.quantile(ratios, [0.0, 0.25, 0.5, 0.75, 1.0])
        print(f"  ratio min {q[0]:.4f}  q1 {q[1]:.4f}  median {q[2]:.4f}  q3 {q[3]:.4f}  max {q[4]:.4f};  below {RATIO}: {int(np.sum(ratios < RATIO))}")
    designed = [c for c in cases if not c.failure.startswith("design")]
    print(f"  no valid reference: {sum(c.failure.startswith('no valid reference') for c in cases)};  design failed (DesignError): "
          f"{sum(c.failure.startswith('design failed') for c in cases)};  design raised: {sum(c.failure.startswith('design raised') for c in cases)};  "
          f"true-model check failed: {sum(not c.true_ok for c in designed)} of {len(designed)};  "
          f"the best reference's true-model check failed: {sum(c.reference_true_ok is False for c in cases)} of {sum(c.reference_true_ok is not None for c in cases)}")
    print(f"  wall time: design median {np.median(design_s):.2f} s (max {design_s.max():.2f}, total {design_s.sum():.1f}); "
          f"reference median {np.median(ref_s):.2f} s (total {ref_s.sum():.1f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", type=int, default=12, help="cases per family kind")
    parser.add_argument("--n-freq", type=int, default=150, help="frequencies per configuration")
    parser.add_argument("--kinds", default=",".join(FAMILY_KINDS), help="comma-separated family kinds")
    parser.add_argument("--seed0", type=int, default=100, help="first seed")
    args = parser.parse_args()
    t_all = time.perf_counter()
    by_kind: dict[str, list[Case]] = {}
    for kind in args.kinds.split(","):
        for i in range(args.cases):
            c = run_case(kind, args.seed0 + i, 2 + i % 3, args.n_freq)
            by_kind.setdefault(kind, []).append(c)
            print(f"{c.kind:10s} seed {c.seed:4d} order {c.order} {'int ' if c.integrator else '    '}sigma {c.sigma:.3f}  "
                  f"zeta {c.zeta_rad_s:9.4g}  ref {c.best_reference_rad_s:9.4g}  ratio {c.ratio:7.4f}  starts {c.starts}  "
                  f"design {c.design_s:6.2f} s  ref {c.reference_s:6.1f} s  true {'ok' if c.true_ok else 'FAIL'}  "
                  f"ref true {'-' if c.reference_true_ok is None else 'ok' if c.reference_true_ok else 'FAIL'}  {c.failure}", flush=True)
    for kind, cases in by_kind.items():
        summary(cases, kind)
    summary([c for cases in by_kind.values() for c in cases], "all kinds")
    print(f"\ntotal wall time {time.perf_counter() - t_all:.1f} s")


if __name__ == "__main__":
    main()

"""Gain-scheduled synthesis on generated families: its gain over the fixed design, and its time.

Issue 21, item 5. Families of fjrtune.solver.plants.random_chain_family (physical two- and
three-mass chains whose link inertia theta varies; 3-8 configurations over 5x-100x, neighbours at
most 4x apart, 1 % noise, 150 lines on 0.1-100 Hz, one sample of delay), a spec from
fjrtune.solver.plants.random_spec, order 2. Per case: the fixed design (multi-start search), each
configuration designed alone, and the scheduled design of degree 1 (and 2 with --degree 2); each
frozen loop checked on the true plant at the configurations and at 3 values of theta between each
pair (fjrtune.solver._true_plant_check.true_check): unstable, or missing the spec where the fixed
design meets it there (the fixed design itself can miss it between the configurations).

gain = geometric mean over the configurations of zeta_i (scheduled) / zeta_i (fixed); allowed =
the same with zeta_i designed alone (what the per-pose optima allow). The issue's target: gain >=
1.3 where allowed >= 1.5, and a scheduled search within 3x a fixed one.

Run: ``python benchmarks/bench_scheduled.py [--cases 8] [--seed0 0] [--degree 1] [--spec random|paper] [--output motor|link]``
(link: the response at the link angle, as the arm's FRFs are; motor: collocated).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from fjrtune.solver import plants
from fjrtune.solver._true_plant_check import true_check
from fjrtune.solver.controller import Structure
from fjrtune.solver.frf import FRFConfig, FRFData
from fjrtune.solver.multistart import search
from fjrtune.solver.scheduled_synthesis import between_thetas, synthesize_scheduled
from fjrtune.solver.specs import Spec

MAX_STEP = 4.0  # neighbouring configurations at most this far apart in theta


PAPER_SPEC = Spec(gm=2.0, pm_deg=28.955, mt=1.3)  # the paper's margins (sigma = 1, r_m = 0.5), no U bound, no roll-off


def family(seed: int, n_freq: int = 150, spec: str = "random", output: str = "motor"):
    """One random case: (true family, FRF, spec, masses)."""
    rng = np.random.default_rng(seed)
    masses = 2 + int(rng.integers(0, 2))
    spread = float(np.exp(rng.uniform(np.log(5.0), np.log(100.0))))
    n_configs = max(int(rng.integers(3, 9)), int(np.ceil(np.log(spread) / np.log(MAX_STEP))) + 1)
    fam, thetas = plants.random_chain_family(rng, min(n_configs, 8), spread, 0.001, masses, output)
    freq = np.geomspace(0.1, 100.0, n_freq)
    responses = plants.noisy([fam.plant(t).evaluate(2 * np.pi * freq) for t in thetas], rng, 0.01)
    frf = FRFData.from_arrays(freq, np.column_stack(responses), names=[f"J{t:.3g}" for t in thetas], thetas=thetas)
    drawn = plants.random_spec(rng, frf)
    return fam, frf, (drawn if spec == "random" else PAPER_SPEC), masses


def true_ok(fam, frf: FRFData, controller, fixed, spec) -> tuple[int, int, int, int]:
    """On the true plant at and between the configurations: (frozen loops unstable, loops that miss
    the spec where the fixed design meets it, values where the fixed design misses it, values
    checked)."""
    thetas = np.array(frf.thetas)
    freq = frf.configs[0].freq_hz
    unstable = worse = fixed_misses = 0
    values = np.r_[thetas, between_thetas(thetas, 3)]
    for theta in values:
        plant = fam.plant(theta)
        data = FRFData((FRFConfig("t", freq, plant.evaluate(2 * np.pi * freq), float(theta)),), {}, None)
        check = true_check(controller.at(theta), [plant], spec, data)
        fixed_ok = true_check(fixed, [plant], spec, data).ok
        unstable += not check.stable
        worse += check.stable and not check.ok and fixed_ok
        fixed_misses += not fixed_ok
    return unstable, worse, fixed_misses, values.size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--cases", type=int, default=8)
    parser.add_argument("--seed0", type=int, default=0)
    parser.add_argument("--degree", type=int, default=1)
    parser.add_argument("--output", choices=("motor", "link"), default="motor",
                        help="the FRF's output: the motor angle (collocated) or the link angle (the arm's FRFs)")
    parser.add_argument("--spec", choices=("random", "paper"), default="random",
                        help="random: fjrtune.solver.plants.random_spec (U bounds and roll-offs in half the cases each); "
                             "paper: the paper's margins only, where the light poses can reach far more than the heavy one")
    args = parser.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f}; spec {args.spec}, output {args.output}, degree {args.degree}")
    gains, allowed, ratios, fixed_s, sched_s, failures, rows = [], [], [], [], [], 0, []
    for seed in range(args.seed0, args.seed0 + args.cases):
        fam, frf, spec, masses = family(seed, spec=args.spec, output=args.output)
        th = np.array(frf.thetas)
        t0 = time.perf_counter()
        fixed = search(frf, spec, Structure())
        t_fixed = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = synthesize_scheduled(frf, spec, Structure(), args.degree, fixed=fixed)
        t_sched = time.perf_counter() - t0 + t_fixed  # the scheduled search includes its fixed design
        head = (f"seed {seed:3d} {masses}-mass {th.size} configs {th.max() / th.min():6.1f}x "
                f"fixed {t_fixed:5.2f} s scheduled {t_sched:5.2f} s")
        if not result.feasible:
            print(f"{head}  no schedule: {result.diagnosis}")
            continue
        unstable, worse, fixed_misses, checked = true_ok(fam, frf, result.controller, fixed.controller, spec)
        failures += unstable + worse > 0
        allow = float(np.exp(np.mean(np.log(np.array(result.alone_zetas) / np.array(result.fixed_zetas)))))
        gains.append(result.gain)
        allowed.append(allow)
        ratios.append(result.ratio)
        fixed_s.append(t_fixed)
        sched_s.append(t_sched)
        light = result.zetas[int(np.argmin(th))] / result.fixed_zetas[int(np.argmin(th))]
        print(f"{head}  gain {result.gain:5.3f} (allowed {allow:5.3f}, lightest {light:5.3f}) ratio {result.ratio:5.3f} "
              f"true plant: unstable {unstable}/{checked}, spec missed where the fixed meets it {worse}/{checked} "
              f"(the fixed design misses it at {fixed_misses})")
    if not gains:
        return
    g, a = np.array(gains), np.array(allowed)
    print(f"\ngain over the fixed design (geometric mean over configurations), {g.size} cases: min {g.min():.3f} "
          f"median {np.median(g):.3f} max {g.max():.3f}; geometric mean {np.exp(np.mean(np.log(g))):.3f}")
    wide = a >= 1.5
    if wide.any():
        print(f"cases whose per-pose optima allow >= 1.5x: {int(wide.sum())}, their gain: min {g[wide].min():.3f} "
              f"median {np.median(g[wide]):.3f} (target >= 1.3)")
    else:
        print("no case whose per-pose optima allow >= 1.5x")
    print(f"allowed (per-pose optima over the fixed design): min {a.min():.3f} median {np.median(a):.3f} max {a.max():.3f}")
    print(f"worst ratio to the per-pose optimum: min {min(ratios):.3f} median {statistics.median(ratios):.3f}")
    time_ratio = np.array(sched_s) / np.array(fixed_s)
    print(f"time: fixed search median {statistics.median(fixed_s):.2f} s, scheduled (its fixed design included) median "
          f"{statistics.median(sched_s):.2f} s, ratio median {np.median(time_ratio):.2f} (target <= 3)")
    print(f"cases with a frozen loop unstable on the true plant, or missing the spec where the fixed design meets it: {failures}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

"""Synthesis speed and quality: fjrtune's iteration against the paper's formulation written plainly.

The problem (issue 2, section 7): one joint in 4 configurations x 300 frequencies, 0.1-100 Hz, link
inertia spanning 50x, first resonances from 45 down to 10 Hz, a two-sample loop delay at 1 kHz.
Run: ``python benchmarks/bench_synthesis.py [--repeat 5]``. Prints seconds and zeta of both, the
single-start synthesis (target: median <= 0.2 s) and the multi-start search in worker processes
(target: median wall time <= 0.3 s on 2 cores, issue 22; the pool is started by an untimed first search, and
the timed ones search the same data object again, as the dashboard's slider steps do; the same on a
new copy of the data each time, as a first search, is printed below it), with the CPU time the search took in this process and the workers (the
wall time depends on what else runs on the machine, the CPU time much less: compare both, and
the load average printed with them), and every start's zeta and seconds.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import time

from fjrtune.solver.analysis import analyze
from fjrtune.solver.controller import Structure
from fjrtune.solver.frf import FRFData
from fjrtune.solver.initial import find_initial
from fjrtune.solver._loop_data import LoopData
from fjrtune.solver.multistart import search
from fjrtune.solver.plants import benchmark_family
from fjrtune.solver._reference import synthesize_reference
from fjrtune.solver.specs import Spec
from fjrtune.solver.synthesis import synthesize


def _cpu_s() -> float:
    """CPU seconds so far of this process and of its live children (the search's workers), from
    /proc (Linux); this process alone elsewhere."""
    total = time.process_time()
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    for child in mp.active_children():
        try:
            with open(f"/proc/{child.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
        except (OSError, IndexError, ValueError):
            pass
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=5, help="timed runs of fjrtune's synthesis")
    args = parser.parse_args()

    _, frf = benchmark_family(n_freq=300)
    spec = Spec(gm=2.0, pm_deg=28.955, mt=1.3)  # the paper's margins: sigma = 1, r_m = 0.5
    structure = Structure(qn=2, qd=2)
    initial = find_initial(LoopData.build(frf, structure), spec).controller
    print(f"problem: {len(frf.configs)} configurations x {frf.configs[0].freq_hz.size} frequencies, "
          f"{frf.freq_range_hz[0]:g}-{frf.freq_range_hz[1]:g} Hz; spec g_m={spec.gm}, phi_m={spec.pm_deg} deg, M_t={spec.mt}")

    synthesize(frf, spec, structure)  # imports and first-call set-up, untimed
    times, result = [], None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        result = synthesize(frf, spec, structure)
        times.append(time.perf_counter() - t0)
    assert result is not None
    stable = all(a.stable for a in analyze(result.controller, frf, spec))
    print(f"fjrtune synthesis : {statistics.median(times):.3f} s median of {args.repeat} "
          f"(min {min(times):.3f} s, initial-controller search included), zeta = {result.zeta_rad_s:.5f} rad/s, "
          f"{len(result.history) - 1} iterations, {result.status}, stable on all data: {stable}")

    search(frf, spec, structure)  # starts the worker processes
    wall, cpu, found = [], [], None
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    for _ in range(args.repeat):
        c0, t0 = _cpu_s(), time.perf_counter()
        found = search(frf, spec, structure)
        wall.append(time.perf_counter() - t0)
        cpu.append(_cpu_s() - c0)
    assert found is not None
    print(f"fjrtune multi-start: {statistics.median(wall):.3f} s median wall of {args.repeat} (min {min(wall):.3f} s), "
          f"CPU {statistics.median(cpu):.2f} s median (this process and {len(mp.active_children())} workers), "
          f"{len(found.starts)} starts summing {sum(o.seconds for o in found.starts):.2f} s, load average {load:.1f} before; "
          f"zeta = {found.zeta_rad_s:.5f} rad/s, {found.status.value}")
    # the searches above see the same data object again, as the dashboard's slider steps do: what
    # depends on the data alone (the descents' points, each configuration's extensions, the model
    # baseline's fit) is made by the first; a new data object (a first search, fjrtune synth) makes it again
    fresh_wall, fresh_cpu, same = [], [], 0
    for _ in range(args.repeat):
        copy = FRFData.from_arrays([c.freq_hz.copy() for c in frf.configs], [c.response.copy() for c in frf.configs],
                                   names=list(frf.names), thetas=[c.theta for c in frf.configs], metadata=dict(frf.metadata),
                                   source=frf.source)
        c0, t0 = _cpu_s(), time.perf_counter()
        again = search(copy, spec, structure)
        fresh_wall.append(time.perf_counter() - t0)
        fresh_cpu.append(_cpu_s() - c0)
        same += again.zeta_rad_s == found.zeta_rad_s
    print(f"  the same search on a new copy of the data each time: {statistics.median(fresh_wall):.3f} s median wall "
          f"(min {min(fresh_wall):.3f} s), CPU {statistics.median(fresh_cpu):.2f} s median; zeta the same to the last "
          f"digit in {same} of {args.repeat}")
    print("  starts (zeta rad/s, status, s): " + ", ".join(f"{o.name} {o.zeta_rad_s:.4f} ({o.status.value}, {o.seconds:.2f})" for o in found.starts))
    # what the starts contributed: those within 1e-6 of the best zeta (the winner is among them)
    print("  best reached from: " + ", ".join(o.name for o in found.starts if o.zeta_rad_s >= found.zeta_rad_s * (1 - 1e-6)))

    ref = synthesize_reference(frf, spec, structure, initial)
    print(f"paper formulation : {ref.seconds:.3f} s, zeta = {ref.zeta_rad_s:.5f} rad/s, "
          f"{len(ref.history) - 1} iterations (every frequency, problem rebuilt each iteration), "
          f"stable on all data: {ref.stable}, spec met on all data: {ref.meets_spec}")
    print(f"speed-up {ref.seconds / statistics.median(times):.1f}x; zeta ratio fjrtune/paper = {result.zeta_rad_s / ref.zeta_rad_s:.6f}")
    print("per-iteration zeta (fjrtune):", " ".join(f"{h.zeta_rad_s:.2f}" for h in result.history))
    print("per-iteration zeta (paper)  :", " ".join(f"{h.zeta_rad_s:.2f}" for h in ref.history))


if __name__ == "__main__":
    main()

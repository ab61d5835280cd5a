"""Cost of a design on the largest FRF file the limits accept (solver/limits.py, issue 10 item 4).

Builds files at the limits, writes and reads them as a user's file would be, designs on each (one
subprocess per case, so that its peak memory is its own) and prints wall time and peak resident
memory (``ru_maxrss``; it includes cvxpy's and Clarabel's C allocations, which tracemalloc would
miss). The shapes: every configuration allowed with the points that leave (MAX_CONFIGS x
MAX_TOTAL_POINTS / MAX_CONFIGS: the largest cvxpy subproblem), and the fewest configurations that
reach the total at the per-configuration limit (the most points per configuration). Each is
designed in s (Tustin at 1 kHz) and directly in z.

Run: ``python benchmarks/bench_limits.py``. Before the limits, 200 configurations x 2000 points
took 71 s and 12.7 GB, and 60000 x 5 ended in a traceback after asking for 671 GiB. At the limits,
with the multi-start synthesis (5 s budget; 2 cores, load ~1.8 before; 10-12 descents)::

     configs  points  domain  file MiB  read s  design s  peak RSS MB  (after read)
          32     250       s      0.66    0.03      2.91          345           116
          32     250       z      0.66    0.03      5.06          450           116
           4    2000       s      0.61    0.03      1.24          345           115
           4    2000       z      0.61    0.03      2.44          450           115

(With three step caps per start, 15-18 descents, at load ~2.7: 5.45, 9.21, 5.30 and 6.92 s.)

ru_maxrss is the calling process's; the worker processes (one per core) hold their own copy of the
data. Most of the caller's peak is the initial-controller search,
which screens every candidate on every point (~30 kB per point).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def family_frf(n_configs: int, n_points: int, seed: int = 0):
    """``n_configs`` flexible-joint configurations (link inertia 0.1-5 kg m^2, first resonance
    45 -> 10 Hz, a second mode, 2 ms delay) on ``n_points`` log-spaced lines 0.1-100 Hz, 1 % noise:
    the bundled sample's plant family, spread over more poses."""
    from fjrtune.solver.frf import FRFData
    from fjrtune.solver.plants import FlexibleJoint

    rng = np.random.default_rng(seed)
    freq = np.geomspace(0.1, 100.0, n_points)
    omega = 2 * np.pi * freq
    responses, thetas = [], []
    for j_link, f_n in zip(np.geomspace(0.1, 5.0, n_configs), np.geomspace(45.0, 10.0, n_configs)):
        wn = 2 * np.pi * f_n
        wa = wn * np.sqrt(0.5 / (0.5 + j_link))
        plant = FlexibleJoint(0.5 + j_link, 0.05, ((wa, 0.03, wn, 0.05), (2 * np.pi * 70.0, 0.03, 2 * np.pi * 85.0, 0.04)), 0.002)
        noise = 0.01 * (rng.standard_normal(n_points) + 1j * rng.standard_normal(n_points)) / np.sqrt(2)
        responses.append(plant.evaluate(omega) * (1 + noise))
        thetas.append(0.5 + j_link)
    names = [f"c{k:03d}" for k in range(n_configs)]
    return FRFData.from_arrays([freq] * n_configs, responses, names=names, thetas=thetas, metadata={"joint": "3", "units": "rad/Nm"})


def run_case(n_configs: int, n_points: int, discrete: bool) -> dict:
    """One design, in this process: build, write, read, check the limits, design."""
    from fjrtune.solver.design import DesignOptions, design
    from fjrtune.solver.frf import MAX_FRF_BYTES, FRFData
    from fjrtune.solver.limits import check_design_size

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "largest.csv"
        family_frf(n_configs, n_points).to_csv(path)
        size = path.stat().st_size
        assert size <= MAX_FRF_BYTES, size
        t0 = time.perf_counter()
        frf = FRFData.from_csv(path)
        read_s = time.perf_counter() - t0
    check_design_size(frf)  # accepted
    rss_read_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    d = design(frf, DesignOptions(discrete=discrete))
    design_s = time.perf_counter() - t0
    return {
        "configs": n_configs, "points": n_points, "discrete": discrete, "file_mib": size / 2**20,
        "read_s": read_s, "design_s": design_s, "rss_before_mb": rss_read_mb,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "zeta": d.zeta_rad_s, "iterations": d.iterations, "meets_spec": not (d.violations or d.discrete_violations),
    }


def refused_at_once(n_configs: int, n_points: int) -> tuple[float, str]:
    """Seconds until data one point over a limit is refused, and the message."""
    from fjrtune.solver.design import DesignOptions, design

    frf = family_frf(n_configs, n_points)
    t0 = time.perf_counter()
    try:
        design(frf, DesignOptions())
    except ValueError as exc:
        return time.perf_counter() - t0, str(exc)
    raise AssertionError("over the limits but designed")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", nargs=3, metavar=("CONFIGS", "POINTS", "DISCRETE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:  # the child process
        print(json.dumps(run_case(int(args.case[0]), int(args.case[1]), args.case[2] == "1")))
        return

    from fjrtune.solver.limits import MAX_CONFIGS, MAX_POINTS_PER_CONFIG, MAX_TOTAL_POINTS

    print(f"limits: {MAX_CONFIGS} configurations, {MAX_POINTS_PER_CONFIG} points per configuration, "
          f"{MAX_TOTAL_POINTS} points in all")
    few = -(-MAX_TOTAL_POINTS // MAX_POINTS_PER_CONFIG)
    shapes = [(MAX_CONFIGS, MAX_TOTAL_POINTS // MAX_CONFIGS), (few, MAX_TOTAL_POINTS // few)]
    print(f"{'configs':>8}{'points':>8}{'domain':>8}{'file MiB':>10}{'read s':>8}{'design s':>10}{'peak RSS MB':>13}"
          f"{'(after read)':>14}{'zeta':>9}{'iter':>6}  meets spec")
    for n_configs, n_points in shapes:
        for discrete in (False, True):
            proc = subprocess.run([sys.executable, __file__, "--case", str(n_configs), str(n_points), "1" if discrete else "0"],
                                  capture_output=True, text=True, timeout=600)
            if proc.returncode != 0:
                print(f"{n_configs:>8}{n_points:>8}  failed: {proc.stderr.strip().splitlines()[-1]}")
                continue
            r = json.loads(proc.stdout)
            print(f"{r['configs']:>8}{r['points']:>8}{'z' if discrete else 's':>8}{r['file_mib']:>10.2f}{r['read_s']:>8.2f}"
                  f"{r['design_s']:>10.2f}{r['peak_rss_mb']:>13.0f}{r['rss_before_mb']:>14.0f}{r['zeta']:>9.3g}"
                  f"{r['iterations']:>6}  {'yes' if r['meets_spec'] else 'NO'}")
    seconds, message = refused_at_once(MAX_CONFIGS + 1, 5)
    print(f"one configuration over the limit: refused in {1e3 * seconds:.1f} ms: {message}")


if __name__ == "__main__":
    main()

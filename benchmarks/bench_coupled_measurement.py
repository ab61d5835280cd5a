"""Coupled FRF measurement benchmark: all 7 joints x 8 configurations, wall time and accuracy.

Run ``python benchmarks/bench_coupled_measurement.py [--configs 8] [--workers 2] [--identity-pose 1]``.
Prints the wall time of :func:`fjrtune.robot.coupled_measurement.measure_coupled` (target, issue
9: <= 180 s on 2 cores), and the estimate's error against the linearized model
(:func:`~fjrtune.robot.model_errors.model_errors`) per band: the diagonal's relative error,
the coupling error (each element's error over sqrt(|G_ii G_jj|)) and the error in units of the
estimate's own standard deviation. With ``--identity-pose P`` it then measures every joint alone
at pose P (:func:`fjrtune.robot.measurement.measure_joint`, the bundled files' protocol) and
compares it with the effective plant from closing the holding loops on the measured G and H
(not part of the timed figure). Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import resource
import time

import numpy as np

from fjrtune.robot.coupled_measurement import measure_coupled
from fjrtune.robot.matrix_model import closed_loop_plant, model_frf_matrix
from fjrtune.robot.measurement import measure_joint, measurement_drives
from fjrtune.robot.model import build_arm
from fjrtune.robot.model_errors import model_errors
from fjrtune.robot.params import N_JOINTS, load_params

BANDS_HZ = ((0.1, 1.0), (1.0, 10.0), (10.0, 50.0), (50.0, 100.0))


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _row(label: str, values: list[np.ndarray], freq: np.ndarray) -> str:
    cells = []
    for lo, hi in BANDS_HZ:
        sel = (freq >= lo - 1e-9) & (freq <= hi + 1e-9)
        x = np.concatenate([v[sel].ravel() for v in values])
        cells.append(f"{100 * np.median(x):6.2f} / {100 * np.percentile(x, 95):6.2f}")
    return f"{label:<26}" + "  ".join(cells)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", type=int, default=8)
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--identity-pose", type=int, default=1, metavar="P",
                        help="pose (1-based) of the single-joint identity check; 0 skips it")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    t0, c0, k0 = time.perf_counter(), time.process_time(), _children_cpu_s()
    m = measure_coupled(n_configs=args.configs, seed=args.seed, workers=args.workers)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0 + _children_cpu_s() - k0
    print(f"coupled measurement: 7 joints x {len(m.frf.configs)} configurations, {m.simulated_s:.0f} s simulated in "
          f"{wall:.1f} s wall ({m.simulated_s / wall:.1f}x real time), {cpu:.1f} s CPU in all processes "
          f"(= {cpu / min(2, os.cpu_count() or 1):.1f} s wall on 2 idle cores); target <= 180 s")
    print(f"load average {os.getloadavg()[0]:.2f} after the measurement")

    p = load_params()
    errors = model_errors(m, p)
    freq = errors[0].freq_hz
    off = ~np.eye(7, dtype=bool)
    head = "  ".join(f"{f'{lo:g}-{hi:g} Hz':>15}" for lo, hi in BANDS_HZ)
    print("\nerror against the linearized model, median / 95th percentile over lines, joints and configurations [%]")
    print(f"{'':<26}{head}")
    print(_row("diagonal |dG_jj|/|G_jj|", [e.diagonal for e in errors], freq))
    print(_row("coupling |dG_ij|/sqrt(..)", [e.coupling[:, off] for e in errors], freq))
    z = [e.z for e in errors]
    print(f"{'error / std (x100)':<26}" + "  ".join(
        f"{100 * np.median(np.concatenate([v[(freq >= lo - 1e-9) & (freq <= hi + 1e-9)].ravel() for v in z])):6.0f} / "
        f"{100 * np.percentile(np.concatenate([v[(freq >= lo - 1e-9) & (freq <= hi + 1e-9)].ravel() for v in z]), 95):6.0f}"
        for lo, hi in BANDS_HZ))
    rel_std = [np.abs(np.diagonal(s, axis1=1, axis2=2)) / np.abs(np.diagonal(c.response, axis1=1, axis2=2))
               for s, c in zip(m.std, m.frf.configs)]
    print(_row("diagonal std / |G_jj|", rel_std, freq))
    print("per joint, median diagonal error [%]: " + " ".join(
        f"{j + 1}: {100 * np.median(np.concatenate([e.diagonal[:, j] for e in errors])):.2f}" for j in range(7)))

    if args.identity_pose:
        i = args.identity_pose - 1
        arm = build_arm(p)
        q0 = m.poses[i]
        c, h = m.frf.configs[i], m.motor.configs[i]
        t1 = time.perf_counter()
        print(f"\nholding-loop identity at pose p{i + 1}: closing the other joints' 5 Hz holding loops on the measured "
              "G and H vs measure_joint at that pose, |g_eff/g_single - 1| median / max [%]")
        print("  and each against the same loops closed on the linearized model's G and H (friction linearized at "
              "that experiment's motor velocities): median [%]")
        for joint in range(1, N_JOINTS + 1):
            sm = measure_joint(joint, poses=q0[None], seed=args.seed)
            single = sm.estimates[0]
            f = single.freq_hz
            bank = measurement_drives(arm, p, q0, joint)
            eff = closed_loop_plant(c.response, h.response, bank, f, joint)
            rel = np.abs(eff / single.response - 1)
            mid = (f >= 1.0) & (f <= 50.0)

            def model(velocity: np.ndarray) -> np.ndarray:
                g = model_frf_matrix(arm, p, q0, f, motor_velocity_rms_rad_s=velocity)
                return closed_loop_plant(g[:, :7], g[:, 7:], bank, f, joint)

            own_model, mat_model = model(sm.motor_velocity_rms_rad_s[0]), model(m.motor_velocity_rms_rad_s[i])
            own = np.median(np.abs(single.response / own_model - 1))
            mat = np.median(np.abs(eff / mat_model - 1))
            bla = np.median(np.abs(mat_model / own_model - 1))
            print(f"  joint {joint}: all lines {100 * np.median(rel):5.2f} / {100 * rel.max():6.1f};  1-50 Hz "
                  f"{100 * np.median(rel[mid]):5.2f} / {100 * rel[mid].max():6.1f};  single vs model {100 * own:5.2f}, "
                  f"matrix vs model {100 * mat:5.2f}, the two models (friction linearized at each experiment's motion) "
                  f"{100 * bla:5.2f}; single-joint std median {100 * np.median(single.rel_std):.2f}")
        print(f"  ({time.perf_counter() - t1:.1f} s for the 7 single-joint measurements)")


if __name__ == "__main__":
    main()

"""Robot benchmarks: drumming real-time factor and one joint's FRF measurement time.

Run ``python benchmarks/bench_robot.py [--repeat 3]``. Prints figures; asserts nothing.
Targets (issue 3): 8 s of drumming (7 flexible joints, contacts) >= 15x real time; one joint's
measurement at 8 configurations <= 60 s.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from fjrtune.robot.drives import pd_controller, pd_gains
from fjrtune.robot.drumming import plan_drumming, run_drumming
from fjrtune.robot.drums import load_drums
from fjrtune.robot.measurement import measure_joint
from fjrtune.robot.model import build_arm
from fjrtune.robot.params import load_params


def pd_set(p):
    j = np.array([1.5, 2.5, 1.3, 1.0, 0.05, 0.07, 0.007]) + p.motor_inertia_kgm2
    return {k + 1: pd_controller(*pd_gains(j[k], 1.5), 0.001, filter_hz=20.0) for k in range(7)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--joint", type=int, default=3)
    parser.add_argument("--skip-measure", action="store_true")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    p = load_params()
    arm = build_arm(p)
    plan = plan_drumming(arm, load_drums(), 1.0)
    ctrl = pd_set(p)
    rtfs, contact = [], 0
    for _ in range(args.repeat):
        r = run_drumming(ctrl, plan=plan, params=p)
        rtfs.append(r.realtime_factor)
        contact = r.sim.contact_samples
    print(f"drumming: {plan.duration_s:.1f} s simulated (slow transitions, 1.5 Hz link PD + feedforward), "
          f"{contact} samples in contact mode; real-time factor best {max(rtfs):.1f}x, median {np.median(rtfs):.1f}x "
          f"(wall {plan.duration_s / max(rtfs):.3f} s best)")
    if not args.skip_measure:
        t0 = time.perf_counter()
        m = measure_joint(args.joint, n_configs=8, seed=args.joint)
        wall = time.perf_counter() - t0
        print(f"measurement: joint {args.joint}, 8 configurations, {m.simulated_s:.0f} s simulated in {wall:.1f} s wall "
              f"({m.simulated_s / wall:.1f}x real time)")
    print(f"load average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()

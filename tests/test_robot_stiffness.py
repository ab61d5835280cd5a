"""The arm's default stiffness bound: what the strikes ask (robot.controllers), as far as the margins
allow (docs/method.md, "The drumming task's stiffness")."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from fjrtune.app.cli import bundled_path
from fjrtune.robot import controllers
from fjrtune.robot.coupled_design import DESIGN_BAND_MIN_HZ
from fjrtune.solver.design import STIFFNESS_MARGIN, design
from fjrtune.solver.frf import FRFData
from fjrtune.solver.synthesis import synthesize


def design_band(joint: int) -> FRFData:
    frf = FRFData.from_csv(bundled_path(f"frf/joint{joint}.csv"))
    keep = [c.freq_hz >= DESIGN_BAND_MIN_HZ for c in frf.configs]
    return FRFData.from_arrays([c.freq_hz[k] for c, k in zip(frf.configs, keep)], [c.response[k] for c, k in zip(frf.configs, keep)],
                               names=frf.names, thetas=[c.theta for c in frf.configs])


def test_the_strikes_stiffness_known_answer():
    # K = I / (e T): joint 2's impulse 3.28 N m s over 10 mrad x 0.5 s = 656 Nm/rad (closed form)
    assert controllers.strike_stiffness_nm_per_rad(2) == pytest.approx(656.0)
    assert controllers.strike_stiffness_nm_per_rad(1) == 0.0 and controllers.strike_stiffness_nm_per_rad(7) == 0.0
    # where the synthesis reaches what the strikes ask, the default asks exactly that
    assert controllers.robot_spec(3).stiffness == pytest.approx(56.0)
    assert controllers.robot_spec(2).stiffness == 192.0


@pytest.mark.parametrize("joint", [2, 4, 6])
def test_the_default_asks_what_the_synthesis_reaches_where_the_strikes_ask_more(joint):
    frf = design_band(joint)
    options = controllers.robot_options("fjrtune")[joint]
    # the default's K is met on the joint's own data, by the drive's controller too
    d = design(frf, options)
    assert not d.violations and not d.discrete_violations
    assert min(a.min_stiffness for a in d.discrete_analysis) >= options.spec.stiffness * (1 - 1e-6)
    # what the strikes ask is not: the continuation on K stops at the reach recorded
    task = replace(options.spec, stiffness=controllers.strike_stiffness_nm_per_rad(joint) * STIFFNESS_MARGIN)
    r = synthesize(frf, task, options.structure, max_pole_rad_s=0.5 * np.pi / options.ts_s)
    assert not r.feasible
    reached = float(re.search(r"reached ([0-9.]+) of K", r.diagnosis).group(1)) / STIFFNESS_MARGIN
    assert reached == pytest.approx(controllers.REACHED_STIFFNESS_NM_PER_RAD[joint - 1], rel=0.1)

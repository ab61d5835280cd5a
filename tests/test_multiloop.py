"""Multi-loop design on matrix data of any size (solver/multiloop.py), away from the arm.

The plant: two flexible joints on a coupled link inertia M (off-diagonal terms), motor inertias
behind torsion springs, torques -> link angles,
    M q'' + B_q q' + K (q - th) = 0,    J_m th'' + B_m th' + K (th - q) = tau,
at two configurations (two inertia matrices), its FRF matrix computed from the model. The
references are the closed form of a 2 x 2 effective plant and the generalized Nyquist check.
"""

from __future__ import annotations

import numpy as np
import pytest

from fjrtune.solver.design import DesignOptions
from fjrtune.solver.frf_matrix import FRFMatrixData
from fjrtune.solver.multiloop import check_controllers, design_coupled, effective_frf, loop_responses
from fjrtune.solver.specs import Spec

FREQ_HZ = np.logspace(-1, 2, 600)  # dense enough at the resonances for the winding count
LABELS = ("shoulder", "elbow")


def two_joint_matrix(labels=LABELS) -> FRFMatrixData:
    """The plant of the module docstring at two configurations, each with its (invented) pose."""
    k = np.diag([2000.0, 800.0])          # Nm/rad
    jm = np.diag([0.05, 0.02])            # kg m^2, reflected motor inertias
    bm, bq = np.diag([0.5, 0.2]), np.diag([0.1, 0.05])
    s = 2j * np.pi * FREQ_HZ[:, None, None]
    responses = []
    for m in (np.array([[1.0, 0.3], [0.3, 0.4]]), np.array([[2.5, 0.8], [0.8, 0.6]])):
        # q = (M s^2 + B_q s + K)^-1 K th, th = (J_m s^2 + B_m s + K)^-1 (tau + K q)
        link = m * s**2 + bq * s + k
        motor = jm * s**2 + bm * s + k
        g = np.linalg.solve(link, np.broadcast_to(k, link.shape))
        responses.append(np.linalg.solve(motor - k @ g, np.broadcast_to(np.eye(2), link.shape)))
        responses[-1] = g @ responses[-1]
    poses = [np.full(7, 0.1), np.full(7, -0.2)]
    return FRFMatrixData.from_arrays(FREQ_HZ, responses, names=["light", "heavy"], labels=labels, poses=poses,
                                     source="two.csv")


def options() -> DesignOptions:
    return DesignOptions(spec=Spec(gm=2.0, pm_deg=30.0, mt=1.3), method="heuristic", multistart=False)


def test_effective_frf_is_the_closed_form_of_the_two_by_two_plant():
    matrix = two_joint_matrix()
    c2 = 40.0 * (1 + 2j * np.pi * FREQ_HZ / 3.0)      # a PD on the elbow, the shoulder's loop left open
    c = [np.stack([np.full(FREQ_HZ.size, 99.0 + 0j), c2], axis=1) for _ in matrix.configs]
    frf = effective_frf(matrix, 1, c, f_min_hz=0.5, ts_s=0.001, with_poses=True)
    band = FREQ_HZ >= 0.5
    for cfg, eff in zip(matrix.configs, frf.configs):
        g = cfg.response
        # g_1 = G_11 - G_12 c_2 G_21 / (1 + G_22 c_2); the shoulder's own column (99) plays no part
        ref = g[:, 0, 0] - g[:, 0, 1] * c2 * g[:, 1, 0] / (1 + g[:, 1, 1] * c2)
        np.testing.assert_allclose(eff.response, ref[band], rtol=1e-10)
        np.testing.assert_array_equal(eff.freq_hz, FREQ_HZ[band])
        assert eff.theta > 0
    assert frf.joint == "shoulder" and frf.metadata["ts_s"] == "0.001"
    assert frf.source == "joint shoulder effective plant (two.csv)"
    assert frf.metadata["pose.heavy"] == " ".join(["-0.2"] * 7)
    assert "pose.light" not in effective_frf(matrix, 1, c, 0.5).metadata  # poses only when asked


def test_loop_responses_leave_a_joint_without_controller_open():
    matrix = two_joint_matrix()
    c = loop_responses(matrix, {})
    assert [x.shape for x in c] == [(FREQ_HZ.size, 2)] * 2 and not np.any(c[0])


def test_design_coupled_closes_two_loops_stable_together():
    matrix = two_joint_matrix()
    arm = design_coupled(matrix, options(), f_min_hz=0.5)
    assert sorted(arm.designs) == [1, 2] and sorted(arm.controllers) == [1, 2]
    assert arm.converged, arm.notes
    assert arm.check.labels == list(LABELS) and arm.source == "two.csv"
    # the result's own check is the check of its controllers on the data, and stable
    again = check_controllers(matrix, arm.controllers, [options().spec] * 2)
    assert again.stable and arm.check.stable
    assert [c.stability.unstable_poles for c in again.configs] == [0, 0]
    for j, d in arm.designs.items():
        assert d.frf.joint == LABELS[j - 1] and not d.discrete_violations
        assert min(c.freq_hz[0] for c in d.frf.configs) >= 0.5


def test_design_coupled_keeps_a_fixed_joint_and_names_what_is_missing():
    matrix = two_joint_matrix()
    first = design_coupled(matrix, options())
    one = design_coupled(matrix, options(), joints=[2], fixed={1: first.controllers[1]})
    assert one.controllers[1] is first.controllers[1] and sorted(one.designs) == [2]
    with pytest.raises(ValueError, match=r"joints \[1\] are neither designed nor given a controller"):
        design_coupled(matrix, options(), joints=[2])
    with pytest.raises(ValueError, match="one method for all joints"):
        design_coupled(matrix, {1: options(), 2: DesignOptions(method="model")})


def test_check_controllers_freezes_a_scheduled_joint_at_each_configurations_theta():
    """A scheduled shoulder is checked at each configuration with the controller frozen at that
    configuration's theta (the data's theta column, or the thetas given), clamped to its verified
    range; the reference is the check of the fixed controllers frozen by hand, one configuration
    at a time."""
    from dataclasses import replace

    from fjrtune.solver.scheduled import ScheduledController

    matrix = two_joint_matrix()
    arm = design_coupled(matrix, options(), f_min_hz=0.5)
    c1 = arm.controllers[1]
    # the gain x (1 + 0.3 x), x = (theta - 1.75) / 0.75 over theta in [1.0, 2.5] (the two M11)
    sched = ScheduledController((c1.num, 0.3 * c1.num), (c1.den, 0 * c1.den), 1.75, 0.75, (1.0, 2.5), c1.ts_s)
    with_theta = FRFMatrixData(tuple(replace(cfg, theta=np.array([m11, 0.5])) for cfg, m11 in zip(matrix.configs, (1.0, 2.5))),
                               matrix.labels, matrix.metadata, matrix.source)
    controllers = {1: sched, 2: arm.controllers[2]}
    spec = [options().spec] * 2
    for data, thetas, frozen_at in ((with_theta, None, (1.0, 2.5)),                                     # the theta columns
                                    (matrix, np.array([[1.2, 0.5], [9.0, 0.5]]), (1.2, 2.5))):         # given; 9 clamped to 2.5
        check = check_controllers(data, controllers, spec, thetas=thetas)
        assert check.labels == list(LABELS) and check.source == "two.csv"
        for cfg, got, th in zip(matrix.configs, check.configs, frozen_at):
            one = FRFMatrixData((cfg,), matrix.labels, matrix.metadata, matrix.source)
            ref = check_controllers(one, {1: sched.at(th), 2: arm.controllers[2]}, spec).configs[0]
            assert got.summary(check.labels) == ref.summary(check.labels)
    # the frozen controller is the gain scaled by (1 + 0.3 x)
    np.testing.assert_allclose(sched.at(1.2).num, c1.num * (1 + 0.3 * (1.2 - 1.75) / 0.75) / c1.den[0], rtol=1e-12)
    # different thetas give different checks (the schedule is frozen, not taken at its center)
    light = check_controllers(matrix, controllers, spec, thetas=np.array([[1.0, 0.5], [1.0, 0.5]])).configs[1]
    assert light.summary(check.labels) != check.configs[1].summary(check.labels)
    with pytest.raises(ValueError, match="have no theta: a scheduled joint cannot be frozen there"):
        check_controllers(matrix, controllers)
    with pytest.raises(ValueError, match=r"thetas of shape \(2, 3\)"):
        check_controllers(matrix, controllers, thetas=np.ones((2, 3)))


def test_loop_responses_freeze_a_scheduled_joint_at_each_configurations_theta():
    """A scheduled shoulder's response at each configuration is the response of its schedule frozen
    by hand at that configuration's theta (clamped to its verified range), bit for bit; a set of
    fixed controllers gives what it always did (each controller evaluated on each configuration's
    lines, the reference written out here)."""
    from dataclasses import replace

    from fjrtune.solver.controller import Controller
    from fjrtune.solver.scheduled import ScheduledController

    matrix = two_joint_matrix()
    c1 = Controller(np.array([2.0, 40.0]), np.array([1.0, 50.0]))      # a lead on the shoulder
    c2 = Controller(np.array([0.5, 20.0, 10.0]), np.array([1.0, 30.0, 0.0]))  # a PID-like elbow
    fixed = loop_responses(matrix, {1: c1, 2: c2})
    for cfg, got in zip(matrix.configs, fixed):
        w = 2 * np.pi * cfg.freq_hz
        np.testing.assert_array_equal(got, np.stack([c1.evaluate(w), c2.evaluate(w)], axis=1))
    # the gain x (1 + 0.3 x), x = (theta - 1.75) / 0.75, verified over theta in [1.0, 2.0] only
    sched = ScheduledController((c1.num, 0.3 * c1.num), (c1.den, 0 * c1.den), 1.75, 0.75, (1.0, 2.0))
    with_theta = FRFMatrixData(tuple(replace(cfg, theta=np.array([m11, 0.5])) for cfg, m11 in zip(matrix.configs, (1.0, 2.5))),
                               matrix.labels, matrix.metadata, matrix.source)
    for data, thetas, frozen_at in ((with_theta, None, (1.0, 2.0)),                                # 2.5 clamped to 2.0
                                    (matrix, np.array([[1.2, 0.5], [0.2, 0.5]]), (1.2, 1.0))):     # given; 0.2 clamped
        got = loop_responses(data, {1: sched, 2: c2}, thetas)
        for p, th in enumerate(frozen_at):
            np.testing.assert_array_equal(got[p], loop_responses(matrix, {1: sched.at(th), 2: c2})[p])
    # frozen, not taken at the center: the two configurations' shoulder gains differ by the schedule
    got = loop_responses(with_theta, {1: sched, 2: c2})
    np.testing.assert_allclose(got[1][:, 0] / got[0][:, 0], (1 + 0.3 * 0.25 / 0.75) / (1 - 0.3 * 0.75 / 0.75), rtol=1e-12)
    np.testing.assert_array_equal(got[0][:, 1], fixed[0][:, 1])  # the elbow's fixed response as before
    with pytest.raises(ValueError, match="have no theta: a scheduled joint cannot be frozen there"):
        loop_responses(matrix, {1: sched})
    with pytest.raises(ValueError, match=r"thetas of shape \(2, 3\)"):
        loop_responses(matrix, {1: sched}, np.ones((2, 3)))

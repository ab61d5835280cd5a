"""Step responses from FRF data against python-control's step_response of the model they were sampled from.

The plant is a two-mass flexible joint (a rigid body and one resonance, solver.plants.FlexibleJoint),
closed by a lead (PD with roll-off) or a PID-like controller; its FRF is sampled at 400 lines from
0.2 to 500 Hz, as a measurement would give it. The true responses are python-control's
``step_response`` of T = G C / (1 + G C) and G S = G / (1 + G C) built from the same model.
"""

import numpy as np
import pytest

control = pytest.importorskip("control")

from fjrtune.solver.controller import Controller  # noqa: E402
from fjrtune.solver.frf import FRFConfig, FRFData  # noqa: E402
from fjrtune.solver.interop import to_control  # noqa: E402
from fjrtune.solver.plants import FlexibleJoint  # noqa: E402
from fjrtune.solver.time_response import default_duration_s, step_response, step_responses  # noqa: E402

J_KGM2 = 0.1
PLANT = FlexibleJoint(J_KGM2, 0.02, ((2 * np.pi * 20.0, 0.05, 2 * np.pi * 30.0, 0.05),))
FREQ_HZ = np.logspace(np.log10(0.2), np.log10(500.0), 400)
CROSSOVER_RAD_S = 2 * np.pi * 5.0


def lead(ratio: float = 10.0) -> Controller:
    """A lead centred on a 5 Hz crossover of the rigid body: |L(j w_c)| = 1, about 55 deg of phase."""
    td, tf = np.sqrt(ratio) / CROSSOVER_RAD_S, 1.0 / (np.sqrt(ratio) * CROSSOVER_RAD_S)
    kp = J_KGM2 * CROSSOVER_RAD_S**2 / np.sqrt(ratio)
    return Controller(kp * np.array([td, 1.0]), np.array([tf, 1.0]))


def lead_with_integrator() -> Controller:
    """The lead times (s + w_c / 5) / s: integral action a decade and more below the crossover."""
    c = lead()
    wi = CROSSOVER_RAD_S / 5.0
    return Controller(np.polymul(c.num, [1.0, wi]), np.polymul(c.den, [1.0, 0.0]))


def config_of(plant: FlexibleJoint) -> FRFConfig:
    return FRFConfig("p1", FREQ_HZ, plant.evaluate(2 * np.pi * FREQ_HZ), theta=J_KGM2)


def true_steps(controller: Controller, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """python-control's reference step (T) and torque-disturbance step (G S) of the model."""
    g, c = PLANT.tf(), to_control(controller)
    t_cl = control.feedback(g * c, 1)
    gs = control.feedback(g, c)
    assert np.all(np.real(control.poles(t_cl)) < 0)  # a stable loop: its step response exists
    return control.step_response(t_cl, T=t_s).outputs, control.step_response(gs, T=t_s).outputs


@pytest.mark.parametrize("controller", [lead(), lead_with_integrator()], ids=["lead", "lead+integrator"])
def test_steps_from_data_match_the_models_step_response(controller):
    duration = default_duration_s(5.0)  # 1 s: five crossover periods
    got = step_response(controller, config_of(PLANT), duration)
    assert got.t_s[0] == 0.0 and got.t_s[-1] == pytest.approx(duration, abs=1e-3)
    np.testing.assert_allclose(np.diff(got.t_s), 1.0 / 1000.0, rtol=1e-6)  # 1 / (2 * 500 Hz)
    ref, dist = true_steps(controller, got.t_s)
    # Tolerance: 0.5 % of the response's peak. What the FRF method loses against the model: the
    # taper over the top fifth of the band (|T| there is ~1e-3), the interpolation between 400
    # log-spaced lines (2 % apart: the 30 Hz resonance, 5 % damped, spans several) and the
    # trapezoid integration of the 1 ms impulse response. Measured: 0.05 % (reference) and
    # 0.01 % (disturbance) for both controllers; the tolerance leaves a factor of ten.
    np.testing.assert_allclose(got.reference_rad_per_rad, ref, atol=0.005 * np.max(np.abs(ref)))
    np.testing.assert_allclose(got.disturbance_rad_per_nm, dist, atol=0.005 * np.max(np.abs(dist)))


def test_final_values_are_the_loops_static_gains():
    # Closed forms for the integrating plant (two integrators, J s^2 + B s): T(0) = 1 in both cases;
    # G S(0) = 1 / C(0) = 1 / kp for the lead, 0 with integral action in C.
    duration = 4.0
    lead_steps = step_response(lead(), config_of(PLANT), duration)
    pid_steps = step_response(lead_with_integrator(), config_of(PLANT), duration)
    kp = lead().num[-1] / lead().den[-1]
    np.testing.assert_allclose(lead_steps.reference_rad_per_rad[-1], 1.0, atol=5e-3)
    np.testing.assert_allclose(lead_steps.disturbance_rad_per_nm[-1], 1.0 / kp, rtol=1e-2)
    np.testing.assert_allclose(pid_steps.reference_rad_per_rad[-1], 1.0, atol=5e-3)
    np.testing.assert_allclose(pid_steps.disturbance_rad_per_nm[-1], 0.0, atol=0.01 / kp)


def test_every_configuration_on_the_slowest_crossovers_duration():
    heavy = FlexibleJoint(4 * J_KGM2, 0.02, PLANT.modes)
    frf = FRFData((config_of(PLANT), FRFConfig("p2", FREQ_HZ, heavy.evaluate(2 * np.pi * FREQ_HZ), theta=4 * J_KGM2)))
    steps = step_responses(lead(), frf, crossovers_hz=[5.0, 2.5, None])
    assert [s.name for s in steps] == ["p1", "p2"]
    assert all(s.t_s[-1] == pytest.approx(default_duration_s(2.5), abs=1e-3) for s in steps)


def test_bad_durations_are_refused_with_the_reason():
    config = config_of(PLANT)
    with pytest.raises(ValueError, match="duration -1.0 s must be a positive number"):
        step_response(lead(), config, -1.0)
    with pytest.raises(ValueError, match="configuration 'p1'.*shorten the duration"):
        step_response(lead(), config, 1e5)
    with pytest.raises(ValueError, match="none crosses"):
        step_responses(lead(), FRFData((config,)), crossovers_hz=[None])
    with pytest.raises(ValueError, match="crossover 0.0 Hz"):
        default_duration_s(0.0)

"""Saved tuning files (fjrtune.tuning/1) and gains files loaded back into a tab: round trips, refusals."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from fjrtune.app import export, tuning_file
from fjrtune.app.design_service import DesignRequest, run_design
from fjrtune.app.settings import TuneSettings
from fjrtune.solver.gains import read_gains_bytes
from fjrtune.solver.plants import benchmark_family


@pytest.fixture(scope="module")
def outcome():
    """A design of the benchmark family as the dashboard makes one (the heuristic: fast)."""
    _, frf = benchmark_family(n_freq=60)
    frf = frf.with_source("measured_j3.csv")
    settings = TuneSettings(gm=2.2, pm_deg=35.0, order=2, method="heuristic")
    return run_design(DesignRequest(3, frf, settings))


def saved(outcome, config: str = "") -> bytes:
    req = outcome.request
    return tuning_file.tuning_json(req.joint, config or req.frf.names[1], req.settings, req.frf, export.outcome_gains(outcome))


def test_save_then_load_gives_the_same_data_settings_and_design(outcome):
    content = saved(outcome)
    back = tuning_file.read_tuning(content, "tuning_joint3.json")
    req = outcome.request
    assert (back.joint, back.config, back.settings) == (3, req.frf.names[1], req.settings)
    assert back.frf.source == "measured_j3.csv" and back.frf.names == req.frf.names
    for a, b in zip(back.frf.configs, req.frf.configs):  # the FRF CSV's shortest round-trip floats: exact
        np.testing.assert_array_equal(a.freq_hz, b.freq_hz)
        np.testing.assert_array_equal(a.response, b.response)
    assert back.gains.to_dict() == export.outcome_gains(outcome).to_dict()
    # saved again, the same bytes
    assert tuning_file.tuning_json(back.joint, back.config, back.settings, back.frf, back.gains) == content


def test_the_loaded_design_is_the_saved_one_not_a_redesign(outcome):
    back = tuning_file.read_tuning(saved(outcome), "t.json")
    design = tuning_file.loaded_design(back.gains, back.frf, back.settings, None, "loaded from t.json")
    saved_design = outcome.design
    np.testing.assert_array_equal(design.discrete.num, saved_design.discrete.num)
    np.testing.assert_array_equal(design.controller.den, saved_design.controller.den)
    # the same controllers analysed on the same data: the figures the page shows agree
    np.testing.assert_allclose(design.zeta_rad_s, saved_design.zeta_rad_s, rtol=1e-12)
    for a, b in zip(design.discrete_analysis, saved_design.discrete_analysis):
        np.testing.assert_allclose(a.phase_margin_deg, b.phase_margin_deg, rtol=1e-12)
    assert design.discrete_gain_factor == saved_design.discrete_gain_factor


def test_an_exported_gains_file_gives_its_spec_and_controller_on_the_joint(outcome):
    content = export.gains_json(export.outcome_gains(outcome))
    [(joint, gains)] = read_gains_bytes(content, "gains_joint3.json").items()
    assert joint == 3
    current = TuneSettings(closed=False, compare=True)  # the tab's own choices stay
    settings = tuning_file.gains_settings(gains, current, "gains file 'gains_joint3.json'")
    assert settings.spec() == outcome.request.settings.spec()
    assert (settings.order, settings.method, settings.compare) == (2, "heuristic", True)
    design = tuning_file.loaded_design(gains, outcome.request.frf, settings, None, "loaded")
    np.testing.assert_allclose(design.zeta_rad_s, outcome.design.zeta_rad_s, rtol=1e-12)


def test_a_gains_file_without_a_spec_is_refused(outcome):
    gains = dataclasses.replace(export.outcome_gains(outcome), spec={})
    with pytest.raises(ValueError, match="gains file 'g.json': no 'spec' block"):
        tuning_file.gains_settings(gains, TuneSettings(), "gains file 'g.json'")


def test_a_drive_controller_at_another_sample_time_is_refused(outcome):
    gains = export.outcome_gains(outcome)
    slow = dataclasses.replace(gains, discrete=gains.controller.discretize(0.002))
    with pytest.raises(ValueError, match="sample time of 0.002 s; the dashboard's drives run at 0.001 s"):
        tuning_file.loaded_design(slow, outcome.request.frf, outcome.request.settings, None, "x")


def edited(outcome, change) -> bytes:
    doc = json.loads(saved(outcome))
    change(doc)
    return json.dumps(doc).encode()


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(format="fjrtune.gains/1"), r"'t.json' is a gains file \(fjrtune.gains/1\), not a tuning file"),
    (lambda d: d.update(format="something/2"), r"not a fjrtune tuning file \('format' is \"something/2\""),
    (lambda d: d.update(extra=1), r"unknown key\(s\) \"extra\""),
    (lambda d: d.update(joint="three"), r"'joint' is \"three\", expected a joint number"),
    (lambda d: d["settings"].update(gm=0.5), r"settings: "),
    (lambda d: d["settings"].update(order="2"), r"settings.order is \"2\", of the wrong type"),
    (lambda d: d["settings"].pop("method"), r"settings missing method"),
    (lambda d: d["frf"].update(csv="config,freq_hz,re,im\na,1.0,1,0\na,-2.0,1,0\n"), r"embedded FRF: .*line 3"),
    (lambda d: d.pop("frf"), r"missing 'frf' object"),
    (lambda d: d["gains"]["frf"].update(sha256="0" * 64), r"design is of other data than the FRF it embeds"),
    (lambda d: d["gains"]["discrete"].update(num=[]), r"t.json', gains: discrete.num must be a non-empty list"),
])
def test_a_bad_tuning_file_is_refused_with_file_and_problem(outcome, change, message):
    with pytest.raises(ValueError, match=message) as info:
        tuning_file.read_tuning(edited(outcome, change), "t.json")
    assert "tuning file 't.json'" in str(info.value) or "'t.json'" in str(info.value)


def test_no_json_and_foreign_json_are_told_apart_from_csv():
    assert tuning_file.is_json(b"\xef\xbb\xbf \n {\"format\": 1}")
    assert not tuning_file.is_json(b"# joint: 3\nconfig,freq_hz,re,im\n")
    with pytest.raises(ValueError, match=r"'t.json', line 1: invalid JSON"):
        tuning_file.read_tuning(b"{nope", "t.json")
    with pytest.raises(ValueError, match=r"'x.json' is JSON but neither a saved tuning file .* its 'format' is null"):
        tuning_file.json_kind(b'{"a": 1}', "x.json")
    assert tuning_file.json_kind(b'{"format": "fjrtune.gains-set/1"}', "s.json") == "gains"


def test_the_schedule_is_saved_and_loaded_and_an_older_file_without_it_loads_as_off(outcome):
    req = outcome.request
    scheduled = dataclasses.replace(req.settings, method="fjrtune", schedule="quadratic")
    content = tuning_file.tuning_json(req.joint, req.frf.names[0], scheduled, req.frf, export.outcome_gains(outcome))
    assert json.loads(content)["settings"]["schedule"] == "quadratic"
    assert tuning_file.read_tuning(content, "t.json").settings == scheduled
    # a file saved before the schedule control existed has no "schedule": off
    older = edited(outcome, lambda d: d["settings"].pop("schedule"))
    assert tuning_file.read_tuning(older, "t.json").settings.schedule == "off"


@pytest.mark.parametrize("value, message", [
    (1, r"settings.schedule is 1, of the wrong type"),
    ("cubic", r"settings: schedule 'cubic' must be one of off, affine, quadratic"),
])
def test_a_bad_schedule_in_a_tuning_file_is_refused(outcome, value, message):
    with pytest.raises(ValueError, match=message):
        tuning_file.read_tuning(edited(outcome, lambda d: d["settings"].update(schedule=value)), "t.json")

"""Time-domain logs: estimation round trip and clear errors for bad logs (CLI exit code 2)."""

import numpy as np
import pytest
import scipy.signal

from fjrtune.app import robot_commands
from fjrtune.robot.estimate import estimate_log, parse_log
from fjrtune.robot._multisine import schroeder_multisine
from fjrtune.solver.frf import FRFData


def write_log(path, configs=("a", "b"), with_config=True):
    ms = schroeder_multisine(0.001, 1.0, 1.0, 200.0, n_lines=40)
    u = ms.signal(3)
    b, a = scipy.signal.butter(2, 40.0, fs=1000.0)
    y = scipy.signal.lfilter(b, a, u)
    t = np.arange(u.size) * 0.001
    lines = ["t,u,y,config" if with_config else "t,u,y"]
    for c in configs:
        for ti, ui, yi in zip(t, u, y):
            lines.append(f"{float(ti)!r},{float(ui)!r},{float(yi)!r}" + (f",{c}" if with_config else ""))
    path.write_text("\n".join(lines) + "\n")
    return ms, b, a


def test_estimate_cli_round_trip(tmp_path, capsys):
    log = tmp_path / "log.csv"
    ms, b, a = write_log(log)
    out = tmp_path / "frf.csv"
    assert robot_commands.run(["estimate", str(log), "-o", str(out), "--joint", "3"]) == 0
    frf = FRFData.from_csv(out)
    assert frf.names == ["a", "b"] and frf.joint == "3" and frf.metadata["units"] == "rad/Nm"
    _, h = scipy.signal.freqz(b, a, worN=frf.configs[0].freq_hz, fs=1000.0)
    np.testing.assert_allclose(frf.configs[0].response, h, rtol=1e-6)  # period detected, lines found
    np.testing.assert_allclose(frf.configs[0].freq_hz, ms.freq_hz[ms.freq_hz < 500])


@pytest.mark.parametrize("text, message", [
    ("", "empty"),
    ("time,u,y\n0,1,2\n", "lacks column\\(s\\) t"),
    ("t,u,y\n0,1,2\n0.001,x,2\n", "line 3: u='x' is not a number"),
    ("t,u,y\n0,1,2\n0.001,1\n", "line 3: 2 fields"),
    ("t,u,y\n0,1,nan\n", "line 2: y=nan must be finite"),
])
def test_bad_log_messages(text, message):
    with pytest.raises(ValueError, match=message):
        parse_log(text, "log 'x.csv'")


def test_bad_log_sampling_and_period():
    t = np.arange(100) * 0.001
    t[50] += 0.0005
    text = "t,u,y\n" + "\n".join(f"{a},{np.sin(a * 60)},{0.0}" for a in t)
    with pytest.raises(ValueError, match="line 5[12]: sample interval .* uniformly sampled"):
        parse_log(text)
    rng = np.random.default_rng(0)
    t = np.arange(4000) * 0.001
    text = "t,u,y\n" + "\n".join(f"{a},{v},{v}" for a, v in zip(t, rng.standard_normal(t.size)))
    with pytest.raises(ValueError, match="does not look periodic"):
        estimate_log(parse_log(text))


def test_estimate_cli_bad_log_exit_code(tmp_path, capsys):
    log = tmp_path / "bad.csv"
    log.write_text("t,u\n0,1\n")
    assert robot_commands.run(["estimate", str(log), "-o", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert "lacks column(s) y" in err and "Traceback" not in err
    assert robot_commands.run(["estimate", str(tmp_path / "missing.csv"), "-o", "x.csv"]) == 2
    assert "cannot be read" in capsys.readouterr().err


def _log(u_scale=1.0, y_scale=1.0):
    ms = schroeder_multisine(0.001, 1.0, 1.0, 200.0, n_lines=40)
    u = ms.signal(3)
    b, a = scipy.signal.butter(2, 40.0, fs=1000.0)
    y = scipy.signal.lfilter(b, a, u)
    t = np.arange(u.size) * 0.001
    text = "t,u,y\n" + "".join(f"{float(ti)!r},{float(ui)!r},{float(yi)!r}\n" for ti, ui, yi in zip(t, u * u_scale, y * y_scale))
    return parse_log(text, "log 'x.csv'"), b, a


def test_estimate_is_scale_free_up_to_1e300():
    # Issue 10: u and y near 1e300 overflowed the spectra (inf, then NaN, then an IndexError).
    # G = y/u does not depend on a common scale of u and y.
    log, b, a = _log(1e300, 1e300)
    frf = estimate_log(log)
    _, h = scipy.signal.freqz(b, a, worN=frf.configs[0].freq_hz, fs=1000.0)
    np.testing.assert_allclose(frf.configs[0].response, h, rtol=1e-6)


def test_estimate_refuses_a_ratio_that_overflows():
    log, _, _ = _log(1e-200, 1e200)
    with pytest.raises(ValueError, match="overflows a float .* give u and y in units"):
        estimate_log(log, period_s=1.0)


@pytest.mark.parametrize(("period", "words"), [
    (1e308, r"period 1e\+308 s is longer than its record \(3 s, 3000 samples\)"),
    (1e-308, "is 0 sample\\(s\\) of 0.001 s; a period needs >= 8 samples"),
])
def test_estimate_refuses_impossible_periods(period, words):
    log, _, _ = _log()
    with pytest.raises(ValueError, match=words):
        estimate_log(log, period_s=period)


def test_negative_discard_is_refused(tmp_path, capsys):
    # Was a reshape error from numpy (issue 10, item 6).
    log, _, _ = _log()
    with pytest.raises(ValueError, match="-5 discarded periods; give 0 or more"):
        estimate_log(log, period_s=1.0, discard_periods=-5)
    path = tmp_path / "log.csv"
    write_log(path, with_config=False)
    assert robot_commands.run(["estimate", str(path), "-o", str(tmp_path / "o.csv"), "--discard", "-5"]) == 2
    assert "-5 must be 0 or more" in capsys.readouterr().err

"""Hostile input on the command line (issue 10, items 4-7, and "Hardening, round 2", items 3, 4, 5
and 7): one reproduction per reported case.

Every bad input must give exit status 2 (3 for a design that fails on the data) and ONE line on
stderr that says what is wrong, where, and how to fix it, without a traceback. The cases run the
real CLI (``main([...])``, ``serve`` in a subprocess with a timeout) and are refused before any
synthesis runs, except the one heuristic design of the exit-3 case.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from fjrtune.app.cli import bundled_path, main
from fjrtune.app.exit_codes import ExitCode
from fjrtune.solver.analysis import NYQUIST_NOT_EVALUATED, analyze_config, nyquist_unstable_poles
from fjrtune.solver.controller import Controller
from fjrtune.solver.frf import FRFData
from fjrtune.solver.gains import Gains, gains_set_to_dict
from fjrtune.solver.limits import MAX_CONFIGS, MAX_POINTS_PER_CONFIG, MAX_TOTAL_POINTS


def run(capsys, *argv: str) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of ``fjrtune argv``."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str, *words: str) -> None:
    """stderr is one line holding every word, no traceback."""
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)


def frf_file(tmp_path, name: str, n_configs: int, n_points: int, scale_hz: float = 1.0) -> str:
    """A small valid FRF CSV of ``n_configs`` x ``n_points`` (written by hand: cheap at any size)."""
    freq = np.geomspace(0.1, 100.0, n_points) * scale_hz
    resp = -1.0 / (2 * np.pi * freq / scale_hz) ** 2 + 0.01j
    rows = "".join(f"c{k},{f!r},{r.real!r},{r.imag!r}\n" for k in range(n_configs) for f, r in zip(freq.tolist(), resp.tolist()))
    path = tmp_path / name
    path.write_text("config,freq_hz,re,im\n" + rows, encoding="utf-8")
    return str(path)


# --- item 4: work not bounded by the upload limit ----------------------------------------------

def test_too_many_configurations(tmp_path, capsys):
    path = frf_file(tmp_path, "many.csv", MAX_CONFIGS + 1, 5)
    code, out, err = run(capsys, "synth", path)
    assert code == ExitCode.BAD_INPUT and out == ""
    one_line(err, "'many.csv'", f"{MAX_CONFIGS + 1} configurations, at most {MAX_CONFIGS}", f"keep <= {MAX_CONFIGS}")


def test_too_many_points_per_configuration(tmp_path, capsys):
    path = frf_file(tmp_path, "long.csv", 1, MAX_POINTS_PER_CONFIG + 1)
    code, _, err = run(capsys, "synth", path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "'long.csv'", "configuration 'c0'", f"resample to <= {MAX_POINTS_PER_CONFIG} points")


def test_too_many_points_in_all(tmp_path, capsys):
    n_configs = MAX_TOTAL_POINTS // MAX_POINTS_PER_CONFIG + 1  # each within the per-configuration limit
    n = MAX_TOTAL_POINTS // n_configs + 1
    path = frf_file(tmp_path, "wide.csv", n_configs, n)
    code, _, err = run(capsys, "synth", path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, f"{n_configs * n} frequency points in all", f"at most {MAX_TOTAL_POINTS}",
             f"resample to <= {MAX_TOTAL_POINTS // n_configs} points per configuration")


# --- item 5: tracebacks for user mistakes ----------------------------------------------------

def test_synth_gm_1e308(capsys):
    code, _, err = run(capsys, "synth", "--gm", "1e308")
    assert code == ExitCode.BAD_INPUT
    one_line(err, "g_m=1e+308 is too large", "use g_m <= 1000")


@pytest.mark.parametrize("discrete", [[], ["--discrete"]])
def test_synth_ts_1e300(capsys, discrete):
    code, _, err = run(capsys, "synth", "--ts", "1e-300", *discrete)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "--ts 1e-300 s is outside 1e-06 to 0.1 s", "0.001 for a 1 kHz drive")


def test_frequencies_near_1e300_hz(tmp_path, capsys):
    path = frf_file(tmp_path, "tiny.csv", 2, 20, scale_hz=1e-301)
    code, _, err = run(capsys, "synth", path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "'tiny.csv'", "within 1e-06 to 1e+09 Hz", "in Hz")


def gains_doc(joint: str | None = "3") -> dict:
    """A valid gains document (no synthesis): a lag at the drives' 1 kHz."""
    c = Controller([1.0, -0.9], [1.0, -0.5], 0.001)
    return Gains(c, c, "direct", frf={} if joint is None else {"joint": joint}).to_dict()


def simulate_with(capsys, path) -> tuple[int, str]:
    code, out, err = run(capsys, "simulate", "--gains", str(path))
    assert out == ""
    return code, err


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("achieved", 5, "'achieved' must be a JSON object {...}, got 5"),
        ("spec", [1, 2], "'spec' must be a JSON object {...}, got [1, 2]"),
    ],
)
def test_simulate_gains_with_non_object_blocks(tmp_path, capsys, key, value, words):
    path = tmp_path / "g.json"
    path.write_text(json.dumps({**gains_doc(), key: value}), encoding="utf-8")
    code, err = simulate_with(capsys, path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "fjrtune simulate: error: gains file", words, f"remove the '{key}' entry")


def test_simulate_gains_400_digit_integer(tmp_path, capsys):
    doc = gains_doc()
    doc["discrete"]["num"] = [10**400, 1.0]
    path = tmp_path / "g.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    code, err = simulate_with(capsys, path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "discrete.num", "(401 characters)", "coefficients must be finite numbers")
    assert len(err) < 300


def test_simulate_gains_nested_100000_deep(tmp_path, capsys):
    path = tmp_path / "g.json"
    path.write_text("[" * 100000, encoding="utf-8")
    code, err = simulate_with(capsys, path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "g.json': JSON nested too deeply")


def test_simulate_gains_folder_holding_a_folder_named_json(tmp_path, capsys):
    (tmp_path / "joint1.json").write_text(json.dumps(gains_doc("1")), encoding="utf-8")
    (tmp_path / "sub.json").mkdir()
    code, err = simulate_with(capsys, tmp_path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "'sub.json' is a folder, not a gains file", "move or rename it")


def test_estimate_u_y_near_1e300(tmp_path, capsys):
    # G = y/u is scale-free: a log near 1e300 is estimated (it used to overflow into an
    # IndexError); a y/u ratio that overflows a float is refused with the fix.
    rng = np.random.default_rng(0)
    u = np.tile(rng.standard_normal(100), 4)
    y = np.convolve(u, [0.5, 0.3], mode="same")
    for name, su, sy, code_expected in (("big.csv", 1e300, 1e300, 0), ("ratio.csv", 1e-200, 1e200, ExitCode.BAD_INPUT)):
        path = tmp_path / name
        rows = "".join(f"{k * 0.001!r},{a * su!r},{b * sy!r}\n" for k, (a, b) in enumerate(zip(u.tolist(), y.tolist())))
        path.write_text("t,u,y\n" + rows, encoding="utf-8")
        code, out, err = run(capsys, "estimate", str(path), "-o", str(tmp_path / "o.csv"))
        assert code == code_expected, err
        if code_expected:
            one_line(err, "overflows a float", "give u and y in units")
        else:
            assert err == "" and "-> " in out


def test_estimate_period_1e308(tmp_path, capsys):
    path = tmp_path / "log.csv"
    path.write_text("t,u,y\n" + "".join(f"{k * 0.001!r},{float(np.sin(k))!r},0.5\n" for k in range(64)), encoding="utf-8")
    code, _, err = run(capsys, "estimate", str(path), "-o", str(tmp_path / "o.csv"), "--period", "1e308")
    assert code == ExitCode.BAD_INPUT
    one_line(err, "period 1e+308 s is longer than its record (0.064 s, 64 samples)", "give the excitation period")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """``fjrtune serve`` that must exit by itself (the bug was a hang): killed on timeout."""
    return subprocess.run([sys.executable, "-m", "fjrtune.app.cli", "serve", "--no-robot", *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--port", "99999"], ["--port 99999 is outside 1 to 65535", "such as 8080"]),
        (["--host", "256.1.1.1"], ["--host 256.1.1.1 is not a valid IPv4 address", "use 127.0.0.1"]),
        # TEST-NET-1 (RFC 5737): valid, and never an address of this machine.
        (["--host", "192.0.2.1"], ["--host 192.0.2.1 is not an address of this machine", "use 127.0.0.1"]),
    ],
)
def test_serve_bad_port_or_host_exits_2_at_once(args, words):
    proc = serve(*args, "--port", str(free_port())) if "--port" not in args else serve(*args)
    assert proc.returncode == ExitCode.BAD_INPUT and proc.stdout == ""
    one_line(proc.stderr, "fjrtune serve: ", *words)


# --- item 6: unhelpful or wrong messages -------------------------------------------------------

def test_synth_alpha_1e308(capsys):
    code, _, err = run(capsys, "synth", "--alpha", "1e308")
    assert code == ExitCode.BAD_INPUT
    one_line(err, "alpha=1e+308 is too large", "use alpha <= 1e+12")
    assert "Parameter value must be real" not in err


def test_synth_huge_roll_off(capsys):
    code, _, err = run(capsys, "synth", "--n", "100000", "--tau", "1")
    assert code == ExitCode.BAD_INPUT
    one_line(err, "roll-off order n=100000 is too large", "use n <= 10")


def test_simulate_spec_string(tmp_path, capsys):
    path = tmp_path / "g.json"
    path.write_text(json.dumps({**gains_doc(), "spec": "abc"}), encoding="utf-8")
    code, err = simulate_with(capsys, path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "'spec' must be a JSON object {...}, got \"abc\"")
    assert "dictionary update sequence" not in err


def test_utf16_frf_file(tmp_path, capsys):
    path = tmp_path / "j16.csv"
    path.write_bytes(FRFData.from_csv(bundled_path("sample_frf.csv")).to_text().encode("utf-16"))
    code, _, err = run(capsys, "synth", str(path))
    assert code == ExitCode.BAD_INPUT
    one_line(err, "'j16.csv', line 1: the file is UTF-16 text", "save it as UTF-8")
    assert "binary" not in err


def test_gains_error_names_the_file_once(tmp_path, capsys):
    doc = gains_doc()
    doc["controller"]["num"] = ["x"]
    path = tmp_path / "once.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    code, err = simulate_with(capsys, path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "controller.num")
    assert err.count("once.json") == 1, err


def test_estimate_negative_discard(tmp_path, capsys):
    code, _, err = run(capsys, "estimate", str(tmp_path / "log.csv"), "-o", "o.csv", "--discard", "-5")
    assert code == ExitCode.BAD_INPUT
    one_line(err, "fjrtune estimate: error: argument --discard: -5 must be 0 or more", "--help")
    assert "reshape" not in err


def test_size_limit_is_20_mib_in_words(tmp_path, capsys):
    path = tmp_path / "huge.csv"
    with open(path, "wb") as f:  # sparse: the size is checked before anything is read
        f.truncate(20 * 1024 * 1024 + 1)
    code, _, err = run(capsys, "synth", str(path))
    assert code == ExitCode.BAD_INPUT
    one_line(err, "'huge.csv' is 20971521 bytes, over the 20 MiB limit (20971520 bytes)", "thin out the frequency grid")
    assert "21 MB" not in err


# --- item 7: silently accepted nonsense --------------------------------------------------------

def test_synth_ts_1e9_is_refused(capsys, tmp_path):
    # Wrote gains with a discrete controller flagged unstable; now outside the accepted range.
    out_path = tmp_path / "g.json"
    code, _, err = run(capsys, "synth", "--ts", "1e-9", "-o", str(out_path))
    assert code == ExitCode.BAD_INPUT and not out_path.exists()
    one_line(err, "--ts 1e-09 s is outside 1e-06 to 0.1 s")


def test_nyquist_count_of_a_non_finite_loop_says_it_cannot_be_evaluated():
    # An int cast of NaN gave -9223372036854775808 "unstable poles"; now a named result, per column.
    L = np.array([[1.0, 1.0], [np.nan, 2.0], [2j, 3.0]])
    assert nyquist_unstable_poles(L[:, 0], 0, 0) == NYQUIST_NOT_EVALUATED
    assert list(nyquist_unstable_poles(L, 0, 0)) == [NYQUIST_NOT_EVALUATED, nyquist_unstable_poles(L[:, 1], 0, 0)]
    config = FRFData.from_csv(bundled_path("sample_frf.csv")).configs[0]
    a = analyze_config(Controller([1e305, 0.0, 0.0], [1.0, 1.0, 1.0]), config)  # |C| overflows above ~5 Hz
    assert not a.stable and not a.nyquist_evaluated
    assert a.stability_text().startswith("closed-loop stability cannot be evaluated: the loop gain L = G C is not a finite number at")


def test_design_failing_on_the_data_is_not_written(tmp_path, capsys):
    # The heuristic's Tustin controller at ts = 0.1 s is unstable on the sample's data: exit 3,
    # the diagnosis on stderr, and no gains file.
    out_path = tmp_path / "g.json"
    code, out, err = run(capsys, "synth", "--method", "heuristic", "--ts", "0.1", "-o", str(out_path))
    assert code == ExitCode.NOT_MET and not out_path.exists()
    assert "warning: discrete controller (tustin, ts=0.1 s)" in out  # the summary still lists the problems
    one_line(err, "the spec cannot be met: the discrete controller (tustin, ts=0.1 s) fails on the data",
             "closed loop unstable", "not written", "relax the spec or change --ts")


def test_joint_file_holding_another_joint(tmp_path, capsys):
    (tmp_path / "joint4.json").write_text(json.dumps(gains_doc("3")), encoding="utf-8")
    code, err = simulate_with(capsys, tmp_path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "joint4.json' is named for joint 4 but holds the gains of joint 3", "rename the file or fix the joint")


def test_gains_set_with_two_keys_for_one_joint(tmp_path, capsys):
    doc = gains_set_to_dict({3: Gains.from_dict(gains_doc())})
    doc["joints"]["03"] = gains_doc()
    path = tmp_path / "set.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    code, err = simulate_with(capsys, path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, 'joint keys "3" and "03" both mean joint 3; keep one')


def test_serve_busy_port_says_it_moves_on():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.Popen([sys.executable, "-m", "fjrtune.app.cli", "serve", "--no-robot", "--port", str(port)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            first = proc.stdout.readline()
            assert first.startswith(f"fjrtune serve: port {port} is in use, serving on port "), (first, proc.poll())
            moved = int(first.split("serving on port ")[1].split()[0])
            assert moved != port
            line = ""
            for _ in range(40):  # viser's banner, then the dashboard's URL
                line = proc.stdout.readline()
                if not line or line.startswith("fjrtune dashboard"):
                    break
            assert f"fjrtune dashboard on http://127.0.0.1:{moved}" in line, line
        finally:
            proc.kill()
            proc.communicate(timeout=30)


# --- hardening, round 2 ---------------------------------------------------------------------------
# Cases that can hang or eat memory when they regress (a FIFO, /dev/zero) and cases whose stderr
# must show no numpy RuntimeWarning run the CLI in a subprocess with a timeout.


def cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """``fjrtune args`` in a subprocess (killed on timeout: a hang fails the test instead of the run)."""
    return subprocess.run([sys.executable, "-m", "fjrtune.app.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONWARNINGS": "default"})


def gains_set_file(tmp_path, name: str = "set.json", edit=None) -> str:
    """A gains set of the lag of ``gains_doc`` on all 7 joints; ``edit(doc)`` changes the document first."""
    doc = gains_set_to_dict({j: Gains.from_dict(gains_doc(str(j))) for j in range(1, 8)})
    if edit is not None:
        edit(doc)
    path = tmp_path / name
    path.write_text(json.dumps(doc), encoding="utf-8")
    return str(path)


# item 3: only regular files are read, within the size limit

@pytest.mark.parametrize("command", [["check"], ["simulate", "--gains"]])
@pytest.mark.parametrize("source", ["/dev/zero", "fifo"])
def test_device_or_fifo_as_gains_is_refused_unread(tmp_path, command, source):
    if source == "fifo":
        source = str(tmp_path / "pipe.json")
        os.mkfifo(source)  # no writer: opening it for reading the usual way waits forever
        kind = "is a FIFO (named pipe), not a regular file"
    else:
        kind = "is a character device, not a regular file"
    t0 = time.perf_counter()
    proc = cli(*command, source, timeout=30)
    assert time.perf_counter() - t0 < 20
    assert proc.returncode == ExitCode.BAD_INPUT and proc.stdout == ""
    one_line(proc.stderr, f"gains file '{source}' {kind}", "not read", "give the path of a saved gains file")


def test_fifo_as_frf_matrix_is_refused_unread(tmp_path):
    fifo = tmp_path / "matrix.csv"
    os.mkfifo(fifo)
    proc = cli("check", "--frf", str(fifo), gains_set_file(tmp_path), timeout=30)
    assert proc.returncode == ExitCode.BAD_INPUT and proc.stdout == ""
    one_line(proc.stderr, "FRF matrix file 'matrix.csv' is a FIFO (named pipe), not a regular file")


# item 4: every argument and output path is checked before any design or simulation

def quick(capsys, *argv: str) -> tuple[int, str, str]:
    """``run``, which must return well within the time of a design (seconds) or a simulation."""
    t0 = time.perf_counter()
    code, out, err = run(capsys, *argv)
    assert time.perf_counter() - t0 < 5, err
    return code, out, err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["simulate", "--transition", "0.05"], "transition 0.05 s must be a number in [0.1, 10] s"),
        (["compare", "--transition", "1e9"], "s must be a number in [0.1, 10] s"),
    ],
)
def test_transition_out_of_range_is_refused_before_the_designs(capsys, argv, words):
    code, out, err = quick(capsys, *argv)
    assert code == ExitCode.BAD_INPUT and out == ""
    one_line(err, f"fjrtune {argv[0]}: error: ", words)  # one line: no design's progress line came first


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["measure", "--all-joints", "--configs", "1", "-o"], "-o"),
        (["measure", "--joint", "3", "--configs", "1", "-o"], "-o"),
        (["simulate", "--json"], "--json"),
        (["simulate", "--save-gains"], "--save-gains"),
        (["compare", "--json"], "--json"),
        (["synth", "-o"], "-o"),
    ],
)
def test_output_folder_is_refused_before_any_work(tmp_path, capsys, argv, option):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    code, out, err = quick(capsys, *argv, str(out_dir) + "/")
    assert code == ExitCode.BAD_INPUT and out == ""
    one_line(err, f"cannot write {option} '{out_dir}/': it is a folder", "give a file name in it")


def test_output_in_a_missing_folder_is_refused_before_any_work(tmp_path, capsys):
    target = tmp_path / "nowhere" / "m.csv"
    code, _, err = quick(capsys, "measure", "--joint", "3", "--configs", "1", "-o", str(target))
    assert code == ExitCode.BAD_INPUT
    one_line(err, f"folder '{target.parent}' does not exist", "create the folder")


def test_check_output_folder_is_refused_before_the_check(tmp_path, capsys):
    code, out, err = quick(capsys, "check", gains_set_file(tmp_path), "-o", str(tmp_path))
    assert code == ExitCode.BAD_INPUT and out == ""
    one_line(err, f"fjrtune check: cannot write -o '{tmp_path}': it is a folder")


def test_negative_measure_seed_is_an_argument_error(capsys):
    code, _, err = quick(capsys, "measure", "--joint", "3", "--seed", "-1", "-o", "m.csv")
    assert code == ExitCode.BAD_INPUT
    one_line(err, "fjrtune measure: error: seed -1 must be an integer >= 0")


# item 5: coefficients whose response overflows a float name the joint

def huge_numerator(doc: dict) -> None:
    doc["joints"]["2"]["discrete"]["num"] = [1e308, 1e308, 1e308]
    doc["joints"]["2"]["discrete"]["den"] = [1.0, -0.5, 0.0]


@pytest.mark.parametrize(
    "command",
    [["check"], ["measure", "--all-joints", "--configs", "1", "-o", "{tmp}/m.csv", "--gains"], ["simulate", "--gains"]],
)
def test_huge_coefficients_name_the_joint(tmp_path, command):
    path = gains_set_file(tmp_path, edit=huge_numerator)
    proc = cli(*[a.replace("{tmp}", str(tmp_path)) for a in command], path)
    assert proc.returncode == ExitCode.BAD_INPUT and proc.stdout == ""
    one_line(proc.stderr, f"gains file '{path}', joint 2: discrete.num has the coefficient 1e+308",
             "a controller in z may have", "re-export the gains")
    assert "RuntimeWarning" not in proc.stderr and "finite" not in proc.stderr
    assert not (tmp_path / "m.csv").exists()


def test_huge_coefficients_of_a_single_file_name_its_joint(tmp_path, capsys):
    doc = gains_doc("5")
    doc["discrete"]["num"] = [1e308, 1.0]
    doc["discrete"]["den"] = [2.0, 1.0]
    path = tmp_path / "j.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    code, err = simulate_with(capsys, path)
    assert code == ExitCode.BAD_INPUT
    one_line(err, "j.json', joint 5: discrete.num has the coefficient 5e+307 (divided by den[0] = 2)")


# item 7: check warns about what it ignores; a symlink loop is called one

def test_check_warns_on_unknown_keys_and_unusable_specs(tmp_path, capsys):
    spec = {"gm": 2.0, "pm_deg": 30.0, "mt": 1.3, "alpha": 0.0, "n": 2, "tau_s": 0.0}

    def edit(doc):
        doc["extra"] = 1
        doc["joints"]["2"]["spec"] = {**spec, "gm": float("nan")}  # json.dumps writes NaN, as a hand-edited file may
        doc["joints"]["3"]["spec"] = {**spec, "mt": -5, "gmm": 3}
        doc["joints"]["4"]["discrete"]["Method"] = "tustin"

    path = gains_set_file(tmp_path, edit=edit)
    code, out, err = run(capsys, "check", path)
    assert code in (0, 3) and "all loops together" in out  # warned, and went on
    lines = err.splitlines()
    assert len(lines) == 5 and "Traceback" not in err, err
    assert all(line.startswith(f"fjrtune check: warning: gains file '{path}'") for line in lines), err
    for words in ("unknown key 'extra' ignored; the known keys are format, joints, coupled",
                  "joint 3: unknown key 'spec.gmm' ignored",
                  "joint 4: unknown key 'discrete.Method' ignored",
                  "joint 2: spec.gm is nan: gm=nan must be a finite number; its loops are checked without a spec",
                  "joint 3: spec.mt is -5: M_t=-5 must be > 0"):
        assert sum(words in line for line in lines) == 1, (words, err)


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["check", "{loop}"], "gains path '{loop}' is a symlink loop"),
        (["simulate", "--gains", "{loop}"], "gains path '{loop}' is a symlink loop"),
        (["check", "--frf", "{loop}", "{set}"], "FRF matrix file 'a.csv' is a symlink loop"),
        (["synth", "{loop}"], "FRF file 'a.csv' is a symlink loop"),
    ],
)
def test_symlink_loop_is_called_one(tmp_path, capsys, argv, words):
    loop = tmp_path / "a.csv"
    loop.symlink_to(tmp_path / "b.csv")
    (tmp_path / "b.csv").symlink_to(loop)
    fill = {"{loop}": str(loop), "{set}": gains_set_file(tmp_path)}
    code, out, err = quick(capsys, *[fill.get(a, a) for a in argv])
    assert code == ExitCode.BAD_INPUT and out == ""
    one_line(err, words.replace("{loop}", str(loop)), "point the link at the file itself")
    assert "does not exist" not in err

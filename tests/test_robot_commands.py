"""The measure subcommand and argument errors (exit code 2, message on stderr)."""

import numpy as np

from fjrtune.app import robot_commands
from fjrtune.robot import configurations
from fjrtune.solver.frf import FRFData


def test_measure_writes_the_frf_csv(tmp_path, capsys):
    out = tmp_path / "j7.csv"
    assert robot_commands.run(["measure", "--joint", "7", "--configs", "1", "--seed", "2", "-o", str(out)]) == 0
    frf = FRFData.from_csv(out)
    assert frf.joint == "7" and frf.metadata["units"] == "rad/Nm" and frf.ts_s == 0.001
    c = frf.configs[0]
    assert 150 <= c.freq_hz.size <= 300 and c.freq_hz[0] == 0.1 and c.freq_hz[-1] == 100.0
    assert c.theta is not None and c.theta > 0
    q = configurations.pose(frf, c.name)
    assert q is not None and q.shape == (7,)
    assert "joint 7: 1 configurations" in capsys.readouterr().out


def test_argument_errors_exit_2(capsys):
    assert robot_commands.run(["measure", "--joint", "9", "-o", "x.csv"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert robot_commands.run(["compare", "--transition", "abc"]) == 2
    assert "is not a number" in capsys.readouterr().err
    assert robot_commands.run(["simulate", "--method", "magic"]) == 2


def test_bundled_frfs_are_complete():
    from fjrtune.robot.bundled import load_frf

    for joint in range(1, 8):
        frf = load_frf(joint)
        assert frf.joint == str(joint) and 6 <= len(frf.configs) <= 10
        assert all(150 <= c.freq_hz.size <= 300 for c in frf.configs)
        th = np.array(frf.thetas, dtype=float)
        assert np.all(th > 0)
    assert max(load_frf(1).thetas) / min(load_frf(1).thetas) > 20

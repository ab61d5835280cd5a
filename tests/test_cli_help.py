"""Every subcommand's --help says what it does (issue 20 item 8: `fjrtune compare --help` had no description)."""

import pytest

from fjrtune.app.cli import build_parser


def _subcommands():
    parser = build_parser()
    (sub,) = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    return sub.choices


@pytest.mark.parametrize("name", sorted(_subcommands()))
def test_every_subcommand_has_a_description(name, capsys):
    parser = _subcommands()[name]
    assert parser.description and len(parser.description) > 40, name
    with pytest.raises(SystemExit):
        build_parser().parse_args([name, "--help"])
    assert parser.description.split()[0] in capsys.readouterr().out


def test_compare_help_describes_the_task_and_its_option(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["compare", "--help"])
    out = capsys.readouterr().out
    assert "drumming task" in out and "RMS" in out
    assert "duration of the moves between drums" in out  # --transition explained

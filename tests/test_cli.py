"""The command line: help for each subcommand, config --show, one-line errors."""

import subprocess
import sys

import pytest

from landsite.cli import build_parser, main


def test_every_subcommand_has_help(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert "config" in sub.choices
    for name, p in sub.choices.items():
        assert p.description, f"subcommand {name} has no description"
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_config_show_and_errors(tmp_path, capsys):
    assert main(["config", "--show"]) == 0
    assert "[camera]" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nwidth = 1\n")
    assert main(["config", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "camera.width = 1" in err and err.count("\n") == 1


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "landsite.cli", "--help"], capture_output=True, text=True,
                         check=True)
    assert "landsite" in out.stdout

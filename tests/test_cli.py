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
    # the verdict names the declared number and what the risk bounds, for either choice
    assert main(["config"]) == 0
    assert "declared only when its P(touchdown footprint safe) >= 0.99" in capsys.readouterr().out
    site = tmp_path / "site.toml"
    site.write_text('[mission]\ndeclare_on = "site"\nrisk = 0.3\n'
                    '[mission.clear_calibration]\n3 = [[0.0, 0.0], [1.0, 0.9]]\n')
    assert main(["config", "--config", str(site)]) == 0
    out = capsys.readouterr().out
    assert "its P(site clear) >= 0.7" in out and "sites with a cell not truly safe at the touchdown" in out
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nwidth = 1\n")
    assert main(["config", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "camera.width = 1" in err and err.count("\n") == 1


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "landsite.cli", "--help"], capture_output=True, text=True,
                         check=True)
    assert "landsite" in out.stdout


def test_an_interrupted_fly_says_how_to_continue(tmp_path, monkeypatch, capsys):
    import landsite.app.fly

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(landsite.app.fly, "fly_mission", interrupted)
    out = tmp_path / "o"
    rc = main(["fly", "--seed", "7", "--sensor", "oracle", "--out", str(out),
               "--record", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 130
    # the command that continues it, with what it was flown with, and why the recording is not in it
    assert f"landsite fly --seed 7 --out {out} --resume --sensor oracle" in " ".join(err.split())
    assert "--record and --mcap write a whole mission and cannot continue one" in " ".join(err.split())

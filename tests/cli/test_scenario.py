"""``lyapunav`` top level and ``lyapunav scenario``: output files, summaries and bad input."""

from __future__ import annotations

import subprocess
import sys

import pytest

from lyapunav import __version__
from lyapunav.cli import main


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"lyapunav {__version__}"


def test_help_lists_the_commands(capsys):
    assert main(["--help"]) == 0
    assert "scenario" in capsys.readouterr().out


def test_show_draws_the_paper_map(tmp_path, capsys):
    out = tmp_path / "figs" / "map.png"
    assert main(["scenario", "show", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "124" in printed and "paper" in printed


def test_show_svg(tmp_path):
    out = tmp_path / "map.svg"
    assert main(["scenario", "show", "paper", "-o", str(out)]) == 0
    assert "<svg" in out.read_text()[:500]


def test_check_prints_a_summary(tmp_path, capsys):
    from lyapunav import Scenario

    source = Scenario.paper()
    path = tmp_path / "ok.toml"
    import importlib.resources

    path.write_text(
        importlib.resources.files("lyapunav").joinpath("scenarios/paper.toml").read_text()
    )
    assert main(["scenario", "check", str(path)]) == 0
    printed = capsys.readouterr().out
    assert "valid scenario" in printed and "97 free" in printed
    assert source.name in printed


def test_bad_file_is_one_line_exit_2_nothing_written(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n")
    out = tmp_path / "map.png"
    assert main(["scenario", "show", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err and "missing" in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [bad]


def test_bad_figure_format_is_a_usage_error(tmp_path, capsys):
    assert main(["scenario", "show", "--out", str(tmp_path / "map.txt")]) == 2
    assert not (tmp_path / "map.txt").exists()


@pytest.mark.parametrize("argv", [["scenario", "check", "nope.toml"]])
def test_console_script_exit_status_and_no_traceback(argv, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "lyapunav", *argv],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert (
        result.stderr.strip().splitlines() == [result.stderr.strip()]
        and "nope.toml" in result.stderr
    )

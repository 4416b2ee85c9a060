"""The command line, end to end at a tiny size."""

import json
import os

import pytest

from jaxmpc import cli


def test_help_explains_every_option(capsys):
    parser = cli.build_parser()
    for command in ("validate", "faults", "mjx"):
        with pytest.raises(SystemExit):
            parser.parse_args([command, "--help"])
        assert "--out" in capsys.readouterr().out, command
    for command in ("demo", "run", "montecarlo"):
        with pytest.raises(SystemExit):
            parser.parse_args([command, "--help"])
        text = capsys.readouterr().out
        for option in ("--steps", "--seed", "--eta1", "--float32"):
            assert option in text, (command, option)
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--help"])
    text = capsys.readouterr().out
    for option in ("--controller", "--delay", "--tube", "--disturbance"):
        assert option in text


def test_run_tiny_reaching_end_to_end(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("JAXMPC_CODEGEN", "xla")  # restored after the test
    code = cli.main(
        [
            "--codegen",
            "fast",
            "run",
            "reaching",
            "--controller",
            "smooth",
            "--delay",
            "3",
            "--steps",
            "9",
            "--repeats",
            "1",
            "--quiet",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 0
    assert os.environ["JAXMPC_CODEGEN"] == "fast"  # what the loops (and child processes) read
    out = capsys.readouterr().out
    assert "precision: float64" in out and "delay 3 samples" in out
    report = json.loads(out[out.index("{") : out.rindex("}") + 1])
    assert report["solves"] == 3 and report["input_violation_samples"] == 0
    # From 2.83 m away, 0.9 s at |u| <= pi/16 allows at most (l1 + l2 + l3) pi/16 0.9 = 1.35 m
    # of progress; the smooth MPC makes 0.87 m of it (float64, seed 0). A controller that
    # stalls or drifts fails this.
    assert report["final_position_error"] < 2.2
    assert (tmp_path / "reaching-smooth.png").stat().st_size > 10_000


def test_bad_arguments_are_rejected(capsys):
    with pytest.raises(SystemExit):
        cli.main(["run", "juggling"])
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["--codegen", "turbo", "run", "reaching"])
    assert "invalid choice: 'turbo'" in capsys.readouterr().err
    assert cli.main(["run", "reaching", "--steps", "0"]) == 2

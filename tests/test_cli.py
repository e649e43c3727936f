"""The ``clutch-gym`` command's surface (issue 12): --version, help on every option, user
errors as one line with exit status 2."""

from __future__ import annotations

import argparse
import importlib.metadata
import subprocess
import sys
from pathlib import Path
from unittest import mock

import pytest

import clutch_gym
from clutch_gym import cli


class _Captured(Exception):
    pass


def _parser_of(main) -> argparse.ArgumentParser:
    """The parser a ``main(argv)`` builds, caught at its parse_args."""
    captured = {}

    def fake_parse(self, args=None, namespace=None):
        captured["parser"] = self
        raise _Captured

    with mock.patch.object(argparse.ArgumentParser, "parse_args", fake_parse), \
            pytest.raises(_Captured):
        main([])
    return captured["parser"]


def _delegated_parsers() -> dict:
    from clutch_gym.eval.benchmark import main as benchmark_main
    from clutch_gym.eval.dataset import main as dataset_main
    from clutch_gym.training.policy_io import main as convert_main
    from clutch_gym.training.train import main as train_main

    return {"train": _parser_of(train_main), "benchmark": _parser_of(benchmark_main),
            "convert-policy": _parser_of(convert_main), "dataset": _parser_of(dataset_main)}


def _all_parsers() -> dict:
    top = cli.build_parser()
    parsers = {"clutch-gym": top}
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        if name not in cli.DELEGATED:
            parsers[name] = p
    parsers.update(_delegated_parsers())
    return parsers


def _missing_help(parser: argparse.ArgumentParser) -> list[str]:
    missing = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            missing += [f"{c.dest} (subcommand)" for c in action._choices_actions
                        if not (c.help or "").strip()]
            continue
        if action.help == argparse.SUPPRESS:
            continue
        if not (action.help or "").strip():
            missing.append("/".join(action.option_strings) or action.dest)
    return missing


# ---- --version --------------------------------------------------------------------------
def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out == f"clutch-gym {clutch_gym.__version__}"
    assert clutch_gym.__version__ == importlib.metadata.version("clutch-gym")


def test_version_from_the_installed_command():
    exe = Path(sys.executable).with_name("clutch-gym")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "clutch_gym.cli"]
    run = subprocess.run([*cmd, "--version"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == f"clutch-gym {clutch_gym.__version__}"


# ---- help ---------------------------------------------------------------------------------
def test_every_subcommand_is_covered():
    parsers = _all_parsers()
    assert {"demo", "paper", "params", "diagnose", "synth-recordings", "synth-proving-ground",
            "evaluate-diagnosis", "train", "benchmark", "convert-policy",
            "dataset"} <= set(parsers)


@pytest.mark.parametrize("name", ["clutch-gym", "demo", "paper", "params", "diagnose",
                                  "synth-recordings", "synth-proving-ground",
                                  "evaluate-diagnosis", "train", "benchmark",
                                  "convert-policy", "dataset"])
def test_every_option_has_help(name):
    parser = _all_parsers()[name]
    assert _missing_help(parser) == [], f"{name}: options without --help text"


@pytest.mark.parametrize("argv", [["demo"], ["paper"], ["params"], ["diagnose"],
                                  ["synth-recordings"], ["synth-proving-ground"],
                                  ["evaluate-diagnosis"], ["train"], ["benchmark"],
                                  ["convert-policy"], ["dataset"]])
def test_help_explains_out(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([*argv, "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    options = text.split("options:", 1)[1]                    # past the usage line
    after = options.split("--out", 1)[1].split(" --", 1)[0]    # --out METAVAR  help...
    words = [w for w in after.split() if not w.isupper()]
    assert len(words) >= 3, f"{argv[0]} --help: --out without an explanation: {after!r}"


def test_missing_help_is_detected():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out")
    assert _missing_help(parser) == ["--out"]


# ---- user errors --------------------------------------------------------------------------
def _one_line_error(capsys, argv, command, *expected):
    rc = cli.main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and "Warning" not in ln
             and not ln.startswith("  ")]
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"clutch-gym {command}: "), lines[0]
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


def test_demo_bad_params_toml(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("x = = 1\n")
    _one_line_error(capsys, ["demo", "--params", str(bad), "--out", str(tmp_path / "o")],
                    "demo", str(bad), "TOML")
    assert not (tmp_path / "o").exists()            # refused before anything is written


def test_paper_bad_params_value(tmp_path, capsys):
    bad = tmp_path / "p.toml"
    bad.write_text("[vehicle]\nmass_kg = -5\n")
    _one_line_error(capsys, ["paper", "--params", str(bad), "--out", str(tmp_path / "o")],
                    "paper", str(bad), "mass_kg")
    assert not (tmp_path / "o").exists()


def test_demo_missing_params_file(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    _one_line_error(capsys, ["demo", "--params", str(missing), "--out", str(tmp_path / "o")],
                    "demo", str(missing))


def test_train_missing_config(tmp_path, capsys):
    missing = tmp_path / "nope.yaml"
    _one_line_error(capsys, ["train", "--config", str(missing), "--out", str(tmp_path / "o")],
                    "train", str(missing))


def test_benchmark_unknown_controller_before_any_row(tmp_path, capsys):
    out = tmp_path / "bench"
    _one_line_error(capsys, ["benchmark", "--controllers", "mpc_paper,foo", "--seeds", "1",
                             "--theta-cm", "80", "--backend", "serial", "--no-plots",
                             "--out", str(out)], "benchmark", "'foo'")
    assert not (out / "benchmark.csv").exists()     # no row of mpc_paper ran first


def test_diagnose_out_is_a_file(tmp_path, capsys):
    (tmp_path / "recs").mkdir()
    target = tmp_path / "a_file"
    target.write_text("x")
    _one_line_error(capsys, ["diagnose", str(tmp_path / "recs"), "--out", str(target)],
                    "diagnose", str(target))


def test_diagnose_missing_recordings(tmp_path, capsys):
    _one_line_error(capsys, ["diagnose", str(tmp_path / "none"), "--out", str(tmp_path / "o")],
                    "diagnose", str(tmp_path / "none"))


def test_synth_out_is_a_file_names_the_option(tmp_path, capsys):
    target = tmp_path / "a_file"
    target.write_text("x")
    _one_line_error(capsys, ["synth-recordings", "--out", str(target), "--launches", "1",
                             "--upshifts", "0"], "synth-recordings", f"--out {target}",
                    "not a folder")


def test_params_out_in_a_missing_folder(tmp_path, capsys):
    _one_line_error(capsys, ["params", "--out", str(tmp_path / "no" / "p.toml")], "params",
                    str(tmp_path / "no"))


def test_bad_option_is_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["demo", "--controler", "pi"])
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.strip().splitlines() == [err.strip()]
    assert err.startswith("clutch-gym demo: ") and "--controler" in err


@pytest.mark.parametrize("command", ["train", "benchmark", "convert-policy", "dataset"])
def test_delegated_commands_bad_option_is_one_line(command, capsys):
    """The commands that parse their own arguments printed argparse's usage + error."""
    with pytest.raises(SystemExit) as exc:
        cli.main([command, "--bogus-option"])
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.strip().splitlines() == [err.strip()]
    assert err.startswith(f"clutch-gym {command}: ") and "--help" in err


def test_bad_choice_is_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["demo", "--controller", "lqr"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and len(err.strip().splitlines()) == 1
    assert "lqr" in err


def test_bugs_keep_their_traceback(tmp_path):
    """Only the project's user errors are caught: another exception propagates."""
    with mock.patch.object(cli, "demo", side_effect=ZeroDivisionError("bug")), \
            pytest.raises(ZeroDivisionError):
        cli.main(["demo", "--out", str(tmp_path / "o")])
    with mock.patch.object(cli, "demo", side_effect=ValueError("plain ValueError")), \
            pytest.raises(ValueError):
        cli.main(["demo", "--out", str(tmp_path / "o")])


def test_user_error_from_a_subprocess_has_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[engine]\nidle_speed_rad_s = 'fast'\n")
    exe = Path(sys.executable).with_name("clutch-gym")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "clutch_gym.cli"]
    run = subprocess.run([*cmd, "demo", "--params", str(bad), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 2
    assert "Traceback" not in run.stderr
    assert run.stderr.strip().splitlines() == [run.stderr.strip()]
    assert run.stderr.startswith("clutch-gym demo: ") and "idle_speed_rad_s" in run.stderr

"""The diagnosis under abuse (issue 11): a kill mid-run, paths out of the recordings folder,
non-UTF-8 sidecars, a file as --out, too-short recordings, signals without excitation, and
a long recording cut to its excited events."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from clutch_gym.cli import main as cli_main
from clutch_gym.diagnose import diagnose
from clutch_gym.diagnose import segments as S
from clutch_gym.diagnose.output import MARKER, OutputFolder
from clutch_gym.diagnose.synth import synthesize
from clutch_gym.diagnose.synth.long import long_drive
from clutch_gym.recordings import Recording, write_recording


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("small") / "rec"
    synthesize(root, effects=(), seed=401, n_launch=2, n_upshift=1)
    return root


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _run_ids(out: Path) -> set[str]:
    """The run id every file of an output folder names (one, if the set is consistent)."""
    ids = {json.loads((out / "diagnosis.json").read_text())["run_id"]}
    ids.add((out / MARKER).read_text().split("=")[1].strip())
    for name in ("fitted_params.toml", "report.md"):
        text = (out / name).read_text()
        line = next(ln for ln in text.splitlines() if "un id: " in ln or "run_id: " in ln)
        ids.add(line.split(": ")[1].strip())
    return ids


def _leftovers(out: Path) -> list[str]:
    return [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def _cli(args: list[str], capsys) -> tuple[int, str]:
    rc = cli_main(args)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


# ---- a kill leaves one run's complete set ---------------------------------------------


def test_kill_during_diagnose_leaves_one_complete_set(small, tmp_path):
    out = tmp_path / "out"
    first = diagnose(small, out, progress=False, plots=False)
    assert _run_ids(out) == {first["run_id"]}
    # a second run (with figures: the writing takes a while) killed while it writes its set
    proc = subprocess.Popen([sys.executable, "-m", "clutch_gym.cli", "diagnose", str(small),
                             "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed = False
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        staged = [p for p in tmp_path.iterdir() if p.name.startswith(".out.diagnose-")]
        if staged and (staged[0] / "fitted_params.toml").exists():
            os.kill(proc.pid, signal.SIGKILL)
            killed = True
            break
        time.sleep(0.002)
    proc.wait()
    assert killed, "the run ended before it could be killed while writing"
    assert _run_ids(out) == {first["run_id"]}          # the previous set, whole
    assert _leftovers(out)                             # its staging folder is left behind
    third = diagnose(small, out, progress=False, plots=False)
    assert third["run_id"] != first["run_id"]
    assert _run_ids(out) == {third["run_id"]}
    assert not (out / "residuals.png").exists()        # nothing of an earlier set remains
    assert _leftovers(out) == []                       # the dead run's folder was removed


def test_a_swap_killed_half_way_is_recovered(tmp_path):
    """The fallback swap's one non-atomic instant: previous set renamed aside, new one not
    yet in place. The next run puts the previous set back before it starts."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    aside = tmp_path / f".out.diagnose-{dead.pid}-0123abcd.old"
    aside.mkdir()
    (aside / MARKER).write_text("run_id = old\n")
    (aside / "diagnosis.json").write_text('{"run_id": "old"}')
    stale = tmp_path / f".out.diagnose-{dead.pid}-4567abcd.tmp"
    stale.mkdir()
    (stale / "diagnosis.json").write_text("{")
    OutputFolder(tmp_path / "out").check()
    assert json.loads((tmp_path / "out" / "diagnosis.json").read_text())["run_id"] == "old"
    assert not aside.exists() and not stale.exists()


# ---- confinement ----------------------------------------------------------------------


@pytest.mark.parametrize("how", ["dotdot", "absolute", "symlink"])
def test_params_outside_the_recordings_folder_is_refused(small, tmp_path, capsys, how):
    rec = _copy(small, tmp_path / "rec")
    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "car.toml").write_text("[vehicle]\nmass_kg = 1777.0\n")
    target = {"dotdot": "../shared/car.toml", "absolute": str(shared / "car.toml"),
              "symlink": "car_link.toml"}[how]
    (rec / "car_link.toml").symlink_to(shared / "car.toml")
    side = next(rec.glob("launch_*.toml"))
    side.write_text(side.read_text().replace('params = "vehicle.toml"',
                                             f'params = "{target}"'))
    out = tmp_path / "out"
    rc, err = _cli(["diagnose", str(rec), "--out", str(out), "--quiet"], capsys)
    assert rc == 2 and "params" in err and side.name in err
    assert not out.exists()
    if how == "absolute":
        return
    # named as a parameter root, the folder is admitted, and its file is the one used
    assert cli_main(["diagnose", str(rec), "--out", str(out), "--quiet", "--no-plots",
                     "--params-root", str(shared)]) == 0


def test_symlinked_recording_out_of_the_folder_is_refused(small, tmp_path, capsys):
    rec = tmp_path / "rec"
    rec.mkdir()
    src = next(small.glob("launch_*.csv"))
    (rec / src.name).symlink_to(src)
    shutil.copy(src.with_suffix(".toml"), rec)
    shutil.copy(small / "vehicle.toml", rec)
    rc, err = _cli(["diagnose", str(rec), "--out", str(tmp_path / "out"), "--quiet"], capsys)
    assert rc == 2 and "symlink to a file outside" in err


# ---- clean errors, exit code 2 ----------------------------------------------------------


def test_non_utf8_sidecar_is_exit_2(small, tmp_path, capsys):
    rec = _copy(small, tmp_path / "rec")
    side = next(rec.glob("upshift_*.toml"))
    side.write_bytes(side.read_bytes().replace(b'manoeuvre = "upshift"',
                                               b'manoeuvre = "mont\xe9e"'))
    rc, err = _cli(["diagnose", str(rec), "--out", str(tmp_path / "out"), "--quiet"], capsys)
    assert rc == 2 and side.name in err and "not UTF-8" in err
    assert "\\xe9" not in err


def test_out_pointing_at_a_file_is_exit_2(small, tmp_path, capsys):
    target = tmp_path / "notes.txt"
    target.write_text("keep me")
    rc, err = _cli(["diagnose", str(small), "--out", str(target), "--quiet"], capsys)
    assert rc == 2 and "is a file" in err
    assert target.read_text() == "keep me"
    # a folder with other content is not replaced as a whole either
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "thesis.tex").write_text("x")
    rc, err = _cli(["diagnose", str(small), "--out", str(folder), "--quiet"], capsys)
    assert rc == 2 and "thesis.tex" in err and (folder / "thesis.tex").exists()


def _constant(name: str, n: int, **values) -> Recording:
    cols = {"t_s": 0.01 * np.arange(n), "omega_e_rad_s": np.full(n, 90.0),
            "omega_c_rad_s": np.full(n, 0.0), "T_e_Nm": np.full(n, 4.0),
            "x_to_mm": np.full(n, 2.0), "gear": np.ones(n, np.int64)}
    cols.update(values)
    return Recording(name=name, path=None, **cols)


def test_short_recording_is_skipped_by_name(small, tmp_path, capsys):
    rec = _copy(small, tmp_path / "rec")
    write_recording(_constant("tiny", 4), rec / "tiny.csv")
    out = tmp_path / "out"
    result = diagnose(rec, out, progress=False, plots=False)
    assert any("tiny: 4 samples" in w for w in result["warnings"])
    assert "tiny" not in result["recordings"]["train"] + result["recordings"]["heldout"]
    only = tmp_path / "only"
    only.mkdir()
    for i, n in enumerate((2, 3, 5)):
        write_recording(_constant(f"short{i}", n), only / f"short{i}.csv")
    rc, err = _cli(["diagnose", str(only), "--out", str(tmp_path / "o2"), "--quiet"], capsys)
    assert rc == 2 and "short0: 2 samples" in err and "short2: 5 samples" in err


def test_signals_without_excitation_cannot_tell(tmp_path):
    rec = tmp_path / "rec"
    rec.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):   # engine idling, vehicle at rest, clutch open; constant, or noise only
        we = np.full(400, 85.0) if i else np.round(85.0 + rng.normal(0, 0.3, 400), 1)
        write_recording(_constant(f"idle{i}", 400, omega_e_rad_s=we), rec / f"idle{i}.csv")
    result = diagnose(rec, tmp_path / "out", progress=False, plots=False)
    assert result["verdict"] == "insufficient_excitation"
    assert result["accepted"] == [] and result["nrmse"]["heldout_after"] is None
    saved = json.loads((tmp_path / "out" / "diagnosis.json").read_text())
    assert saved["verdict"] == "insufficient_excitation" and "cannot tell" in saved["why"]
    assert _run_ids(tmp_path / "out") == {result["run_id"]}


# ---- long recordings ------------------------------------------------------------------


def test_long_recording_is_cut_to_its_excited_events(tmp_path):
    path = long_drive(tmp_path / "rec" / "day.parquet", 20_000, seed=3, n_launch=2,
                      n_upshift=2, idle_s=20.0)
    # a budget below the events' total: a subset, spread over the kinds, is used
    result = diagnose(path.parent, tmp_path / "out", progress=False, plots=False,
                      long_budget=5000)
    info = result["recordings"]["long"]["day"]
    assert info["samples"] == 20_000 and info["events"] >= 6
    assert info["event_samples"] < 0.6 * info["samples"]     # the idling is not replayed
    assert 0 < info["used_samples"] <= 5000 < info["event_samples"]
    used = result["recordings"]["train"] + result["recordings"]["heldout"]
    assert sorted(used) == sorted(u["name"] for u in info["used"])
    assert {u["kind"] for u in info["used"]} == {"launch", "shift"}
    assert result["verdict"] != "insufficient_excitation"
    assert result["nrmse"]["heldout_before"] < 0.05           # the joins replay cleanly


def test_event_detection_on_a_constructed_log():
    n = 3000
    we = np.full(n, 85.0)
    wc = np.zeros(n)
    x = np.full(n, 2.0)
    gear = np.ones(n, np.int64)
    # a slip phase with the clutch closed at 10-12 s, a gear change at 20 s
    x[1000:1200] = 8.0
    wc[1000:1200] = np.linspace(0, 60, 200)
    gear[2000:] = 2
    rec = _constant("log", n, omega_e_rad_s=we, omega_c_rad_s=wc, x_to_mm=x, gear=gear)
    rec.validate()
    wid, excited = S.excited_windows(rec, 0.5)
    starts = [float(rec.t_s[np.argmax(wid == w)]) for w in np.flatnonzero(excited)]
    assert min(starts) >= 9.5 and max(starts) <= 20.5 and excited.sum() <= 8
    evs = S.events(rec, 0.5)
    assert [e.kind for e in evs] == ["launch", "shift"]
    assert evs[0].start <= 1000 < 1200 <= evs[0].stop

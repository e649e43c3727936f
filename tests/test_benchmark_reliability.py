"""Issue 11 fault tests of the benchmark as users run it (separate processes): two
benchmarks on one --out, and a benchmark killed with its workers running."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from clutch_gym.eval import benchmark as B

REPO_ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="reads /proc to find the worker processes")


def _benchmark(out: Path, *args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "clutch_gym.eval.benchmark", "--out", str(out),
         "--controllers", "pi", "--theta-cm", "80", "--no-plots", *args],
        cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(condition, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except (FileNotFoundError, ProcessLookupError):
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


def test_two_benchmarks_on_one_folder(tmp_path):
    """The second gets exit code 2 and a message naming the folder and the first's pid;
    the first finishes with every one of its rows."""
    seeds = 60
    first = _benchmark(tmp_path, "--seeds", str(seeds), "--backend", "serial")
    lock = tmp_path / B.LOCK_NAME
    try:
        _wait_for(lambda: lock.exists() and lock.read_text().strip() == str(first.pid), 120,
                  "the first benchmark to take the lock")
        second = _benchmark(tmp_path, "--seeds", "2", "--backend", "serial")
        _, err = second.communicate(timeout=120)
        overlapped = first.poll() is None
        out, first_err = first.communicate(timeout=300)
    finally:
        first.kill()
    assert overlapped, "the first benchmark ended before the second tried: make it longer"
    assert second.returncode == 2, err
    assert str(tmp_path) in err and f"pid {first.pid}" in err
    assert first.returncode == 0, first_err
    rows = B.read_csv(tmp_path / "benchmark.csv")
    assert sorted(r["seed"] for r in rows) == list(range(seeds))
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_workers_die_with_a_killed_benchmark(tmp_path):
    """SIGKILL the benchmark while its two pool workers run episodes: no worker survives
    (they used to block on the task queue forever)."""
    parent = _benchmark(tmp_path, "--seeds", "200", "--backend", "process", "--workers", "2")
    try:
        _wait_for(lambda: (tmp_path / "benchmark.csv").exists(), 120, "a finished row")
        workers = [c for c in _children(parent.pid)
                   if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]
        assert len(workers) == 2
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=30)
        end = time.monotonic() + 15
        while time.monotonic() < end and any(_alive(w) for w in workers):
            time.sleep(0.1)
        survivors = [w for w in workers if _alive(w)]
    finally:
        parent.kill()
    for w in survivors:  # do not leave them behind if the test fails
        os.kill(w, signal.SIGKILL)
    assert not survivors, f"workers {survivors} outlived the killed benchmark"


# ---- output files beside the benchmark: clutch-gym params --out ----------------------------
def _params_cli(out, capsys):
    from clutch_gym.cli import main

    rc = main(["params", "--out", str(out)])
    return rc, capsys.readouterr()


def test_params_out_to_a_directory_or_missing_folder_is_a_clean_error(tmp_path, capsys):
    """A directory (it used to leave DIR.tmp beside it and a traceback), a folder that does
    not exist and a path under a file: exit 2 with the path named, nothing left behind."""
    target = tmp_path / "existing_dir"
    target.mkdir()
    (tmp_path / "a_file").write_text("x")
    for out in (target, tmp_path / "no" / "such" / "params.toml", tmp_path / "a_file" / "p.toml"):
        rc, captured = _params_cli(out, capsys)
        assert rc == 2, (out, captured)
        assert str(out) in captured.err and "Traceback" not in captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "existing_dir"]
    assert not list(target.iterdir())
    rc, captured = _params_cli(tmp_path / "params.toml", capsys)
    assert rc == 0 and (tmp_path / "params.toml").read_text().startswith("# clutch-gym")
    from clutch_gym.params import ClutchParams

    assert ClutchParams.from_toml(tmp_path / "params.toml") == ClutchParams()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "existing_dir",
                                                          "params.toml"]

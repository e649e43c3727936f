"""The benchmark harness on a tiny grid: columns, summary, resume, pool == serial."""

import csv
import shutil

import pytest

from clutch_gym.eval import benchmark as B

SPECS = ["pi", "mpc_paper"]


@pytest.fixture(scope="module")
def serial_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_serial")
    rows = B.benchmark(out, SPECS, [0], theta_cm=(80.0, 350.0), backend="serial",
                       progress=False, plots=False)
    return out, rows


def test_csv_has_every_column_and_row(serial_rows):
    out, rows = serial_rows
    with open(out / "benchmark.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == B.CSV_COLUMNS
        lines = list(reader)
    assert len(lines) == len(rows) == 4
    assert {(r["controller"], r["theta_cm"]) for r in lines} == {
        ("pi", "80.0"), ("pi", "350.0"), ("mpc_paper", "80.0"), ("mpc_paper", "350.0")}
    mpc_hot = next(r for r in rows if r["controller"] == "mpc_paper" and r["theta_cm"] == 350)
    assert mpc_hot["launch_engaged"] is False and mpc_hot["launch_time_s"] is None
    assert mpc_hot["theta_cs"] == 250.0
    md = (out / "benchmark.md").read_text()
    assert "| mpc_paper | 2 |" in md and "| pi | 2 |" in md
    assert not list(out.glob("*.tmp"))


def test_resume_skips_finished_rows(serial_rows, monkeypatch, tmp_path):
    # its own folder: the module's serial run stays as it was for the other tests (issue 11:
    # resuming into the shared folder made test_csv_has_every_column_and_row order-dependent)
    out = tmp_path / "resume"
    out.mkdir()
    shutil.copy(serial_rows[0] / "benchmark.csv", out / "benchmark.csv")
    calls = []
    original = B.run_one

    def counting(*args, **kwargs):
        calls.append(args)
        return original(*args, **kwargs)

    monkeypatch.setattr(B, "run_one", counting)
    again = B.run_grid(out, SPECS, [0, 1], theta_cm=(80.0, 350.0), backend="serial",
                       resume=True, progress=False)
    assert len(calls) == 4 and all(args[2] == 1 for args in calls)  # only seed 1 ran
    assert len(again) == 8
    assert len(B.read_csv(serial_rows[0] / "benchmark.csv")) == 4  # the shared run untouched


def test_resume_drops_hand_duplicated_rows(serial_rows, tmp_path, capsys, monkeypatch):
    """Rows with the same key (a line pasted twice, a row of another run appended) keep
    one, the first, and the message says how many went."""
    out = tmp_path / "dup"
    out.mkdir()
    lines = (serial_rows[0] / "benchmark.csv").read_text().splitlines()
    header, body = lines[0], lines[1:]
    (out / "benchmark.csv").write_text("\n".join([header, *body, body[0], body[2], body[0]])
                                       + "\n")
    monkeypatch.setattr(B, "run_one", lambda *a, **k: pytest.fail("nothing is missing"))
    rows = B.run_grid(out, SPECS, [0], theta_cm=(80.0, 350.0), backend="serial",
                      resume=True, progress=False)
    assert len(rows) == 4 and len({B._key(r) for r in rows}) == 4
    err = capsys.readouterr().err
    assert "dropped 3 duplicate row(s)" in err and "controller=" in err
    assert str(out / "benchmark.csv") in err
    assert len(B.read_csv(out / "benchmark.csv")) == 4  # and the file is clean again


def test_second_writer_is_refused_with_the_folder_and_pid(tmp_path, capsys):
    import os

    with B.output_lock(tmp_path):
        with pytest.raises(B.OutputFolderBusy, match=f"{tmp_path}.*pid {os.getpid()}"):
            B.run_grid(tmp_path, ["pi"], [0], theta_cm=(80.0,), backend="serial",
                       progress=False)
        rc = B.main(["--out", str(tmp_path), "--controllers", "pi", "--seeds", "1",
                     "--theta-cm", "80", "--backend", "serial", "--no-plots"])
        assert rc == 2
        err = capsys.readouterr().err
        assert str(tmp_path) in err and f"pid {os.getpid()}" in err
    assert not (tmp_path / "benchmark.csv").exists()
    with B.output_lock(tmp_path):  # released when the holder lets go
        pass


def test_atomic_writes_use_unique_temp_names(tmp_path, monkeypatch):
    """A leftover (or another writer's) 'benchmark.csv.tmp' cannot collide with this
    write, and a failed write leaves no temp behind."""
    (tmp_path / "benchmark.csv.tmp").mkdir()  # the old fixed temp name, blocked
    B.write_csv(tmp_path / "benchmark.csv", [])
    assert B.read_csv(tmp_path / "benchmark.csv") == []
    names = set()
    real = B.os.replace

    def record(src, dst):
        names.add(str(src))
        real(src, dst)

    monkeypatch.setattr(B.os, "replace", record)
    B.atomic_write_text(tmp_path / "a.md", "one")
    B.atomic_write_text(tmp_path / "a.md", "two")
    assert len(names) == 2 and (tmp_path / "a.md").read_text() == "two"

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(B.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        B.atomic_write_text(tmp_path / "a.md", "three")
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a.md", "benchmark.csv",
                                                          "benchmark.csv.tmp"]


def test_process_pool_matches_serial(serial_rows, tmp_path):
    _, rows = serial_rows
    pooled = B.run_grid(tmp_path, SPECS, [0], theta_cm=(80.0, 350.0), backend="process",
                        workers=2, progress=False)

    def strip(rs):
        return sorted(({k: v for k, v in r.items() if k not in B.TIMING_COLUMNS} for r in rs),
                      key=B._key)

    assert strip(pooled) == strip(rows)


def test_paired_cushion_temperatures():
    assert B.paired_theta_cs(80.0) == 80.0 and B.paired_theta_cs(275.0) == 213.0
    assert 110.0 < B.paired_theta_cs(200.0) < 213.0


def test_unknown_controller_is_rejected():
    with pytest.raises(ValueError, match="unknown controller"):
        B.make_controller("lqr")


def test_ray_backend_runs_a_tiny_grid(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, ignore_reinit_error=True)
    try:
        rows = B.run_grid(tmp_path, ["pi"], [0], theta_cm=(80.0,), backend="ray",
                          progress=False)
    finally:
        ray.shutdown()
    assert len(rows) == 1 and rows[0]["controller"] == "pi"


def test_both_fidelities_and_an_old_csv(serial_rows, tmp_path):
    """--fidelity both: one row per fidelity, labelled in the summary; the MPC keeps its
    rigid model and rings on the compliant plant (shuffle far above the PI's). A CSV written
    before the fidelity columns existed resumes as paper-fidelity rows."""
    rows = B.benchmark(tmp_path, ["pi", "mpc_paper"], [0], theta_cm=(80.0,),
                       backend="serial", progress=False, plots=False,
                       fidelities=B.FIDELITIES)
    assert sorted((r["controller"], r["fidelity"]) for r in rows) == [
        ("mpc_paper", "paper"), ("mpc_paper", "vehicle"), ("pi", "paper"), ("pi", "vehicle")]
    by = {(r["controller"], r["fidelity"]): r for r in rows}
    assert by[("mpc_paper", "vehicle")]["shuffle_m_s2"] > 3 * by[("pi", "vehicle")]["shuffle_m_s2"]
    md = (tmp_path / "benchmark.md").read_text()
    assert "| mpc_paper (vehicle) | 1 |" in md and "| pi (paper) | 1 |" in md
    old = tmp_path / "old"
    old.mkdir()
    legacy = [c for c in B.CSV_COLUMNS if c not in B.OPTIONAL_COLUMNS]
    src = serial_rows[0] / "benchmark.csv"
    with open(src, newline="") as fh, open(old / "benchmark.csv", "w", newline="") as dst:
        reader = csv.DictReader(fh)
        writer = csv.DictWriter(dst, fieldnames=legacy, lineterminator="\n")
        writer.writeheader()
        n = 0
        for r in reader:
            writer.writerow({k: r[k] for k in legacy})
            n += 1
    back = B.read_csv(old / "benchmark.csv")
    assert {r["fidelity"] for r in back} == {"paper"} and len(back) == n > 0
    with pytest.raises(ValueError, match="fidelity"):
        B.benchmark(tmp_path, ["pi"], [0], theta_cm=(80.0,), backend="serial",
                    progress=False, plots=False, fidelities=("rigid",))

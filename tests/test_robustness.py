"""The robustness matrix (issue 13): ``clutch-gym benchmark --matrix``."""

from __future__ import annotations

import csv

import pytest

from clutch_gym.eval import benchmark as B
from clutch_gym.eval import robustness as R

ARGS = ["--matrix", "--matrix-levels", "quick", "--controllers", "pi,mpc_paper", "--seeds",
        "1", "--manoeuvre", "launch", "--backend", "serial"]


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("matrix")
    assert B.main(["--out", str(out), *ARGS]) == 0
    return out


def test_quick_matrix_writes_every_row_and_column(quick):
    with open(quick / R.ROBUSTNESS_CSV, newline="") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == R.ROBUSTNESS_COLUMNS
        raw = list(reader)
    # paper: nominal + 2 masses; vehicle: also 2 dead times; x 2 controllers x 2 temperatures
    assert len(raw) == 2 * (3 + 5) * 2
    rows = R.read_matrix(quick / R.ROBUSTNESS_CSV)
    assert {(r["factor"], r["level"]) for r in rows if r["fidelity"] == "paper"} == {
        ("nominal", None), ("mass_kg", 1040.0), ("mass_kg", 1560.0)}
    assert {(r["factor"], r["level"]) for r in rows if r["fidelity"] == "vehicle"} == {
        ("nominal", None), ("mass_kg", 1040.0), ("mass_kg", 1560.0), ("dead_time_ms", 0.0),
        ("dead_time_ms", 40.0)}
    assert {r["theta_cm"] for r in rows} == {80.0, 350.0}
    assert {r["manoeuvre"] for r in rows} == {"launch"}
    assert len({R.key(r) for r in rows}) == len(rows)
    heavy = [r for r in rows if r["factor"] == "mass_kg" and r["level"] == 1560.0]
    assert {r["mass_kg"] for r in heavy} == {1560.0}  # the row records the plant it ran
    assert all(r["launch_engaged"] is not None and r["jerk_rms_m_s3"] is not None
               for r in rows)


def _one(rows, **match):
    found = [r for r in rows if all(r[k] == v for k, v in match.items())]
    assert len(found) == 1, match
    return found[0]


def test_factors_reach_the_plant(quick):
    rows = R.read_matrix(quick / R.ROBUSTNESS_CSV)
    common = {"controller": "mpc_paper", "fidelity": "paper", "theta_cm": 80.0}
    light = _one(rows, factor="mass_kg", level=1040.0, **common)
    heavy = _one(rows, factor="mass_kg", level=1560.0, **common)
    assert light["launch_engaged"] and heavy["launch_engaged"]
    assert heavy["launch_time_s"] > light["launch_time_s"] + 0.1  # same controller, heavier car
    common["fidelity"] = "vehicle"
    fast = _one(rows, factor="dead_time_ms", level=0.0, **common)
    slow = _one(rows, factor="dead_time_ms", level=40.0, **common)
    assert slow["jerk_rms_m_s3"] > 1.5 * fast["jerk_rms_m_s3"]  # a later actuator jerks more
    assert slow["launch_time_s"] != fast["launch_time_s"]


def test_controller_is_built_for_the_nominal_car(monkeypatch):
    """The plant gets the variant, the model-based controller the nominal car."""
    from clutch_gym.params import ClutchParams

    seen = []
    real = B.make_controller

    def spy(spec, params=None, *a, **k):
        seen.append(params)
        return real(spec, params, *a, **k)

    monkeypatch.setattr(B, "make_controller", spy)
    row = R.run_variant("pi", 80.0, 0, "paper", "mass_kg", 1560.0, "launch")
    assert row["mass_kg"] == 1560.0 and row["factor"] == "mass_kg" and row["level"] == 1560.0
    assert seen == [ClutchParams()]


def test_markdown_has_heat_maps_and_worst_cases(quick):
    md = (quick / "benchmark.md").read_text()
    assert "# Robustness matrix" in md
    for title, _ in R.HEAT_METRICS.values():
        assert f"## {title}" in md
    header = "| controller | nominal | mass_kg=1040 | mass_kg=1560 | dead_time_ms=0 | " \
             "dead_time_ms=40 |"
    assert md.count(header) == len(R.HEAT_METRICS)
    assert "| pi (paper) | 1 | 1 | 1 | - | - |" in md  # engaged; no dead time on paper
    worst = md.split("## Worst case per controller", 1)[1]
    lines = [ln for ln in worst.splitlines() if ln.startswith("| ") and "(" in ln]
    assert len(lines) == 4 * len(R.HEAT_METRICS)
    assert any("| mpc_paper (vehicle) | jerk_rms_m_s3 |" in ln and "dead_time_ms=40" in ln
               for ln in lines)
    for metric in R.HEAT_METRICS:
        assert (quick / f"robustness_{metric}.png").stat().st_size > 1000


def test_worst_case_picks_the_worst_cell():
    base = {"controller": "c", "fidelity": "paper", "manoeuvre": "launch", "seed": 0,
            "launch_engaged": True, "upshift_engaged": False, "stalled": False,
            "jerk_rms_m_s3": 1.0, "shuffle_m_s2": 0.1, "launch_time_s": 2.0}
    rows = [{**base, "factor": "nominal", "level": None, "theta_cm": 80.0},
            {**base, "factor": "mass_kg", "level": 1560.0, "theta_cm": 350.0,
             "launch_time_s": 3.0, "stalled": True},
            {**base, "factor": "mass_kg", "level": 1040.0, "theta_cm": 80.0,
             "jerk_rms_m_s3": 5.0, "launch_engaged": False, "launch_time_s": None}]
    worst = {w["metric"]: w for w in R.worst_cases(rows)}
    assert (worst["launch_time_s"]["level"], worst["launch_time_s"]["theta_cm"]) == \
        (1560.0, 350.0)
    assert worst["jerk_rms_m_s3"]["level"] == 1040.0 and worst["jerk_rms_m_s3"]["nominal"] == 1
    assert worst["engaged"]["value"] == 0.0 and worst["engaged"]["level"] == 1040.0
    assert worst["stalled"]["value"] == 1.0 and worst["stalled"]["level"] == 1560.0
    assert worst["shuffle_m_s2"]["factor"] == "nominal"  # a tie: the nominal cell


def test_resume_runs_only_the_missing_rows(quick, tmp_path, monkeypatch):
    out = tmp_path / "again"
    out.mkdir()
    lines = (quick / R.ROBUSTNESS_CSV).read_text().splitlines()
    (out / R.ROBUSTNESS_CSV).write_text("\n".join(lines[:-3] + [lines[1]]) + "\n")
    calls = []
    real = R.run_variant
    monkeypatch.setattr(R, "run_variant", lambda *a: calls.append(a) or real(*a))
    assert B.main(["--out", str(out), *ARGS, "--resume", "--no-plots"]) == 0
    assert len(calls) == 3
    assert len(R.read_matrix(out / R.ROBUSTNESS_CSV)) == len(lines) - 1
    assert not list(out.glob("*.png"))


@pytest.mark.parametrize("levels, words", [
    ({"mass_kg": (1300.0, -5.0)}, "mass_kg=-5"),
    ({"dead_time_ms": (200.0,)}, "dead_time_ms=200"),
    ({"friction_scale": (0.0,)}, "friction_scale=0"),
    ({"grade_pct": (40.0,)}, "grade_pct=40"),
    ({"torque_lag_ms": (float("nan"),)}, "torque_lag_ms"),
    ({"noise_rad_s": (-1.0,)}, "noise_rad_s=-1"),
    ({"wind_m_s": (3.0,)}, "wind_m_s"),
])
def test_bad_factor_values_are_refused_by_name(levels, words, tmp_path, monkeypatch):
    monkeypatch.setattr(R, "run_variant", lambda *a: pytest.fail("a row ran"))
    with pytest.raises(R.MatrixError, match=words):
        R.robustness(tmp_path, ["pi"], levels=levels, backend="serial", progress=False)
    assert not (tmp_path / R.ROBUSTNESS_CSV).exists()


def test_cli_errors_are_one_line_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(R.MATRIX_LEVELS, "quick", {"factors": {"dead_time_ms": (90.0, 400.0)},
                                                   "theta_cm": (80.0,)})
    rc = B.main(["--out", str(tmp_path), *ARGS])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "dead_time_ms=400" in err and "actuator.dead_time_s" in err
    assert not (tmp_path / R.ROBUSTNESS_CSV).exists()


def test_full_design_size():
    """The full matrix: 4 off-nominal levels of 6 factors (2 on the vehicle plant only) x 8
    temperatures: per controller and seed 8 x (1 + 16) paper + 8 x (1 + 24) vehicle runs."""
    preset = R.MATRIX_LEVELS["full"]
    levels = R.check_levels(preset["factors"])
    jobs = R.matrix_jobs(["a", "b", "c", "d", "e"], [0], preset["theta_cm"], B.FIDELITIES,
                         levels, "launch_upshift", False, None)
    assert len(jobs) == 5 * 8 * (17 + 25)
    nominal = {f: R.FACTORS[f].nominal() for f in levels}
    assert nominal["mass_kg"] == 1300.0 and min(levels["mass_kg"]) == 0.8 * 1300.0
    assert max(levels["grade_pct"]) == 8.0 and max(levels["noise_rad_s"]) == 1.0
    assert max(levels["dead_time_ms"]) == 40.0 and min(levels["dead_time_ms"]) == 0.0
    assert min(levels["friction_scale"]) == 0.85 and max(levels["friction_scale"]) == 1.15

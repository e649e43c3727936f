"""The paper-reproduction command: files, JSON shape and targets table."""

import json

import pytest

from clutch_gym.eval.paper import check_targets, reproduce

REQUIRED = {"controller", "theta_cm", "theta_cs", "launch_engaged", "launch_time_s",
            "upshift_engaged", "upshift_time_s", "min_omega_e_rad_s", "jerk_peak_m_s3",
            "constraint_violations"}


@pytest.fixture(scope="module")
def paper_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    reproduce(out, progress=False)
    return out


def test_paper_json_shape(paper_dir):
    data = json.loads((paper_dir / "paper_results.json").read_text())
    runs = data["runs"]
    assert len(runs) == 8
    assert {r["controller"] for r in runs} == {"mpc_paper", "mpc_thermal"}
    assert {(r["theta_cm"], r["theta_cs"]) for r in runs} == {
        (80.0, 80.0), (144.0, 110.0), (275.0, 213.0), (350.0, 250.0)}
    for r in runs:
        assert REQUIRED <= set(r)
        # null exactly where not engaged
        assert (r["launch_time_s"] is None) == (not r["launch_engaged"])
        assert (r["upshift_time_s"] is None) == (not r["upshift_engaged"])
        assert isinstance(r["constraint_violations"], int)
    assert not list(paper_dir.glob("*.tmp*"))


def test_paper_outputs_and_targets(paper_dir):
    md = (paper_dir / "paper_results.md").read_text()
    assert "| mpc_paper | 80 | 80 |" in md and "## Targets" in md
    for name in ("fig4_clutch_torque", "fig6_speeds_80_80", "fig7_xto_80_80",
                 "fig8_speeds_275_213", "fig9_xto_275_213", "fig10_vehicle_275_213",
                 "fig11_speeds_350_250", "thermal_vs_paper_350_250"):
        png = paper_dir / f"{name}.png"
        assert png.stat().st_size > 10_000, name
    rows = json.loads((paper_dir / "paper_results.json").read_text())["runs"]
    results = check_targets(rows)
    assert len(results) == 5
    assert all(met for _, met, _ in results), results


def test_paper_sensitivity_section(paper_dir):
    """Issue 10: per assumed quantity and conclusion, the range over which it holds; every
    conclusion holds at the nominal values (the reproduction), and the known fragility shows:
    the hot launch is faster only with enough kiss-point expansion, and no engagement at
    (350, 250) needs a deep fade."""
    from clutch_gym.eval.paper import CONCLUSIONS, SENSITIVITY_PARAMETERS

    data = json.loads((paper_dir / "paper_results.json").read_text())
    assert "scenario.launch_lock_time_s" in data["calibrated"]
    sens = data["sensitivity"]
    assert len(sens) == len(SENSITIVITY_PARAMETERS) * len(CONCLUSIONS)
    for r in sens:
        assert {"parameter", "nominal", "range_tested", "conclusion", "holds_from",
                "holds_to"} <= set(r)
        assert r["holds_at_nominal"], r
        assert r["holds_from"] <= r["nominal"] <= r["holds_to"]
        assert r["range_tested"][0] <= r["holds_from"] and r["holds_to"] <= r["range_tested"][1]
    by = {(r["parameter"], r["conclusion"]): r for r in sens}
    expansion = by[("cushion.expansion_mm_per_K", "hot_launch_faster")]
    assert expansion["holds_from"] > 0.0          # without expansion the hot launch is slower
    fade = by[("friction.fade_factor at 350 C", "no_engagement_350_250")]
    assert fade["holds_to"] < 0.9                 # a mild fade engages
    md = (paper_dir / "paper_results.md").read_text()
    assert "## Sensitivity of the conclusions" in md and "calibrated, not predicted" in md

"""The diagnosis tool: module recovery, null case, bad input and the scorer (the concealed
effects end to end: test_diagnose_end_to_end_*.py)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import clutch_gym  # noqa: F401
from clutch_gym.cli import main as cli_main
from clutch_gym.diagnose import diagnose
from clutch_gym.diagnose import fit as F
from clutch_gym.diagnose import library as Lib
from clutch_gym.diagnose import nuisance as NU
from clutch_gym.diagnose.data import LOCKED, prepare
from clutch_gym.diagnose.evaluate import SUITE, suite, summarise
from clutch_gym.diagnose.pipeline import align_inputs
from clutch_gym.diagnose.synth import synthesize
from clutch_gym.params import ClutchParams, pack
from clutch_gym.recordings import read_folder

# true values for each module's self-recovery (inside the physical ranges, clearly non-null)
TRUTH = {
    # fade_shift at 60 K: at 35 K the one hot run (launch_03, 240-280 C) trades 8 K of the
    # shift against its own initial-temperature nuisance (for a single run the two are one
    # direction, which only the nuisance's prior separates)
    "fade_hinge": [0.4, 200.0], "fade_shift": [60.0], "mu_slip_gradient": [-0.008],
    "mu_slip_curve": [1.1, 0.7, 1.0], "kiss_point_offset": [0.4],
    "kiss_point_thermal": [0.2, 0.004], "cushion_softening": [1.5e-3, 120.0],
    "cushion_progressivity": [0.4],
    "drive_shaft": [1.5e4, 400.0], "actuator_lag": [0.16],
    "actuator_lag_dead_time": [0.1, 0.04, 0.2], "actuator_linkage": [0.06, 0.3],
    "engine_torque_gain_offset": [0.9, 3.0],
    "engine_torque_delay": [0.95, 0.0, 0.05], "engine_torque_lag": [0.95, 0.0, 0.1],
    "vehicle_mass": [0.2], "road_grade": [0.03],
    "clutch_speed_sensor_gain": [0.02], "engine_speed_sensor_gain": [-0.02],
    "friction_level": [0.9], "engine_inertia": [1.3], "gearbox_damping": [0.2],
}


@pytest.fixture(scope="module")
def null_recordings(tmp_path_factory):
    root = tmp_path_factory.mktemp("null") / "rec"
    synthesize(root, effects=(), seed=201, n_launch=3, n_upshift=2)
    return root


def test_every_module_has_a_truth_case():
    assert set(TRUTH) == set(Lib.BY_NAME)
    assert set(Lib.FAMILIES) <= {m.family for m in Lib.MODULES}


def _remade(null_recordings, modules, seed, drop_position=False):
    """The null recordings re-made by the replay with ``modules`` ((module, values) pairs) in
    place, 0.3 rad/s of noise on both speeds, the input alignment kept."""
    rng = np.random.default_rng(seed)
    recs = []
    for rec in read_folder(null_recordings)[0]:
        if drop_position:
            rec = dataclasses.replace(rec, x_to_mm=None)
        d = prepare(rec)
        align_inputs([d])
        pv, cv = Lib.apply_modules(d.pv, modules, d.cv)
        out = d.run(pv, cv, windowed=False)
        made = prepare(dataclasses.replace(
            rec, omega_e_rad_s=out[:, 0] + rng.normal(0, 0.3, d.n),
            omega_c_rad_s=out[:, 1] + rng.normal(0, 0.3, d.n)))
        made.cv[:] = d.cv          # the same input alignment
        recs.append(made)
    return recs


@pytest.mark.parametrize("name", sorted(TRUTH))
def test_module_recovers_its_own_parameters(null_recordings, name):
    """Recordings re-made by the replay with the module in place; the fit finds the values."""
    module = Lib.BY_NAME[name]
    truth = np.array(TRUTH[name])
    # the actuator drives the clutch only when no position sensor is logged
    recs = _remade(null_recordings, [(module, truth)], seed=5,
                   drop_position=module.needs == "x_to_ref")
    before = F.evaluate(recs, [])
    result = F.fit_module(recs, module, [])
    assert result.evaluation.total < 0.5 * before.total
    for p, got, want in zip(module.parameters, result.values, truth, strict=True):
        scale = abs(want - p.neutral) if np.isfinite(p.neutral) and want != p.neutral else abs(want)
        assert abs(got - want) <= 0.1 * scale + 0.01 * (p.hi - p.lo), (p.name, got, want)
        lo, hi = result.ci_low[module.parameters.index(p)], result.ci_high[
            module.parameters.index(p)]
        assert lo <= got <= hi


def test_the_fade_hinge_and_the_cushion_softening_are_losses():
    """Both are losses only: on stored diagnoses of three generators a fade hinge with a
    negative slope (a milder fade than the table, more torque when hot) or a cushion load
    rising with temperature was accepted only where the truth was a kiss point moving with
    temperature (thresholds.py, nineteenth change). A milder fade stays describable, as the
    table reached later (fade_shift's negative range), and so does a cushion curve that
    changes shape with temperature either way (cushion_progressivity); a real fade or
    softening the modules still recover (test_module_recovers_its_own_parameters)."""
    for name in ("fade_hinge", "cushion_softening"):
        rate = Lib.BY_NAME[name].parameters[0]
        assert rate.lo == 0.0 == rate.neutral and rate.hi > 0, name
        assert TRUTH[name][0] > 0
    assert Lib.BY_NAME["fade_shift"].parameters[0].lo < 0
    progressivity = Lib.BY_NAME["cushion_progressivity"].parameters[0]
    assert progressivity.lo < 0 < progressivity.hi


def test_null_case_is_no_significant_mismatch(tmp_path):
    rec = tmp_path / "rec"
    synthesize(rec, effects=(), seed=202)
    result = diagnose(rec, tmp_path / "out", progress=False, plots=False)
    assert result["verdict"] == "no_significant_mismatch"
    assert result["accepted"] == []
    saved = json.loads((tmp_path / "out" / "diagnosis.json").read_text())
    for key in ("verdict", "located", "ranked", "accepted", "unexplained", "nrmse"):
        assert key in saved
    assert set(saved["nrmse"]) == {"train_before", "train_after", "heldout_before",
                                   "heldout_after", "heldout_free_before",
                                   "heldout_free_after"}
    # nothing taken into the model: the free run after is the free run before
    if not saved["minor"]:
        assert saved["nrmse"]["heldout_free_after"] == saved["nrmse"]["heldout_free_before"]
    assert {r["family"] for r in saved["ranked"]} >= set(Lib.FAMILIES)
    # nothing accepted: the parameter file is the vehicle's own
    fitted = ClutchParams.from_toml(tmp_path / "out" / "fitted_params.toml")
    assert fitted == ClutchParams()


def test_bad_recording_gives_an_error_naming_file_column_and_row(null_recordings, tmp_path,
                                                                 capsys):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(null_recordings, bad)
    path = sorted(bad.glob("launch_*.csv"))[0]
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    col = header.index("omega_e_rad_s")
    cells = lines[5].split(",")
    cells[col] = "nan"
    lines[5] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    assert cli_main(["diagnose", str(bad), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert path.name in err and "omega_e_rad_s" in err and "row 5" in err
    # the same file with rpm instead of rad/s
    path.write_text(path.read_text().replace("omega_e_rad_s", "omega_e_rpm"))
    assert cli_main(["diagnose", str(bad), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "omega_e_rpm" in err and "omega_e_rad_s" in err
    assert not (tmp_path / "out" / "diagnosis.json").exists()


def test_suite_covers_the_issue_and_the_scorer_counts_right():
    kinds = [c.kind for c in SUITE]
    assert len(SUITE) >= 50
    assert kinds.count("null") >= 0.2 * len(SUITE)
    assert {"single", "two", "out_of_library", "collinear"} <= set(kinds)
    assert len({c.seed for c in SUITE}) == len(SUITE)

    def row(kind, truth, verdict, first, top3, etn=10.0, effects="x=0.6", accepted="m"):
        return {"case_id": "c", "kind": kind, "effects": effects, "truth_families": truth,
                "in_library": kind != "out_of_library", "effect_to_noise": etn,
                "verdict": verdict, "accepted": accepted, "accepted_beyond_bias": accepted,
                "ecu_gain_error": float("nan"), "first_family": first,
                "top3_families": top3, "group_families": "", "heldout_before": 1.0,
                "heldout_after": 0.5, "train_before": 1.0, "train_after": 0.5,
                "parameter_errors": "{}", "runtime_s": 1.0}

    rows = [row("null", "", "no_significant_mismatch", "", "", etn=0.0, accepted=""),
            row("null", "", "explained", "a", "a", etn=0.0),
            row("single", "a", "explained", "a", "a;b;c"),
            row("single", "b", "explained", "a", "a;b;c"),
            row("single", "c", "no_significant_mismatch", "d", "d;e;f", accepted=""),
            row("out_of_library", "", "unexplained", "", "", accepted=""),
            # "unexplained" beside an accepted in-library stand-in is a mislabel
            row("out_of_library", "", "unexplained", "a", "a")]
    s = summarise(rows)
    assert s["false_alarm_rate"] == 0.5
    assert s["detection_rate"] == pytest.approx(4 / 5)
    assert s["family_first_rate"] == pytest.approx(1 / 3)
    assert s["family_top3_rate"] == pytest.approx(2 / 3)
    assert s["out_of_library_unexplained_rate"] == 0.5
    assert s["targets"]["false_alarm_rate <= 0.05"] is False
    # a null case of a campaign with an ECU bias: naming the bias is right, anything else not
    bias_only = dict(row("null", "", "explained", "", "", etn=0.0,
                         accepted="engine_torque_gain_offset"), accepted_beyond_bias="")
    assert summarise([bias_only])["false_alarm_rate"] == 0.0
    assert summarise([bias_only])["null_no_significant_mismatch_rate"] == 0.0
    # the held-out target is judged run free (effect_to_noise's footing); a module that makes
    # either held-out NRMSE worse by > 2 % is a degradation
    strong = dict(row("single", "a", "explained", "a", "a"), heldout_before=1.0,
                  heldout_after=0.95, heldout_free_before=1.0, heldout_free_after=0.4)
    s = summarise([strong])
    assert s["heldout_nrmse_reduction_median"] == pytest.approx(0.05)
    assert s["heldout_free_nrmse_reduction_median"] == pytest.approx(0.6)
    assert s["targets"]["heldout_free_nrmse_reduction_median >= 0.30"] is True
    worse_free = dict(strong, heldout_free_after=1.05)
    assert summarise([worse_free])["heldout_degradations"] == ["c"]
    assert summarise([worse_free])["targets"]["no held-out degradation > 2 %"] is False


def test_null_battery_is_nulls_on_seeds_beyond_the_suites(capsys, tmp_path):
    from clutch_gym.diagnose.evaluate import NULL_BATTERY_SEEDS, null_battery

    cases = null_battery(6, "proving_ground")
    assert [c.kind for c in cases] == ["null"] * 6 and all(not c.effects for c in cases)
    assert [c.seed for c in cases] == list(NULL_BATTERY_SEEDS["proving_ground"][:6])
    suite_seeds = {c.seed for g in ("synth", "proving_ground") for c in suite(g)}
    assert not suite_seeds & {c.seed for g in NULL_BATTERY_SEEDS for c in null_battery(20, g)}
    # the suites' pattern of missing channels
    assert [c.temperature_channels for c in cases[:4]] == [True, True, True, False]
    assert not cases[4].position_sensor
    assert cli_main(["evaluate-diagnosis", "--out", str(tmp_path / "n"), "--nulls", "0"]) == 2
    assert "--nulls must be 1..100" in capsys.readouterr().err


def test_a_replica_is_the_suite_on_seeds_nothing_was_tuned_on(capsys, tmp_path):
    """``--replica R``: the same cases (ids, kinds, effects, channels) on new seeds, apart
    from every development, suite and null-battery seed; a folder holding another seed's
    case is refused, not silently reused."""
    from clutch_gym.diagnose.evaluate import (
        DEVELOPMENT_SEEDS,
        NULL_BATTERY_SEEDS,
        Case,
        null_battery,
        run_case,
    )

    used = set(DEVELOPMENT_SEEDS) | {s for g in NULL_BATTERY_SEEDS.values() for s in g}
    for g in ("synth", "proving_ground"):
        base, rep = suite(g), suite(g, replica=1)
        assert [(c.case_id, c.kind, c.effects, c.position_sensor, c.temperature_channels)
                for c in rep] == [(c.case_id, c.kind, c.effects, c.position_sensor,
                                   c.temperature_channels) for c in base]
        used |= {c.seed for c in base}
        assert not used & {c.seed for c in rep}
        assert {c.seed for c in rep}.isdisjoint({c.seed for c in suite(g, replica=2)})
    key_dir = tmp_path / "cases" / "00_null_none" / "recordings"
    key_dir.mkdir(parents=True)
    (key_dir / "answer_key.json").write_text('{"seed": 1000, "effects": []}')
    with pytest.raises(ValueError, match="drawn on seed 1000, this run asks for seed 11000"):
        run_case(Case("00_null_none", "null", (), 11000), tmp_path)
    out = str(tmp_path / "r")
    assert cli_main(["evaluate-diagnosis", "--out", out, "--replica", "-1"]) == 2
    assert "--replica must be >= 0" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    # the null battery re-drawn the same way: the same cases on seeds nothing else uses
    for g in ("synth", "proving_ground"):
        base, rep = null_battery(20, g), null_battery(20, g, replica=1)
        assert [(c.case_id, c.position_sensor, c.temperature_channels) for c in rep] == \
            [(c.case_id, c.position_sensor, c.temperature_channels) for c in base]
        assert [c.seed for c in rep] == [c.seed + 10_000 for c in base]
        assert not used & {c.seed for c in rep}
        assert not {c.seed for c in rep} & {c.seed for h in ("synth", "proving_ground")
                                            for r in (1, 2) for c in suite(h, replica=r)}
    with pytest.raises(ValueError, match="--replica must be >= 0"):
        null_battery(3, "synth", replica=-1)


def test_a_case_whose_diagnosis_raises_is_a_failure_not_the_suites_end(tmp_path, monkeypatch):
    """One case's exception is written beside it and scored as a failure (a false alarm on a
    null, a miss on an effect case); the suite goes on, and the case is diagnosed again next
    time."""
    from clutch_gym.diagnose import evaluate as EV

    cases = [EV.Case("00_null_none", "null", (), 7),
             EV.Case("01_single_mass_grade=0.6", "single", (("mass_grade", 0.6),), 8)]
    for c in cases:
        rec = tmp_path / "cases" / c.case_id / "recordings"
        rec.mkdir(parents=True)
        effects = [{"name": n, "family": "road_load_error", "in_library": True, "size": v,
                    "effect_to_noise": 40.0} for n, v in c.effects]
        (rec / "answer_key.json").write_text(json.dumps(
            {"seed": c.seed, "effects": effects, "total_effect_to_noise": 40.0 * len(effects)}))

    def boom(*a, **k):
        raise RuntimeError("fit went astray")

    monkeypatch.setattr("clutch_gym.diagnose.diagnose", boom)
    rows = [EV.run_case(c, tmp_path) for c in cases]
    assert [r["verdict"] for r in rows] == ["error", "error"]
    assert "fit went astray" in (tmp_path / "cases" / cases[0].case_id
                                 / "diagnosis_error.txt").read_text()
    s = summarise(rows)
    assert s["errors"] == [c.case_id for c in cases]
    assert s["false_alarm_rate"] == 1.0 and s["detection_rate"] == 0.0
    assert s["family_first_rate"] == 0.0
    assert s["targets"]["no case raised"] is False
    EV.write_outputs(tmp_path, rows, s)     # the files are written with the error rows
    assert "| 00_null_none | - | 0.0 | error |" in (tmp_path / "suite_scores.md").read_text()


def test_an_external_generators_suite_is_scored_and_left_as_it_was(tmp_path, monkeypatch,
                                                                    capsys):
    """``--cases DIR``: a suite another generator wrote (suite.json + each case's recordings
    and answer key) is diagnosed into --out and scored like the internal ones; the folder
    it came from is only read, and a bad manifest or key is refused naming the entry and
    the field."""
    from clutch_gym.diagnose import evaluate as EV

    ext = tmp_path / "ext"
    keys = {"n0": {"effects": []},
            "s1": {"generator": "theirs", "seed": 5, "tolerances": True,
                   "ecu_torque_gain": 1.01, "total_effect_to_noise": 6.0,
                   "effects": [{"name": "hot_fade", "family": "friction_fade",
                                "in_library": True, "effect_to_noise": 6.0}]}}
    for cid, key in keys.items():
        rec = ext / cid / "recordings"
        rec.mkdir(parents=True)
        # beside the recordings, or in the folder above them
        (rec if cid == "n0" else rec.parent).joinpath("answer_key.json").write_text(
            json.dumps(key))
    (ext / "suite.json").write_text(json.dumps(
        [{"case_id": "n0", "kind": "null", "dir": "n0"},
         {"case_id": "s1", "kind": "single", "dir": "s1/recordings"}]))
    before = sorted((p, p.stat().st_mtime_ns) for p in ext.rglob("*"))
    cases = EV.external_suite(ext)
    assert [(c.case_id, c.kind, c.effects) for c in cases] == [
        ("n0", "null", ()), ("s1", "single", (("hot_fade", 0.0),))]
    seen = []

    def fake_diagnose(rec_dir, out, **kw):
        seen.append(Path(rec_dir))
        fam = "friction_fade" if "s1" in str(rec_dir) else "engine_torque_error"
        out.mkdir(parents=True)
        (out / "diagnosis.json").write_text(json.dumps({
            "verdict": "explained", "groups": [], "minor": [], "runtime_s": 2.0,
            "input_alignment": {}, "ranked": [],
            "accepted": [{"family": fam, "module": "m", "params": {}}],
            "nrmse": {"heldout_before": 1.0, "heldout_after": 0.5, "train_before": 1.0,
                      "train_after": 0.5}}))

    monkeypatch.setattr("clutch_gym.diagnose.diagnose", fake_diagnose)
    out = tmp_path / "out"
    assert cli_main(["evaluate-diagnosis", "--out", str(out), "--cases", str(ext),
                     "--workers", "1"]) == 0
    assert seen == [ext.resolve() / "n0" / "recordings", ext.resolve() / "s1" / "recordings"]
    scores = json.loads((out / "suite_scores.json").read_text())
    assert scores["false_alarm_rate"] == 0.0 and scores["family_first_rate"] == 1.0
    assert scores["generator"] == "external,theirs"
    assert (out / "cases" / "s1" / "diagnosis" / "diagnosis.json").is_file()
    assert sorted((p, p.stat().st_mtime_ns) for p in ext.rglob("*")) == before
    capsys.readouterr()
    # refused, naming the entry and the field
    (ext / "suite.json").write_text(json.dumps([{"case_id": "n0", "kind": "nul", "dir": "n0"}]))
    assert cli_main(["evaluate-diagnosis", "--out", str(out), "--cases", str(ext)]) == 2
    assert "cases[0]: kind must be one of null" in capsys.readouterr().err
    (ext / "suite.json").write_text(json.dumps([{"case_id": "s1", "kind": "single",
                                                 "dir": "s1"}]))
    (ext / "s1" / "answer_key.json").write_text(json.dumps(
        {"effects": [{"family": "friction_fade", "in_library": True}]}))
    assert cli_main(["evaluate-diagnosis", "--out", str(out), "--cases", str(ext)]) == 2
    err = capsys.readouterr().err
    assert "answer_key.json: effects[0].effect_to_noise must be a finite number" in err
    (ext / "s1" / "answer_key.json").write_text(json.dumps({"effects": [
        {"family": "friction_fade", "in_library": True, "effect_to_noise": 4.0,
         "size": "big"}]}))
    assert cli_main(["evaluate-diagnosis", "--out", str(out), "--cases", str(ext)]) == 2
    assert "effects[0].size must be a finite number, got 'big'" in capsys.readouterr().err
    assert cli_main(["evaluate-diagnosis", "--out", str(out), "--cases", str(ext),
                     "--nulls", "3"]) == 2
    assert "do not combine" in capsys.readouterr().err


def test_scorer_does_not_let_the_campaign_bias_take_the_effects_place():
    from clutch_gym.diagnose.evaluate import Case, score_case

    key = {"tolerances": True, "ecu_torque_gain": 1.015, "total_effect_to_noise": 10.0,
           "effects": [{"name": "fade_exponential", "family": "friction_fade",
                        "in_library": True, "effect_to_noise": 10.0}],
           "noise": {"sample_period_s": 0.01, "torque_delay_samples": 1}}
    result = {"verdict": "explained", "groups": [], "minor": [], "runtime_s": 1.0,
              "accepted": [{"family": "engine_torque_error", "module": "engine_torque_gain_offset",
                            "params": {"gain": {"value": 1.013}}},
                           {"family": "friction_fade", "module": "fade_hinge", "params": {}}],
              "ranked": [], "input_alignment": {},
              "nrmse": {"heldout_before": 1.0, "heldout_after": 0.5, "train_before": 1.0,
                        "train_after": 0.5}}
    row = score_case(Case("c", "single", (("fade_exponential", 0.6),), 1), key, result)
    assert row["first_family"] == "friction_fade"
    assert row["accepted_beyond_bias"] == "friction_fade"


def test_proving_ground_suite_is_a_full_suite():
    cases = suite("proving_ground")
    kinds = [c.kind for c in cases]
    assert len(cases) >= 50 and kinds.count("null") >= 10
    assert {"single", "two", "out_of_library"} <= set(kinds)
    assert len({c.seed for c in cases}) == len(cases)
    assert not {c.seed for c in cases} & {c.seed for c in SUITE}


# ---- per-run nuisance, practical significance, signature checks (issue: generality) ------
@pytest.fixture(scope="module")
def tolerance_campaign(tmp_path_factory):
    """A null campaign with per-run mass and grade and a campaign ECU torque bias."""
    root = tmp_path_factory.mktemp("tol") / "rec"
    key = synthesize(root, effects=(), seed=211, n_launch=4, n_upshift=2, tolerances=True)
    return root, key


def test_a_torque_that_acts_later_than_logged_is_left_to_the_engine_modules(tmp_path):
    """The alignment only moves the ECU torque earlier (a late log): a 20 ms engine lag
    must stay in the data for engine_torque_lag to find (it was aligned away as a sample)."""
    from clutch_gym.diagnose.proving_ground import synthesize as pg_synthesize

    key = pg_synthesize(tmp_path / "rec", effects=["engine_torque_lag_gain=0.2"], seed=34,
                        n_launch=3, n_upshift=1)
    lag = key["effects"][0]["params"]["lag_s"]
    recs = [prepare(r) for r in read_folder(tmp_path / "rec")[0]]
    alignment = align_inputs(recs)
    assert alignment["T_e_Nm"]["samples"] <= 0
    fr = F.fit_module(recs, Lib.BY_NAME["engine_torque_lag"], [])
    # a finding: a lag beyond the 5 ms every timing parameter is judged at
    assert not Lib.BY_NAME["engine_torque_lag"].negligible(fr.values)
    relative_to_logged = fr.values[2] + alignment["T_e_Nm"]["delay_s"]
    logged_late = key["noise"]["torque_delay_samples"] * key["noise"]["sample_period_s"]
    # what the tool finds between the log and the crank: the lag less the log's lateness
    assert abs(relative_to_logged - (lag - logged_late)) < 0.5 * lag


@pytest.mark.parametrize("seed", [503, 507])
def test_the_speed_reading_and_the_torque_logs_delay_are_chosen_together(tmp_path, seed):
    """The proving ground's tooth-timing sensors give the mean speed over the last period,
    and its ECU torque is logged one or two samples late. Chosen before the torque was
    aligned, the reading went to the instant value and the torque a sample short (seed 503:
    two samples late, aligned as one; 507: one late, left as logged), the rest left to the
    engine-delay and actuator modules. Chosen together, both come out as the key has them."""
    from clutch_gym.diagnose.proving_ground import synthesize as pg_synthesize

    key = pg_synthesize(tmp_path / "rec", seed=seed, n_launch=3, n_upshift=2)
    recs = [prepare(r) for r in read_folder(tmp_path / "rec")[0]]
    alignment = align_inputs(recs)
    assert alignment["speed_sensors"]["reading"] == "mean over the sample period"
    assert -alignment["T_e_Nm"]["samples"] == key["noise"]["torque_delay_samples"]
    assert alignment["speed_sensors"]["sse_period_mean"] < alignment["speed_sensors"][
        "sse_instant"]


def test_per_run_mass_and_grade_are_recovered_within_their_intervals(tolerance_campaign):
    root, key = tolerance_campaign
    recs = [prepare(r) for r in read_folder(root)[0]]
    align_inputs(recs)
    # the campaign-wide ECU bias jointly with the per-run nuisances, as the pipeline fits them
    fr = F.fit_module(recs, Lib.BY_NAME["engine_torque_gain_offset"], [])
    assert abs(fr.values[0] - key["ecu_torque_gain"]) < 0.005
    ev = fr.evaluation
    inside, total, errors, priors = 0, 0, [], []
    for d, nu, half in zip(recs, ev.nuisance, ev.nuisance_half, strict=True):
        got = NU.describe(d, nu, half)
        truth = key["nuisance"][d.name]
        for q in ("mass_kg", "road_grade_rad"):
            lo, hi = got[q]["ci95"]
            assert lo < got[q]["value"] < hi
            inside += lo <= truth[q] <= hi
            total += 1
        errors.append(abs(got["mass_kg"]["value"] - truth["mass_kg"]))
        priors.append(d.nu_sigma[NU.NU_MASS] * got["mass_kg"]["stated"])
    assert inside >= 0.8 * total, (inside, total)
    # the data say more than the sidecar's tolerance alone: errors below the prior's sigma
    assert np.median(errors) < np.median(priors)


def test_null_campaign_with_per_run_tolerances_is_clean(tmp_path, monkeypatch):
    """Per-run mass and grade alone (no campaign bias): nothing to report."""
    from clutch_gym.diagnose.synth import tolerances

    monkeypatch.setattr(tolerances, "ECU_TORQUE_TOLERANCE", 0.0)
    root = tmp_path / "rec"
    key = synthesize(root, effects=(), seed=212, n_launch=4, n_upshift=2, tolerances=True)
    assert key["ecu_torque_gain"] == 1.0
    masses = [v["mass_kg"] for v in key["nuisance"].values()]
    assert max(masses) - min(masses) > 10.0          # the runs really differ
    result = diagnose(root, tmp_path / "out", progress=False, plots=False)
    assert result["verdict"] == "no_significant_mismatch", (result["accepted"],
                                                            result["practical"])
    assert result["accepted"] == []
    saved = json.loads((tmp_path / "out" / "diagnosis.json").read_text())
    for k in ("verdict", "located", "ranked", "accepted", "unexplained", "nrmse", "nuisance",
              "practical", "minor"):
        assert k in saved
    assert set(saved["nuisance"]) == set(key["nuisance"])
    one = next(iter(saved["nuisance"].values()))
    assert set(one) >= {"mass_kg", "road_grade_rad", "theta_cm0_C"}
    assert "rad/s" in saved["practical"]["after_sentence"]
    assert "N m" in saved["practical"]["after_sentence"]
    # per-run nuisance never reaches the parameter file
    assert ClutchParams.from_toml(tmp_path / "out" / "fitted_params.toml") == ClutchParams()


def test_campaign_ecu_bias_is_named_and_nothing_else(tolerance_campaign, tmp_path):
    """The same kind of campaign with its ECU torque bias: the bias is real campaign-wide
    physics; it is named with the right gain and no other family is."""
    root, key = tolerance_campaign
    result = diagnose(root, tmp_path / "out", progress=False, plots=False)
    assert result["verdict"] != "unexplained"
    named = result["accepted"] + result["minor"]
    assert {a["family"] for a in result["accepted"]} <= {"engine_torque_error"}
    engine = [a for a in named if a["family"] == "engine_torque_error"]
    assert engine
    assert abs(engine[0]["params"]["gain"]["value"] - key["ecu_torque_gain"]) < 0.005


# ---- the second generator: stand-ins refused, out-of-library physics named ---------------
@pytest.fixture(scope="module")
def proving_ground_cases(tmp_path_factory):
    """Cases of the independent generator (two out of its library, one cushion), diagnosed."""
    from clutch_gym.diagnose.proving_ground import synthesize as synthesize_pg

    root = tmp_path_factory.mktemp("pg")
    results, keys = {}, {}
    for name, size, seed, runs in (("gearbox_backlash", 1.0, 401, (4, 2)),
                                   ("torque_ripple", 1.0, 402, (4, 2)),
                                   ("fullload_droop", 1.0, 403, (4, 2)),
                                   ("cushion_progressivity", 0.6, 404, (6, 4))):
        rec = root / name / "rec"
        keys[name] = synthesize_pg(rec, effects=((name, size),), seed=seed, n_launch=runs[0],
                                   n_upshift=runs[1])
        results[name] = diagnose(rec, root / name / "out", progress=False, plots=False)
    results["answer_keys"] = keys
    return results


def test_a_cushion_curve_that_changes_shape_is_named_cushion_not_kiss_drift(
        proving_ground_cases):
    """On the progressive cushion curve a change of its shape with temperature was named a
    kiss-point drift or a fade (the family's only module scaled the load); the
    cushion_progressivity module fits it, with the generator's coefficient within 20 %."""
    result = proving_ground_cases["cushion_progressivity"]
    truth = proving_ground_cases["answer_keys"]["cushion_progressivity"]["effects"][0][
        "params"]["progressivity_change_per_100K"]
    first = result["accepted"][0]
    assert first["family"] == "cushion_stiffness", [a["module"] for a in result["accepted"]]
    assert first["module"] == "cushion_progressivity"
    assert abs(first["params"]["change_per_100K"]["value"] - truth) < 0.2 * truth
    n = result["nrmse"]
    assert n["heldout_free_after"] < n["heldout_free_before"]


@pytest.mark.parametrize("case", ["gearbox_backlash", "torque_ripple"])
def test_friction_slip_module_is_refused_on_backlash_and_runout(proving_ground_cases, case):
    result = proving_ground_cases[case]
    assert "friction_slip_slope" not in [a["family"] for a in result["accepted"]]
    slip_rows = [r for r in result["ranked"] if r["family"] == "friction_slip_slope"]
    assert slip_rows and all(not r["accepted"] and r["reasons"] for r in slip_rows)


@pytest.mark.parametrize("case,kind", [("gearbox_backlash", "torque_reversal_lash"),
                                       ("torque_ripple", "clutch_order_ripple")])
def test_out_of_library_candidates_name_the_right_physics(proving_ground_cases, case, kind):
    result = proving_ground_cases[case]
    assert result["verdict"] == "unexplained", (result["accepted"], result["practical"])
    assert not result["accepted"], result["accepted"]
    candidates = result["unexplained"][0]["candidates"]
    strong = [c["kind"] for c in candidates if c["strong"]]
    assert strong and strong[0] == kind, candidates[:3]
    assert candidates[0]["physics"] and candidates[0]["evidence"]


def test_a_full_load_droop_is_named_in_the_upper_half_of_the_engine_map(proving_ground_cases):
    """The proving ground's droop (the engine short of its logged torque above 280 rad/s at
    high pedal) acts in a few per cent of the locked running. The droop test's high-load
    class is the upper half of the engine map, where it names the droop; its class before,
    the top quartile of T_e, mixed in part-load running and left the case "unclassified"."""
    result = proving_ground_cases["fullload_droop"]
    assert result["verdict"] == "unexplained", (result["accepted"], result["practical"])
    candidates = result["unexplained"][0]["candidates"]
    strong = [c for c in candidates if c["strong"]]
    assert strong and strong[0]["kind"] == "engine_speed_torque_droop", candidates[:3]
    evidence = strong[0]["evidence"]
    assert evidence["high_load_class"] == "full_load"
    assert evidence["slope_difference_Nm_per_100_rad_s"] < 0     # the torque falls with speed
    # the ECU's torque gain is the one family that may stand beside it
    assert {a["family"] for a in result["accepted"]} <= {"engine_torque_error"}


def test_a_full_load_droop_gets_a_proposed_correction_that_fits_it(proving_ground_cases):
    """Named outside the library, the droop is also modelled: a generic correction (the
    delivered torque short of the logged above an onset speed, from half load up) fitted on
    top of the final model, reported under "proposed", never accepted."""
    result = proving_ground_cases["fullload_droop"]
    key = proving_ground_cases["answer_keys"]["fullload_droop"]["effects"][0]["params"]
    proposed = {p["kind"]: p for p in result["proposed"]}
    droop = proposed["engine_speed_torque_droop"]
    assert droop["module"] not in [a["module"] for a in result["accepted"]]
    onset = droop["params"]["onset_rad_s"]["value"]
    assert abs(onset - key["onset_rad_s"]) < 30.0
    assert droop["params"]["droop_Nm_per_100_rad_s"]["value"] > 0      # short of the log
    assert droop["train_sse_reduction"] > 0.3


def test_a_torque_ripple_gets_a_proposed_correction_at_its_order_with_each_runs_phase(
        proving_ground_cases):
    """Facing runout (the clutch torque modulated at order 1 of the disc's angle, a phase of
    its own in every recording) is named, then modelled: one amplitude and phase offset for
    the campaign at each run's phase from its residual, with a held-out gain. The key's
    amplitude is recovered within -50/+20 %."""
    result = proving_ground_cases["torque_ripple"]
    key = proving_ground_cases["answer_keys"]["torque_ripple"]["effects"][0]["params"]
    ripple = {p["kind"]: p for p in result["proposed"]}["clutch_order_ripple"]
    amplitude = ripple["params"]["amplitude"]["value"]
    assert 0.5 * key["amplitude"] < amplitude < 1.2 * key["amplitude"]
    # on the windowed replay, which the phases were read from; run free over a whole launch a
    # phase off by a little adds up (this case's one held-out launch: 0.020 -> 0.025)
    assert ripple["heldout_nrmse"]["after"] < 0.9 * ripple["heldout_nrmse"]["before"]
    assert ripple["heldout_gain"] > 10.0
    assert not result["accepted"]


def test_the_proposed_droop_acts_at_full_load_above_its_onset_only():
    from clutch_gym.diagnose import replay as R
    from clutch_gym.physics.engine import full_load_torque

    pv = pack(ClutchParams())
    cv = R.NEUTRAL.copy()
    Lib.PROPOSED["engine_speed_torque_droop"].apply(pv, cv, np.array([30.0, 250.0]))
    full = full_load_torque(350.0, pv)
    assert R.droop_torque(full, 350.0, cv, pv) == pytest.approx(30.0)       # 100 rad/s above
    assert R.droop_torque(0.75 * full, 350.0, cv, pv) == pytest.approx(15.0)  # half-way up
    assert R.droop_torque(0.4 * full, 350.0, cv, pv) == 0.0                 # part load
    assert R.droop_torque(full, 240.0, cv, pv) == 0.0                       # below the onset
    assert R.droop_torque(-20.0, 350.0, cv, pv) == 0.0                      # engine braking


def test_a_droop_stand_in_is_judged_by_the_high_load_running_not_by_all_locked_running():
    """A torque-chain gain lowers the locked residual wherever the engine pulls: it stands
    in for a droop only when its gain lies in the high-load running where the droop acts."""
    from types import SimpleNamespace

    from clutch_gym.diagnose.pipeline import _stand_ins

    n = 200
    mode = np.full(n, LOCKED)
    te = np.where(np.arange(n) < 20, 150.0, 40.0)        # 20 samples near full load
    channel = SimpleNamespace(name="omega_e_rad_s", measured=np.full(n, 300.0))
    d = SimpleNamespace(channels=[channel], te=te, mode=mode, pv=pack(ClutchParams()))
    droop = {"kind": "engine_speed_torque_droop", "strong": True, "strength": 10.0,
             "evidence": {"high_load_class": "full_load", "high_load_threshold": 0.5}}

    def module(gain_where):
        r0 = np.ones((1, n))
        r1 = np.where(gain_where, 0.0, 1.0)[None, :]
        before = SimpleNamespace(residuals=[r0])
        after = SimpleNamespace(residuals=[r1])
        gain = float(gain_where.sum())
        return {"module": "engine_torque_gain_offset", "before_eval": before,
                "fit": SimpleNamespace(evaluation=after),
                "sse_by_mode": {"locked": {"before": gain, "after": 0.0},
                                "slipping": {"before": 0.1 * gain, "after": 0.0}}}

    spread = module(np.arange(n) % 2 == 0)              # all over the locked running
    at_load = module(np.arange(n) < 20)                 # only where the droop acts
    assert _stand_ins([spread], [droop], [d]) == []
    assert "high-load locked running" in spread["stand_in_checked"][0]
    assert _stand_ins([at_load], [droop], [d]) == [at_load]
    # without recordings the mode share alone decides
    assert _stand_ins([module(np.arange(n) % 2 == 0)], [droop]) != []


def test_an_open_clutch_drag_stand_in_is_withheld_whatever_the_verdict(null_recordings,
                                                                       tmp_path):
    """A module whose gain lies while the clutch is open stands in for a drag when the model
    without it leaves a strong open-clutch drag; the check runs on the final model, before
    the verdict (the module had taken the drag below the practical floor)."""
    from types import SimpleNamespace

    from clutch_gym.diagnose.pipeline import _open_drag_stand_ins

    drag_root = tmp_path / "drag"
    synthesize(drag_root, effects=(("open_drag", 0.6),), seed=201, n_launch=3, n_upshift=2)

    def loaded(root):
        recs = [prepare(r) for r in read_folder(root)[0]]
        align_inputs(recs)
        return recs, F.evaluate(recs, [])

    def module(open_share):
        gain = Lib.BY_NAME["engine_torque_gain_offset"]
        return {"module": gain.name, "fit": SimpleNamespace(module=gain,
                                                            values=np.array([1.0, 0.0])),
                "sse_by_mode": {"open": {"before": open_share, "after": 0.0},
                                "slipping": {"before": 1.0 - open_share, "after": 0.0}}}

    drag, e_drag = loaded(drag_root)
    null, e_null = loaded(null_recordings)
    taken = module(0.9)
    assert _open_drag_stand_ins([taken], [], drag, e_drag) == [taken]
    assert "open_clutch_drag" in taken["stand_in"] and "90 % of its gain" in taken["stand_in"]
    # no drag without it: no stand-in; a gain that lies elsewhere: not this stand-in
    assert _open_drag_stand_ins([module(0.9)], [], null, e_null) == []
    assert _open_drag_stand_ins([module(0.3)], [], drag, e_drag) == []


def test_an_open_clutch_drag_is_named_and_its_proposed_correction_improves_the_held_out_fit(
        tmp_path):
    """The synth generator's drag across the open clutch: named by characterise, modelled by
    the proposed correction (engine -> clutch shaft, d0 + d1 |slip|) with a held-out gain,
    and kept out of the accepted modules and of the parameter file."""
    rec = tmp_path / "rec"
    synthesize(rec, effects=(("open_drag", 0.6),), seed=201, n_launch=3, n_upshift=2)
    result = diagnose(rec, tmp_path / "out", progress=False, plots=False)
    assert result["verdict"] == "unexplained"
    assert result["unexplained"][0]["candidates"][0]["kind"] == "open_clutch_drag"
    drag = {p["kind"]: p for p in result["proposed"]}["open_clutch_drag"]
    assert drag["params"]["drag_Nm"]["value"] > 0.5
    assert drag["heldout_gain"] > 10.0
    assert drag["heldout_free_nrmse"]["after"] < drag["heldout_free_nrmse"]["before"]
    assert "open_clutch_drag" not in [a["module"] for a in result["accepted"]]
    if not result["accepted"]:
        assert ClutchParams.from_toml(tmp_path / "out" / "fitted_params.toml") == ClutchParams()
    assert "Proposed correction for open_clutch_drag" in (tmp_path / "out" /
                                                          "report.md").read_text()


def _shift_case(rng, shift_sigma, runs=10, spread_sigma=1.0):
    """Prepared-like recordings with a grade prior and evaluations whose per-run grade
    estimates are a common shift plus run-to-run spread (in prior sigmas)."""
    from types import SimpleNamespace

    from clutch_gym.diagnose.signature import campaign_shift

    sig = 0.005 / 1.96
    recs = [SimpleNamespace(nu_sigma=np.array([0.01, sig, 8.0, 0.1])) for _ in range(runs)]
    z = shift_sigma + spread_sigma * rng.standard_normal(runs)
    before = SimpleNamespace(nuisance=[np.array([0.0, v * sig, 0.0, 0.0]) for v in z])
    # a module that takes the campaign's shift leaves the spread
    after = SimpleNamespace(nuisance=[np.array([0.0, (v - z.mean()) * sig, 0.0, 0.0])
                                      for v in z])
    return campaign_shift("grade_rad", recs, before, after)


def test_the_temperature_logs_lag_and_noise_are_taken_from_the_campaign():
    """One TCU writes every run: its estimate's first-order lag and noise are recovered from
    the logs against the model temperature, with each run's initial temperature and heat
    share unknown (an offset and a scale of its heating), and at the true temperature the
    calibrated residuals are standard normal."""
    from types import SimpleNamespace

    from clutch_gym.diagnose import replay as R

    rng = np.random.default_rng(5)
    lag, sigma, period = 1.4, 1.5, 0.01
    recs, outs, truths = [], [], []
    for run in range(10):
        t = np.arange(0.0, 8.0, period) + rng.uniform(-1e-3, 1e-3, 800)
        t[0] = 0.0
        start, stop = rng.uniform(0.3, 1.5), rng.uniform(2.5, 3.5)
        heating = 40.0 * np.clip((t - start) / (stop - start), 0, 1) ** 1.5 * (1 + 0.3 * run)
        truth = 100.0 + 20.0 * run + heating - 0.5 * t
        logged = NU.first_order_lag(t, truth, lag)
        # sampled once a second (phase per run) with noise, held, 0.1 C resolution
        every = 100
        upd = np.arange(int(rng.integers(0, every)), t.size, every)
        held = np.round(logged[upd] + rng.normal(0.0, sigma, upd.size), 1)
        raw = held[np.clip(np.searchsorted(upd, np.arange(t.size), side="right") - 1, 0, None)]
        raw[:upd[0]] = held[0]
        # the model knows neither the run's initial temperature nor its heat share
        model = truth[0] + 7.0 + (truth - truth[0]) * 0.8
        out = np.zeros((t.size, R.N_OUT))
        out[:, R.O_THETA_CM] = model
        recs.append(SimpleNamespace(t=t, theta_log=NU.TemperatureLog(t, raw)))
        outs.append(out)
        truths.append(truth)
    found = NU.calibrate_logs(recs, outs)
    assert abs(found["lag_s"] - lag) <= max(found["lag_uncertainty_s"], 0.15), found
    assert found["lag_uncertainty_s"] < 0.5
    assert abs(found["sigma_C"] - sigma) < 0.35 * sigma, found
    # at the true temperature the calibrated log residuals are standard normal
    calibrated = np.concatenate([d.theta_log.residuals(d.t, tr) for d, tr in
                                 zip(recs, truths, strict=True)])
    assert 0.7 < calibrated.std() < 1.3, calibrated.std()
    # the lag matters: read against the unlagged truth, the heating updates are far off
    heating = np.concatenate([np.gradient(d.theta_log.lagged(d.t, tr), d.t)
                              [d.theta_log.index] > 5.0 for d, tr in
                              zip(recs, truths, strict=True)])
    assert heating.sum() > 10
    for d in recs:
        d.theta_log.lag_s = 0.0
    unlagged = np.concatenate([d.theta_log.residuals(d.t, tr) for d, tr in
                               zip(recs, truths, strict=True)])
    assert np.abs(unlagged[heating]).mean() > 3.0 * np.abs(calibrated[heating]).mean()
    assert found["recordings"] == 10 and "lag" in found["meaning"]
    # the log's lag is the actuator's exact first-order step, run over the signal
    from clutch_gym.physics.actuator import lag_step

    t, y = recs[0].t, truths[0]
    stepped = [y[0]]
    for k in range(1, y.size):
        stepped.append(lag_step(stepped[-1], y[k], float(np.median(np.diff(t))), lag))
    np.testing.assert_allclose(NU.first_order_lag(t, y, lag), stepped, rtol=0, atol=1e-9)


def test_campaign_shift_of_per_run_nuisances():
    """A campaign-wide grade error shows as a common shift of the per-run estimates (t test
    on their own spread); per-run spread alone, a shift below half a prior sigma, or too
    few runs are not one."""
    rng = np.random.default_rng(5)
    found = _shift_case(rng, 2.0)
    assert found["passed"] and found["t"] > found["critical"] and found["removed_fraction"] > 0.9
    # null: 200 campaigns with spread only; the test's level is SIGNATURE_ALPHA (1e-3)
    alarms = sum(_shift_case(rng, 0.0)["passed"] for _ in range(200))
    assert alarms <= 2
    # a significant but tiny shift (spread 0.05 sigma, shift 0.3 sigma) is not practical
    tiny = _shift_case(rng, 0.3, spread_sigma=0.05)
    assert abs(tiny["t"]) > tiny["critical"] and not tiny["passed"]
    few = _shift_case(rng, 3.0, runs=3)
    assert not few["passed"] and "recordings" in few["why"]


def test_a_position_residual_matters_by_the_clutch_torque_it_moves():
    """The bearing-position structure is judged as the torque errors are: its size times the
    slope of the TCU's torque map where the clutch slips, against the practical torque
    fraction; a hundredth of a millimetre moves about 1 N m, below it."""
    from clutch_gym.diagnose import practical as PR
    from clutch_gym.params import ClutchParams, pack
    from clutch_gym.tcu import nominal_torque

    pv = pack(ClutchParams())
    d = type("Rec", (), {"pv": pv})()
    x = np.array([5.5, 6.5, 7.0])
    slopes = PR._map_slopes(d, x)
    # the map's own derivative: rising, of the order of 40-120 N m/mm where it slips
    exact = [(nominal_torque(v + 1e-4, pv) - nominal_torque(v - 1e-4, pv)) / 2e-4 for v in x]
    np.testing.assert_allclose(slopes, exact, rtol=0.02)
    assert 30 < slopes[0] < slopes[1] < slopes[2] < 150

    def sz(structure_mm, sigma_mm, slope):
        nm = structure_mm * slope
        return {"channels": {"x_to_mm": {
                    "structure_sigma": structure_mm / sigma_mm, "structure": structure_mm,
                    "noise_sigma": sigma_mm, "unit": "mm", "torque_equivalent_Nm": nm,
                    "map_slope_rms_Nm_mm": slope, "torque_equivalent_pct": nm}},
                "clutch_torque_error_pct": 1.0, "clutch_torque_mean_error_pct": 0.5,
                "clutch_torque_error_Nm": 1.0, "clutch_torque_mean_error_Nm": 0.5}

    # 0.014 mm at 80 N m/mm: 1.1 N m of 100 N m transmitted (1.1 %), more than a noise sigma
    assert PR.matters(sz(0.014, 0.012, 80.0)) == (False, [])
    big, why = PR.matters(sz(0.05, 0.012, 80.0))
    assert big and "4.00 N m of clutch torque = 4.0 %" in why[0]
    # below half a noise sigma nothing matters, whatever the torque
    assert not PR.matters(sz(0.05, 0.2, 80.0))[0]



def test_a_short_clutch_speed_event_matters_though_the_rms_dilutes_it():
    """A lash or a ringing at lock-up is short: the structure test states each channel's
    largest 0.1 s segment mean and where it lies, and a clutch speed off the model by the
    lock-up slip band (1 rad/s) there, well outside what the noise's segment means reach,
    matters even when the campaign's RMS is below the practical floor; the same excursion on
    the engine speed, or one a noisy sensor's segment means reach, does not."""
    from types import SimpleNamespace

    from clutch_gym.diagnose import fit as F
    from clutch_gym.diagnose import practical as PR
    from clutch_gym.diagnose.data import Channel

    rng = np.random.default_rng(3)
    n, sigma = 3000, 0.3
    t = np.arange(n) * 0.01
    recs, residuals = [], []
    for k in range(2):
        r = rng.standard_normal((2, n))
        if k == 1:    # 2.4 rad/s on the clutch speed for 0.1 s from t = 12.00 s
            r[1, 1200:1210] += 2.4 / sigma
        chans = [Channel(name, i, np.zeros(n), sigma, np.ones(n, bool))
                 for i, name in enumerate(("omega_e_rad_s", "omega_c_rad_s"))]
        recs.append(SimpleNamespace(name=f"run{k}", t=t, window_id=np.repeat(np.arange(6), 500),
                                    channels=chans))
        residuals.append(r)
    st = F.structure_test(recs, SimpleNamespace(residuals=residuals))
    clutch = st["channels"]["omega_c_rad_s"]
    assert clutch["peak_recording"] == "run1" and clutch["peak_time_s"] == pytest.approx(12.0)
    assert 2.2 < clutch["peak"] < 2.6 and clutch["peak_sigma"] > 20
    # one segment in 600: the campaign's RMS stays below the practical floor
    assert clutch["structure_sigma"] < 0.5
    assert st["channels"]["omega_e_rad_s"]["peak"] < 0.5

    def sz(channel, peak, peak_sigma):
        quiet = {"structure_sigma": 0.3, "structure": 0.09, "noise_sigma": sigma,
                 "unit": "rad/s", "peak": 0.3, "peak_sigma": 3.0, "peak_recording": "run0",
                 "peak_time_s": 1.0}
        chans = {"omega_e_rad_s": dict(quiet), "omega_c_rad_s": dict(quiet)}
        chans[channel].update(peak=peak, peak_sigma=peak_sigma, peak_recording="run1",
                              peak_time_s=12.0)
        return {"channels": chans, "clutch_torque_error_pct": 1.0, "clutch_torque_error_Nm": 1.0,
                "clutch_torque_mean_error_pct": 0.5, "clutch_torque_mean_error_Nm": 0.5,
                "clutch_torque_transmitted_rms_Nm": 100.0, "drive_torque_error_Nm": 5.0,
                "drive_torque_error_pct": 8.0}

    big, why = PR.matters(sz("omega_c_rad_s", 2.4, 25.0))
    assert big and "omega_c_rad_s departs by 2.40 rad/s" in why[0] and "run1" in why[0]
    assert PR.matters(sz("omega_e_rad_s", 2.4, 25.0)) == (False, [])
    # the lock-up band not reached, or within a noisy sensor's own segment means
    assert PR.matters(sz("omega_c_rad_s", 0.9, 25.0)) == (False, [])
    assert PR.matters(sz("omega_c_rad_s", 1.5, 4.0)) == (False, [])
    assert "at most 2.40 rad/s over 0.1 s" in PR.sentence(sz("omega_c_rad_s", 2.4, 25.0))

def test_a_signature_the_noise_hides_is_judged_in_the_modules_own_modes():
    """A binned structure of noise size cannot judge a module (removing 13 % of it says
    nothing); the module then passes on its own modes' structure, unless its binned test is
    resolved, it creates a resolved structure, or it has a band or campaign-shift test."""
    from clutch_gym.diagnose.signature import _unresolved

    def binned(c0, c1, resolved=None):
        return {"domain": "engine_torque", "variable": "theta_cm", "chi2_before": c0,
                "chi2_after": c1, "critical": 24.1, "passed": False,
                "resolved": c0 > 24.1 if resolved is None else resolved,
                "adds_structure": c1 > max(c0, 24.1)}

    where = {"z_before": 16.9, "removed_fraction": 0.32}
    assert _unresolved([binned(3.8, 3.3)], where)
    # the own-mode structure must be significant and a real share of it removed
    assert not _unresolved([binned(3.8, 3.3)], {"z_before": 4.0, "removed_fraction": 0.9})
    assert not _unresolved([binned(3.8, 3.3)], {"z_before": 16.9, "removed_fraction": 0.2})
    # a resolved binned structure is judged by the binned test, as before
    assert not _unresolved([binned(3.8, 3.3), binned(60.0, 50.0)], where)
    # a module that creates structure along its variable is not the physics
    assert not _unresolved([binned(3.8, 40.0)], where)
    assert not _unresolved([], where)
    band = {"domain": "band", "removed_fraction": 0.1, "passed": False}
    assert not _unresolved([binned(3.8, 3.3), band], where)


def test_the_window_derivative_is_the_savitzky_golay_filter_run_window_by_window():
    """``data.window_derivative`` computes in one pass what savgol_filter does per replay
    window (interior and the windows' polynomial ends), 0 in windows too short to filter;
    the signature check keeps the samples two from a window's ends, the practical size all."""
    import types

    import scipy.signal

    from clutch_gym.diagnose.data import WINDOW_DERIVATIVE_SAMPLES as SG
    from clutch_gym.diagnose.data import window_derivative
    from clutch_gym.diagnose.practical import _derivative_in_windows
    from clutch_gym.diagnose.signature import _deriv

    rng = np.random.default_rng(3)
    lengths = [4, SG, 37, SG - 1, 120, 12]
    window_id = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)])
    d = types.SimpleNamespace(t=np.arange(window_id.size) * 0.005, window_id=window_id)
    y = np.cumsum(rng.normal(size=window_id.size))
    expected = np.zeros_like(y)
    filtered = np.zeros(y.size, bool)
    interior = np.zeros(y.size, bool)
    a = 0
    for n in lengths:
        if n >= SG:
            expected[a:a + n] = scipy.signal.savgol_filter(y[a:a + n], SG, 2, deriv=1,
                                                           delta=0.005)
            filtered[a:a + n] = True
            interior[a + 2:a + n - 2] = True
        a += n
    got, in_window = window_derivative(d, y)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(in_window, filtered)
    got, valid = _deriv(d, y)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(valid, interior)
    got, valid, gain = _derivative_in_windows(d, y)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(valid, filtered)
    assert gain == pytest.approx(np.sqrt(np.sum(scipy.signal.savgol_coeffs(
        SG, 2, deriv=1, delta=0.005) ** 2)))


def test_a_rival_that_encompasses_the_best_module_is_taken(monkeypatch):
    """Near-tied modules of other families are fitted on top of each other: a rival that
    explains all the best one does (the best adds nothing on top of it) while the best leaves
    something the rival explains is taken; where both add, the best stays; an uncorrelated
    or far-behind module is no rival."""
    from types import SimpleNamespace

    from clutch_gym.diagnose import pipeline as P

    base_res = [np.ones((2, 50))]
    e_train = SimpleNamespace(residuals=base_res, total=100.0, nuisance=[None])

    def row(name, family, score, change):
        ev = SimpleNamespace(residuals=[base_res[0] - change], total=100.0 - score / 10,
                             n_eff=np.array([100.0]), nuisance=[None])
        module = SimpleNamespace(name=name, k=1)
        return {"module": name, "family": family, "score": score,
                "fit": SimpleNamespace(module=module, values=np.zeros(1), evaluation=ev,
                                       base=[])}

    shape = np.linspace(0.0, 1.0, 100).reshape(2, 50)
    fade = row("fade", "friction_fade", 1000.0, shape)
    kiss = row("kiss", "kiss_point_drift", 950.0, shape * 0.98 + 0.001)
    far = row("far", "sensor_error", 500.0, shape)
    other = row("other", "inertia_error", 990.0, shape[::-1] - 0.5)
    # dBIC of (upper on top of lower): kiss explains what fade leaves, not the reverse
    gains = {("kiss", "fade"): 600.0, ("fade", "kiss"): -30.0}

    def fit_module(train, module, base, start_nuisance=None, refit_base=False):
        lower = base[-1][0].name
        return SimpleNamespace(evaluation=SimpleNamespace(
            total=gains[(module.name, lower)], n_eff=np.array([100.0])))

    monkeypatch.setattr(P.F, "fit_module", fit_module)
    monkeypatch.setattr(P.F, "delta_bic", lambda before, after, n, k: after)
    taken, compared = P._encompassing(fade, [fade, other, kiss, far], None, [], e_train)
    assert taken is kiss
    assert [c["rival"] for c in compared] == ["kiss"]
    assert compared[0]["rival_encompasses_best"] and compared[0]["taken"] == "kiss"
    # both add to each other: the data do not decide, the best stays
    gains[("fade", "kiss")] = 200.0
    taken, compared = P._encompassing(fade, [fade, kiss], None, [], e_train)
    assert taken is fade and not compared[0]["rival_encompasses_best"]
    # an ECU torque error, or a minor best, is left to the greedy order: its rivals are
    # fitted on top of it in the next round instead of being compared with it; neither is a
    # rival of another module
    gains[("fade", "kiss")] = -30.0
    for best in ({**fade, "minor": True}, {**fade, "family": "engine_torque_error"}):
        taken, compared = P._encompassing(best, [best, kiss], None, [], e_train)
        assert taken is best and compared == []
    for rival in ({**kiss, "minor": True}, {**kiss, "family": "engine_torque_error"}):
        taken, compared = P._encompassing(fade, [fade, rival], None, [], e_train)
        assert taken is fade and compared == []


def test_a_late_bearing_response_to_its_command_becomes_the_actuator_dead_time():
    """The input alignment's command delay is physics the controller meets when the position
    follows the command late, a logging artefact when the command is logged late."""
    from clutch_gym.diagnose.pipeline import _command_delay_to_params

    base = ClutchParams()
    late = {"x_to_ref_mm": {"delay_s": 0.02, "samples": 2}}
    params, notes = _command_delay_to_params(base, [], late, [])
    assert params.actuator.dead_time_s == pytest.approx(0.02)
    assert late["x_to_ref_mm"]["actuator_dead_time_s"] == pytest.approx(0.02)
    assert "20 ms" in notes[0]
    # on top of what an accepted actuator module found beyond the alignment
    module = {"family": "actuator_dynamics", "module": "actuator_lag_dead_time",
              "params": {"dead_time_s": {"value": 0.005}}}
    params, notes = _command_delay_to_params(base, [], late, [module])
    assert params.actuator.dead_time_s == pytest.approx(0.025)
    assert module["params"]["dead_time_s"]["relative_to_logged_s"] == pytest.approx(0.025)
    # the command logged late against the position: the file keeps its own dead time
    early = {"x_to_ref_mm": {"delay_s": -0.01, "samples": -1}}
    params, notes = _command_delay_to_params(base, [], early, [])
    assert params == base and notes == []
    assert "actuator_dead_time_s" not in early["x_to_ref_mm"]
    assert _command_delay_to_params(base, [], {}, [])[0] == base


def test_a_judders_stand_in_must_take_its_gain_at_the_judders_frequency():
    """pipeline._band_share: a fit that removes a slow drift while slipping has (almost) none
    of its gain at an 8 Hz judder; one that removes an 8 Hz ringing has nearly all of it."""
    from types import SimpleNamespace

    from clutch_gym.diagnose import pipeline as PL
    from clutch_gym.diagnose.data import MODES

    t = np.arange(0.0, 3.0, 0.01)
    mode = np.full(t.size, MODES.index("slipping"))
    mode[150:160] = MODES.index("locked")
    d = SimpleNamespace(t=t, mode=mode, channels=[SimpleNamespace(name="omega_e_rad_s"),
                                                  SimpleNamespace(name="omega_c_rad_s")])
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 1.0, (2, t.size))
    drift = np.vstack([np.zeros(t.size), 3.0 * np.sin(2 * np.pi * 0.4 * t)])
    ring = np.vstack([np.zeros(t.size), 3.0 * np.sin(2 * np.pi * 8.0 * t)])
    judder = {"evidence": {"channel": "omega_c_rad_s", "frequency_hz": 8.0}}

    def share(removed):
        a = {"before_eval": SimpleNamespace(residuals=[noise + removed]),
             "fit": SimpleNamespace(evaluation=SimpleNamespace(residuals=[noise]))}
        return PL._band_share(a, [d], judder)

    white_share = 2 * 1.5 / (50.0 - 0.5)
    assert share(drift)[1] == pytest.approx(white_share)
    assert share(drift)[0] < 0.2 * white_share
    assert share(ring)[0] > 0.8


def _slipping_fit_row(noise, removed):
    """An accepted fade_shift whose gain lies almost all while slipping, its fit having
    removed ``removed`` (channels x samples) from the training residuals ``noise + removed``."""
    from types import SimpleNamespace

    return {"module": "fade_shift", "family": "friction_fade",
            "sse_by_mode": {"slipping": {"before": 100.0, "after": 10.0},
                            "locked": {"before": 50.0, "after": 49.0}},
            "before_eval": SimpleNamespace(residuals=[noise + removed]),
            "fit": SimpleNamespace(evaluation=SimpleNamespace(residuals=[noise]))}


def test_a_torque_correction_that_also_changes_the_ringing_is_no_judder_stand_in():
    """pipeline._stand_ins: a module whose gain lies while slipping is a judder's stand-in only
    when most of it (STAND_IN_SHARE) lies at the judder's frequency. A fade or an ECU gain
    fitted beside a modelled drive shaft also changes how it rings (the sim-to-real car: 13-16
    % of their gain at its 8.2 Hz ringing, against ~6 % for an even spread), and is not
    withheld; a fit that removes the ringing itself is (thresholds.py, twenty-seventh
    change)."""
    from types import SimpleNamespace

    from clutch_gym.diagnose import pipeline as PL
    from clutch_gym.diagnose.data import MODES

    t = np.arange(0.0, 3.0, 0.01)
    mode = np.full(t.size, MODES.index("slipping"))
    d = SimpleNamespace(t=t, mode=mode, channels=[SimpleNamespace(name="omega_e_rad_s"),
                                                  SimpleNamespace(name="omega_c_rad_s")])
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 1.0, (2, t.size))
    slow = np.vstack([np.zeros(t.size), 3.0 * np.sin(2 * np.pi * 0.7 * t)
                      + 2.0 * np.sin(2 * np.pi * 2.3 * t)])
    ring = np.vstack([np.zeros(t.size), 1.8 * np.sin(2 * np.pi * 8.0 * t)])
    judder = {"kind": "judder_band", "strong": True, "strength": 20.0,
              "evidence": {"channel": "omega_c_rad_s", "frequency_hz": 8.0}}

    def row(removed):
        return _slipping_fit_row(noise, removed)

    mixed = row(slow + ring)
    band, even = PL._band_share(mixed, [d], judder)
    assert 2 * even < band < PL.T.STAND_IN_SHARE      # more than an even spread, not most
    assert PL._stand_ins([mixed], [judder], [d]) == []
    assert "not a stand-in for the judder_band" in mixed["stand_in_checked"][0]
    ringing = row(2 * ring)
    assert PL._stand_ins([ringing], [judder], [d]) == [ringing]
    assert "judder_band" in ringing["stand_in"]
    # the drive shaft's gain at the ringing is its own physics, the driveline's torsional
    # mode (twenty-ninth change): the same fit is not withheld
    shaft = {**row(2 * ring), "module": "drive_shaft", "family": "driveline_compliance"}
    assert PL._stand_ins([shaft], [judder], [d]) == []
    assert "stand_in" not in shaft


def test_an_order_ripples_stand_in_must_take_its_gain_at_the_ripples_order():
    """pipeline._order_share / _stand_ins: a module whose gain lies while slipping is a
    clutch-order ripple's stand-in only when most of it (STAND_IN_SHARE) lies at the ripple's
    order of its angle. A slow correction (a fade, a torque gain) is not; a fit that removes
    the order-1 ripple of the disc's angle is (thresholds.py, twenty-eighth change)."""
    from types import SimpleNamespace

    from clutch_gym.diagnose import characterise as C
    from clutch_gym.diagnose import pipeline as PL
    from clutch_gym.diagnose.data import MODES

    assert PL.T.ORDER_STAND_IN_HALF_WIDTH == pytest.approx(C.NEIGHBOURS[0] * C.ORDER_STEP)
    t = np.arange(0.0, 3.0, 0.01)
    mode = np.full(t.size, MODES.index("slipping"))
    wc = 60.0 + 30.0 * t                       # the disc speeds up through the launch
    we = np.full(t.size, 180.0)
    theta_c = np.r_[0.0, np.cumsum(0.5 * (wc[1:] + wc[:-1]) * np.diff(t))]
    d = SimpleNamespace(t=t, mode=mode, channels=[
        SimpleNamespace(name="omega_e_rad_s", measured=we),
        SimpleNamespace(name="omega_c_rad_s", measured=wc)])
    rng = np.random.default_rng(2)
    noise = rng.normal(0.0, 1.0, (2, t.size))
    slow = np.vstack([np.zeros(t.size), 3.0 * np.sin(2 * np.pi * 0.7 * t)])
    ripple = np.vstack([np.zeros(t.size), 2.0 * np.sin(theta_c + 0.4)])
    ripple_candidate = {"kind": "clutch_order_ripple", "strong": True, "strength": 6.2,
                        "evidence": {"channel": "omega_c_rad_s", "order": 1.0,
                                     "angle": "clutch", "mode": "slipping"}}

    def row(removed):
        return _slipping_fit_row(noise, removed)

    band, even = PL._order_share(row(slow), [d], ripple_candidate)
    assert band < even < 0.2
    assert PL._order_share(row(ripple), [d], ripple_candidate)[0] > 0.8
    fade = row(slow)
    assert PL._stand_ins([fade], [ripple_candidate], [d]) == []
    assert "not a stand-in for the clutch_order_ripple at order 1" in \
        fade["stand_in_checked"][0]
    runout = row(ripple)
    assert PL._stand_ins([runout], [ripple_candidate], [d]) == [runout]
    assert "clutch_order_ripple" in runout["stand_in"]
    # without the recordings only the mode-share rule is left: withheld, as before
    assert PL._stand_ins([row(slow)], [ripple_candidate]) != []


def test_fade_shift_writes_the_table_it_replayed():
    """The fitted_params.toml of a fade_shift is the shifted table the replay used."""
    from clutch_gym.params import pack

    module = Lib.BY_NAME["fade_shift"]
    base = ClutchParams()
    pv, _ = Lib.apply_modules(pack(base), [(module, np.array([30.0]))])
    written, notes = Lib.fitted_params(base, [(module, np.array([30.0]))])
    assert notes == []
    # every slot the plant reads: the table's knots (the padding beyond them is never read)
    n = int(pv[Lib.L.FRICTION_FADE_KNOTS])
    used = np.ones(pv.size, bool)
    used[Lib.L.FRICTION_FADE_TEMPERATURE_C + n:Lib.L.FRICTION_FADE_TEMPERATURE_C
         + Lib.MAX_KNOTS] = False
    assert np.array_equal(pack(written)[used], pv[used])
    assert written.friction.fade_temperature_C[2] == base.friction.fade_temperature_C[2] - 30.0
    assert module.statement(np.array([30.0])).startswith("the fade table is reached 30 K earlier")
    assert module.statement(np.array([-20.0])).startswith("the fade table is reached 20 K later")


def test_a_fit_outside_the_files_physical_domain_is_refused_not_written():
    """A module's range is one for every vehicle: a gearbox-drag correction below minus the
    file's own drag would write a negative damping. Such a fit is refused with the file's own
    message (the synth replica's case 35 crashed the whole suite on it before)."""
    from types import SimpleNamespace

    from clutch_gym.diagnose.library import BY_NAME
    from clutch_gym.diagnose.pipeline import _unphysical

    base = ClutchParams()
    recs = [SimpleNamespace(rec=SimpleNamespace(params=lambda: base))]
    drag = base.driveline.gearbox_damping_Nms_rad
    module = BY_NAME["gearbox_damping"]
    assert _unphysical(recs, [], module, np.array([-0.5 * drag])) == ""
    why = _unphysical(recs, [], module, np.array([-2.0 * drag]))
    assert why.startswith("not a physical parameter file") and "gearbox_damping_Nms_rad" in why
    # judged with the modules taken before it: the file they make together is what is written
    taken = [(module, np.array([-0.6 * drag]))]
    assert _unphysical(recs, taken, BY_NAME["friction_level"], np.array([1.0])) == ""
    taken = [(module, np.array([-2.0 * drag]))]
    assert "gearbox_damping_Nms_rad" in _unphysical(recs, taken, BY_NAME["friction_level"],
                                                    np.array([1.0]))


def test_an_actuator_time_constant_is_negligible_near_the_files_not_near_a_constant():
    """The actuator modules replace the file's time constant: a fit within 5 ms of it changes
    the bearing as a 5 ms dead time does (minor); 8 ms from it, or 3 ms from a file whose
    actuator is slower, is a finding. Judged against every recording's file value."""
    from clutch_gym.diagnose.library import BY_NAME
    from clutch_gym.params import pack

    pv = pack(ClutchParams())
    slow = pv.copy()
    slow[Lib.L.ACTUATOR_TIME_CONSTANT_S] = 0.2
    lag, lag_dead = BY_NAME["actuator_lag"], BY_NAME["actuator_lag_dead_time"]
    tau = float(pv[Lib.L.ACTUATOR_TIME_CONSTANT_S])
    assert lag.negligible(np.array([tau + 0.003]), [pv, pv])
    assert not lag.negligible(np.array([tau + 0.008]), [pv])
    assert not lag.negligible(np.array([tau + 0.003]), [slow])
    assert not lag.negligible(np.array([tau + 0.003]), [pv, slow])
    # with no file value to judge against, the time constant is not judged (no recordings)
    assert not lag.negligible(np.array([tau]))
    # the dead-time variant: negligible only if the lag, the dead time and the play all are
    assert lag_dead.negligible(np.array([tau - 0.004, 0.002, 0.01]), [pv])
    assert not lag_dead.negligible(np.array([tau - 0.008, 0.002, 0.01]), [pv])
    assert not lag_dead.negligible(np.array([tau, 0.009, 0.01]), [pv])
    # parsimony still reduces the dead-time variant to the lag alone on the extras only
    assert lag_dead.reduces_to(lag, np.array([tau - 0.03, 0.002, 0.01]))
    assert not lag_dead.reduces_to(lag, np.array([tau, 0.02, 0.01]))


def test_a_campaign_shift_module_may_leave_the_held_out_residual_where_it_was():
    """On held-out runs the per-run nuisances absorb a campaign-wide mass as on the training
    runs: a residual that does not fall (here 3e-6 above) is no reason to refuse it when its
    gain with the nuisance priors is there, a 3 % rise is; any other module may not raise the
    held-out NRMSE at all, and every module needs the held-out gain."""
    from clutch_gym.diagnose import thresholds as T
    from clutch_gym.diagnose.pipeline import _heldout_reasons

    before = 0.0072759936
    assert _heldout_reasons(10.7, before * (1 + 3e-6), before, campaign_shift=True) == []
    rise = _heldout_reasons(10.7, before * 1.03, before, campaign_shift=True)
    assert len(rise) == 1 and rise[0].startswith("held-out NRMSE")
    assert len(_heldout_reasons(10.7, before * (1 + 3e-6), before, campaign_shift=False)) == 1
    assert _heldout_reasons(50.0, before * 0.9, before, campaign_shift=False) == []
    weak = _heldout_reasons(T.HELDOUT_MIN_GAIN - 1, before, before, campaign_shift=True)
    assert len(weak) == 1 and weak[0].startswith("held-out log-likelihood gain")


def test_an_engine_timing_beyond_5_ms_is_a_finding_and_below_it_a_gain_error():
    """Engine delays and lags are judged at 5 ms like the actuator's timings: a 10 ms lag at
    nominal gain is a finding (a 20 ms lag fitted as 11 ms had been reported as nothing), a
    3 ms one is not; parsimony reduces a delay to the plain gain/offset only below 5 ms, or
    below one sample where the torque acts before the ECU's estimate."""
    from clutch_gym.diagnose.library import BY_NAME

    lag, delay, gain = (BY_NAME["engine_torque_lag"], BY_NAME["engine_torque_delay"],
                        BY_NAME["engine_torque_gain_offset"])
    assert not lag.negligible(np.array([1.0, 0.0, 0.010]))
    assert lag.negligible(np.array([1.0, 0.0, 0.003]))
    assert not delay.negligible(np.array([1.0, 0.0, 0.007]))
    assert delay.reduces_to(gain, np.array([0.98, 0.5, 0.004]))
    assert not delay.reduces_to(gain, np.array([0.98, 0.5, 0.008]))
    # a torque acting before its logged estimate is the log's timing: within a sample (the
    # input alignment's step) it is no finding, beyond one it is
    assert delay.negligible(np.array([1.0, 0.0, -0.007]))
    assert delay.reduces_to(gain, np.array([0.98, 0.5, -0.008]))
    assert not delay.negligible(np.array([1.0, 0.0, -0.012]))


def test_a_stand_ins_simpler_variant_clear_of_the_missing_physics_takes_its_place():
    """An engine delay whose gain lies where an unexplained lash acts is a stand-in; its
    gain-and-offset variant, fitted in the same round and with its gain where the lash does
    not act, is accepted in its place (withheld whole, the delay took the campaign's ECU bias
    out with it). A variant that is itself a stand-in, of another round, or that failed a
    test is not."""
    from types import SimpleNamespace

    from clutch_gym.diagnose.library import BY_NAME
    from clutch_gym.diagnose.pipeline import _simpler_in_place, _stand_ins

    def row(name, by_mode, round_no=2, passed=True):
        return {"module": name, "family": "engine_torque_error", "round": round_no,
                "passed": passed, "minor": False, "score": 100.0,
                "fit": SimpleNamespace(module=BY_NAME[name]),
                "sse_by_mode": {m: {"before": g, "after": 0.0} for m, g in by_mode.items()}}

    lash = [{"kind": "torque_reversal_lash", "strong": True, "strength": 5.8}]
    delay = row("engine_torque_delay", {"locked": 60.0, "slipping": 40.0, "open": 0.0})
    clear = row("engine_torque_gain_offset", {"locked": 20.0, "slipping": 10.0, "open": 70.0})
    assert _stand_ins([delay], lash) == [delay]
    assert _simpler_in_place([delay], [delay, clear], lash, None) == {id(delay): clear}
    assert clear["accepted"] and "engine_torque_delay" in clear["in_place_of"]
    lashed = row("engine_torque_gain_offset", {"locked": 70.0, "slipping": 30.0})
    assert _simpler_in_place([delay], [delay, lashed], lash, None) == {}
    other_round = row("engine_torque_gain_offset", {"open": 100.0}, round_no=1)
    failed = row("engine_torque_gain_offset", {"open": 100.0}, passed=False)
    assert _simpler_in_place([delay], [delay, other_round, failed], lash, None) == {}
    # not nested: a lag is no simpler variant of a delay
    lag = row("engine_torque_lag", {"open": 100.0})
    assert _simpler_in_place([delay], [delay, lag], lash, None) == {}


def test_the_shared_robust_noise_sigma_recovers_white_noise_on_a_slow_signal():
    """One MAD estimator serves the sensor noise floor, the temperature log and the practical
    size: on a smooth signal plus white noise its second-difference sigma is the noise's,
    and an outlier does not move it."""
    from clutch_gym.diagnose.robust import mad_sigma, second_difference_sigma

    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 10.0, 20001)
    noise = rng.normal(0.0, 0.3, t.size)
    y = 50.0 * np.sin(0.3 * t) + noise
    y[5000] += 500.0
    assert second_difference_sigma(y) == pytest.approx(0.3, rel=0.03)
    assert mad_sigma(noise) == pytest.approx(0.3, rel=0.03)
    assert np.isnan(second_difference_sigma(y[:4]))


@pytest.mark.parametrize("name", ["vehicle_mass", "road_grade"])
def test_a_road_load_error_is_negligible_only_below_what_a_free_run_shows(null_recordings,
                                                                          name):
    """A mass or grade acts by integration: run free, the simulator's clutch speed is off by
    what the windowed residual hides. The negligible distance is where that reaches the
    practical speed floor (library.ROAD_LOAD_*); at the old 2 % / 5e-3 rad it was many times
    the floor, so a 1.5 % heavier car on a 0.3 % grade was listed as minor."""
    from clutch_gym.diagnose import replay as R
    from clutch_gym.diagnose import thresholds as T

    recs = [prepare(r) for r in read_folder(null_recordings)[0]]
    module = Lib.BY_NAME[name]
    nominal, _ = F.run_model(recs, [], windowed=False)

    def clutch_speed_change(value):
        changed, _ = F.run_model(recs, [(module, np.array([value]))], windowed=False)
        diff = np.concatenate([c[:, R.O_WC] - n[:, R.O_WC]
                               for c, n in zip(changed, nominal, strict=True)])
        return float(np.sqrt(np.mean(diff ** 2)))

    negligible = module.parameters[0].negligible
    assert clutch_speed_change(negligible) < 2 * T.PRACTICAL_SPEED_RAD_S
    old = {"vehicle_mass": 0.02, "road_grade": 0.005}[name]
    assert not module.negligible([0.5 * old])
    assert clutch_speed_change(old) > 5 * T.PRACTICAL_SPEED_RAD_S


def test_a_cushion_shape_change_is_negligible_where_a_kiss_shift_is():
    """library.PROGRESSIVITY_NEGLIGIBLE_PER_100K is set so that, 100 K from the reference,
    it moves the part-travel clamp load about as much as the kiss point's negligible
    distance does (not more, not far less); the library comment's figures, measured."""
    from clutch_gym import layout as L
    from clutch_gym.params import pack
    from clutch_gym.physics import cushion

    p = ClutchParams()
    pv = pack(p)
    hot = p.cushion.reference_temperature_C + 100.0
    kiss_mm = Lib.BY_NAME["kiss_point_offset"].parameters[0].negligible
    shaped = pv.copy()
    shaped[L.CUSHION_PROGRESSIVITY_PER_K] = Lib.PROGRESSIVITY_NEGLIGIBLE_PER_100K / 100.0
    for share in (0.2, 0.5):
        d = share * p.cushion.travel_mm
        base = cushion.cushion_force(d, hot, pv)
        by_kiss = cushion.cushion_force(d + kiss_mm / p.cushion.lever_ratio, hot, pv) / base - 1
        by_shape = 1 - cushion.cushion_force(d, hot, shaped) / base
        assert 0.5 * by_kiss < by_shape <= by_kiss, (share, by_kiss, by_shape)


def test_the_campaign_shift_test_reads_the_held_out_runs_too():
    """A held-out run's nuisance is fitted with the module's training values fixed: an
    independent sample of the campaign's shift. Pooled with the training runs (10 runs, t
    critical 4.78 in place of 5.96 on 7) a 2-sigma shift with 1-sigma spread is found that
    the training runs alone miss; the runs and the removed share count every run."""
    from types import SimpleNamespace

    from clutch_gym.diagnose.signature import campaign_shift

    sig = 0.005 / 1.96
    rng = np.random.default_rng(11)

    def part(z, removed=1.0):
        recs = [SimpleNamespace(nu_sigma=np.array([0.01, sig, 8.0, 0.1])) for _ in z]
        before = SimpleNamespace(nuisance=[np.array([0.0, v * sig, 0.0, 0.0]) for v in z])
        after = SimpleNamespace(nuisance=[np.array([0.0, (v - removed * z.mean()) * sig,
                                                    0.0, 0.0]) for v in z])
        return recs, before, after

    alone_passed = pooled_passed = 0
    for _ in range(50):
        z = 2.0 + rng.standard_normal(10)
        train, held = part(z[:7]), part(z[7:])
        alone = campaign_shift("grade_rad", *train)
        pooled = campaign_shift("grade_rad", *train, held=held)
        assert alone["runs"] == 7 and pooled["runs"] == 10
        assert pooled["critical"] < alone["critical"]
        alone_passed += alone["passed"]
        pooled_passed += pooled["passed"]
    assert pooled_passed >= alone_passed + 10, (alone_passed, pooled_passed)
    # a module that takes the shift on the training runs only leaves it in the held-out ones
    train, held = part(z[:7]), part(z[7:], removed=0.0)
    assert campaign_shift("grade_rad", *train, held=held)["removed_fraction"] < 0.8


def test_a_mass_shift_that_a_torque_gain_takes_too_is_not_a_mass_error():
    """Every run's mass absorbs the campaign's ECU torque bias while accelerating: a road-load
    module that passed on the common shift of the masses fails when an engine-torque module
    of the same round takes half of that shift; one whose shift the gain makes larger (a
    real payload beside a torque higher than logged) keeps its pass."""
    from types import SimpleNamespace

    from clutch_gym.diagnose.pipeline import _shift_taken_by_torque_gain

    sig = np.array([0.01, 0.002, 8.0, 0.1])
    train = [SimpleNamespace(nu_sigma=sig) for _ in range(6)]

    def ev(mass_sigmas):
        return SimpleNamespace(nuisance=[np.array([z * 0.01, 0.0, 0.0, 0.0])
                                         for z in mass_sigmas])

    e_train = ev([2.0, 1.5, 2.5, 1.8, 2.2, 2.0])

    def rows(gain_after):
        mass = {"family": "road_load_error", "module": "vehicle_mass", "passed": True,
                "reasons": [], "signature": {"campaign_shift": True, "tests": [
                    {"domain": "nuisance_mean", "variable": "mass_change", "passed": True}]}}
        gain = {"family": "engine_torque_error", "module": "engine_torque_gain_offset",
                "passed": False, "reasons": ["x"],
                "fit": SimpleNamespace(evaluation=ev(gain_after))}
        return mass, [mass, gain]

    mass, both = rows([0.3, -0.2, 0.5, 0.1, 0.2, 0.0])     # the gain takes ~90 % of it
    _shift_taken_by_torque_gain(both, train, e_train)
    assert not mass["passed"] and "engine_torque_gain_offset" in mass["reasons"][0]
    mass, both = rows([2.5, 2.0, 3.0, 2.3, 2.6, 2.4])      # the gain makes it larger
    _shift_taken_by_torque_gain(both, train, e_train)
    assert mass["passed"] and not mass["reasons"]
    mass, both = rows([1.2, 0.9, 1.4, 1.0, 1.3, 1.2])      # 40 %: not half of it
    _shift_taken_by_torque_gain(both, train, e_train)
    assert mass["passed"]
    # a minor kiss-point offset took the round before: this round's gain fits ~1 and leaves
    # the shift, the gain fitted before the minor finding (passed in by the selection) takes it
    mass, both = rows([2.0, 1.5, 2.5, 1.8, 2.2, 2.0])
    _, earlier = rows([0.3, -0.2, 0.5, 0.1, 0.2, 0.0])
    _shift_taken_by_torque_gain(both, train, e_train)
    assert mass["passed"]
    _shift_taken_by_torque_gain(both, train, e_train, gains=[both[1], earlier[1]])
    assert not mass["passed"]


def test_a_later_round_refits_what_the_first_supported_and_every_road_load_module():
    """A later round refits only the modules the first round found evidence for, except the
    road-load ones, judged on a campaign shift that the torque bias, not yet modelled, hides
    in the first round."""
    from clutch_gym.diagnose.pipeline import _later_round_candidates

    scores = {"kiss_point_offset": 50.0, "fade_hinge": 5.0, "vehicle_mass": 5.0,
              "road_grade": -8.0, "gearbox_damping": float("-inf")}
    ranked = [{"module": name, "score": score} for name, score in scores.items()]
    candidates = [Lib.BY_NAME[name] for name in scores]
    assert [m.name for m in _later_round_candidates(candidates, ranked)] == [
        "kiss_point_offset", "vehicle_mass", "road_grade"]
    # only what the caller still offers: an exclusive group already taken stays out
    assert [m.name for m in _later_round_candidates(candidates[1:3], ranked)] == [
        "vehicle_mass"]


def test_a_later_round_refits_the_modules_accepted_before_it(null_recordings):
    """A module taken first absorbs what it can of an effect found later (a campaign's ECU
    torque gain takes part of a fade at the hottest runs); a later round fits the accepted
    modules again with its candidate, so the gain moves back to the engine's and the fade
    is left what it explains (``fit_module(..., refit_base=True)``)."""
    gain_module, fade = Lib.BY_NAME["engine_torque_gain_offset"], Lib.BY_NAME["fade_hinge"]
    truth = [(gain_module, np.array([0.97, 0.0])), (fade, np.array([0.3, 200.0]))]
    recs = _remade(null_recordings, truth, seed=11)
    alone = F.fit_module(recs, gain_module, [])
    base = [(gain_module, alone.values)]
    fixed = F.fit_module(recs, fade, base)
    joint = F.fit_module(recs, fade, base, refit_base=True)
    assert not fixed.base and len(joint.base) == 1 and joint.base[0].module is gain_module
    gain_alone, gain_joint = alone.values[0], joint.base[0].values[0]
    # the gain alone is pulled off the engine's by the fade it absorbs; refitted, it is back
    assert abs(gain_alone - 0.97) > 0.003
    assert abs(gain_joint - 0.97) < 0.5 * abs(gain_alone - 0.97)
    assert joint.base[0].ci_low[0] <= gain_joint <= joint.base[0].ci_high[0]
    # the fade on top of the biased gain fits a compromise; refitted together, the two
    # explain the recordings (synthetic truth: 46 k -> 13 k, about the noise's)
    assert joint.evaluation.total < 0.5 * fixed.evaluation.total


def test_the_ecu_gain_is_taken_before_a_module_it_nearly_ties():
    """Every campaign carries an ECU torque bias, which a kiss-point offset or a friction
    level absorbs while slipping: where the gain nearly ties the best module (score within
    GROUP_DELTA_BIC, correlated prediction change) it is taken first and the other module
    is fitted on top of it; a gain far behind, or one that changes the prediction in another
    way, leaves the best where it is."""
    from types import SimpleNamespace

    from clutch_gym.diagnose import pipeline as P

    base_res = [np.ones((2, 50))]
    e_train = SimpleNamespace(residuals=base_res)
    shape = np.linspace(0.0, 1.0, 100).reshape(2, 50)

    def row(name, family, score, change):
        ev = SimpleNamespace(residuals=[base_res[0] - change])
        return {"module": name, "family": family, "score": score,
                "fit": SimpleNamespace(evaluation=ev)}

    kiss = row("kiss_point_offset", "kiss_point_drift", 1000.0, shape)
    gain = row("engine_torque_gain_offset", "engine_torque_error", 960.0, shape * 1.01 + 0.002)
    assert P._torque_gain_first(kiss, [kiss, gain], e_train) is gain
    assert "engine_torque_gain_offset" in kiss["deferred"]
    for other in (row("engine_torque_gain_offset", "engine_torque_error", 600.0, shape),
                  row("engine_torque_gain_offset", "engine_torque_error", 990.0,
                      shape[::-1] - 0.5)):
        kiss.pop("deferred", None)
        assert P._torque_gain_first(kiss, [kiss, other], e_train) is kiss
        assert "deferred" not in kiss
    # a gain that is best already, or none passing: unchanged
    assert P._torque_gain_first(gain, [gain, kiss], e_train) is gain
    assert P._torque_gain_first(kiss, [kiss], e_train) is kiss


def test_a_road_load_candidate_is_fitted_on_the_accepted_values(monkeypatch):
    """Later rounds refit the accepted modules with a candidate, except a road-load one
    (judged on its campaign shift): refitted with it, the torque gain trades against the
    per-run masses on the training runs and the held-out runs pay for it."""
    from types import SimpleNamespace

    from clutch_gym.diagnose import pipeline as P

    seen = {}

    class Stop(Exception):
        pass

    def fit(self, recs, module, base, start_nuisance, refit_base=False):
        seen[module.name] = refit_base
        raise Stop

    monkeypatch.setattr(P.FitCache, "fit", fit)
    for name in ("vehicle_mass", "road_grade", "fade_hinge", "kiss_point_offset"):
        with pytest.raises(Stop):
            P._candidate([], [], Lib.BY_NAME[name], [], SimpleNamespace(nuisance=None), None,
                         0.0)
    assert seen == {"vehicle_mass": False, "road_grade": False, "fade_hinge": True,
                    "kiss_point_offset": True}


def test_a_campaign_mass_is_also_judged_on_the_held_out_runs_run_free(tmp_path, monkeypatch):
    """A mass error acts by integration, which the windowed replay restarts away: a module
    accepted on its campaign shift is also judged on the held-out recordings run free (the
    footing the evaluation's held-out degradation is judged on). A real payload makes the free
    run better and passes; the same fit is refused when its free run is 5 % worse than the
    model's without it."""
    from clutch_gym.diagnose import pipeline as PL

    synthesize(tmp_path / "rec", effects=(("mass_grade", 0.6),), seed=213, n_launch=6,
               n_upshift=3, tolerances=True)
    recs = [prepare(r) for r in read_folder(tmp_path / "rec")[0]]
    align_inputs(recs)
    train, held, _ = PL.split(recs)
    e_train, e_held = F.evaluate(train, []), F.evaluate(held, [])
    mass = Lib.BY_NAME["vehicle_mass"]

    def candidate():
        return PL._candidate(train, held, mass, [], e_train, e_held, F.nrmse(held, e_held))

    row = candidate()
    assert row["signature"]["campaign_shift"]
    assert row["passed"], row["reasons"]
    # every candidate carries the evaluation it was fitted on top of: the stand-in checks
    # locate its gain against it (a nested variant in a stand-in's place included)
    assert row["before_eval"] is e_train
    assert row["heldout_free_nrmse"] < PL._free_nrmse(held, [], e_held)
    free = PL._free_nrmse

    def worse_with_the_module(recs_, fitted, evaluation):
        without = [(m, v) for m, v in fitted if m is not mass]
        value = free(recs_, without, evaluation)
        return 1.05 * value if len(without) < len(fitted) else value

    monkeypatch.setattr(PL, "_free_nrmse", worse_with_the_module)
    row = candidate()
    assert not row["passed"]
    assert any("held-out NRMSE run free" in r for r in row["reasons"])


def test_a_module_that_runs_the_held_out_drives_worse_is_refused(tmp_path):
    """Proving-ground replica 12's pg31 (a rate limit with linkage hysteresis): the actuator
    play fitted the windows (held-out windowed NRMSE down) and ran the held-out drives 7 %
    worse start to end; no module may do that by more than 2 % (twenty-sixth change)."""
    from clutch_gym.diagnose.proving_ground import synthesize as synthesize_pg

    rec = tmp_path / "rec"
    synthesize_pg(rec, effects=(("actuator_rate_hysteresis", 0.2),), seed=122031,
                  temperature_channels=False)
    result = diagnose(rec, tmp_path / "out", progress=False, plots=False)
    n = result["nrmse"]
    assert n["heldout_free_after"] <= 1.02 * n["heldout_free_before"]
    refused = [r for r in result["ranked"] + result["later_rounds"]
               if any("run free" in why for why in r.get("reasons", []))]
    assert any(r["module"] == "actuator_linkage" for r in refused)
    assert "actuator_linkage" not in [a["module"] for a in result["accepted"]]


def _taken_row(name, values, minor_when_taken, round_no):
    module = Lib.BY_NAME[name]
    values = np.asarray(values, float)
    fit = F.FitResult(module, values, None, values.copy(), values.copy())
    return {"module": name, "family": module.family, "fit": fit, "round": round_no,
            "minor": minor_when_taken, "minor_when_taken": minor_when_taken,
            "accepted": not minor_when_taken}


def test_a_minor_finding_refitted_beyond_its_negligible_distance_is_no_longer_minor():
    """Minor means every parameter within its negligible distance; a later module's joint
    refit moves the minor finding's values, and the verdict is judged on the values the
    model holds (synth case 18: an ECU gain minor in round 1, +1.28 % once refitted with a
    kiss drift, was still listed as minor)."""
    from clutch_gym.diagnose.pipeline import _judge_minor_on_values

    moved = _taken_row("engine_torque_gain_offset", [1.0128, -0.03], True, 1)
    still = _taken_row("kiss_point_offset", [0.004], True, 2)
    taken = _taken_row("fade_hinge", [0.3, 200.0], False, 3)
    _judge_minor_on_values([moved, still, taken], [])
    assert not moved["minor"] and moved["accepted"]
    assert "+1.3 %" in moved["practical_size"]
    assert still["minor"] and not still["accepted"] and "practical_size" not in still
    assert taken["accepted"] and not taken["minor"]
    # moved back inside (a refit without a withheld stand-in), it is minor again
    moved["fit"] = dataclasses.replace(moved["fit"], values=np.array([1.004, 0.0]))
    _judge_minor_on_values([moved], [])
    assert moved["minor"] and not moved["accepted"] and "practical_size" not in moved


def test_the_modules_kept_when_a_stand_in_is_withheld_are_refitted_without_it(
        null_recordings):
    """Values refitted beside a stand-in compensate it; once it is withheld, the modules
    kept are fitted again together, and a minor finding is judged again on the new values
    (synth case 42: a kiss offset moved to -0.13 mm beside a -12 % slip curve, withheld,
    left a model with twice the nominal training NRMSE)."""
    from clutch_gym.diagnose.pipeline import _refit_kept

    gain_module = Lib.BY_NAME["engine_torque_gain_offset"]
    recs = _remade(null_recordings, [(gain_module, np.array([0.97, 0.0]))], seed=12)
    alone = F.fit_module(recs, gain_module, [])
    e0 = F.evaluate(recs, [])
    # the values a stand-in's joint refit left them at
    gain = _taken_row("engine_torque_gain_offset", [1.0, 0.5], False, 1)
    kiss = _taken_row("kiss_point_offset", [-0.13], True, 2)
    left = F.evaluate(recs, [(gain_module, gain["fit"].values),
                             (kiss["fit"].module, kiss["fit"].values)], start=e0.nuisance)
    minor, accepted = _refit_kept([gain, kiss], recs, left, e0, [d.pv for d in recs])
    assert minor == [kiss] and accepted == [gain]
    assert abs(gain["fit"].values[0] - alone.values[0]) < 0.003
    assert abs(kiss["fit"].values[0]) < Lib.BY_NAME["kiss_point_offset"].parameters[0].negligible
    refitted = F.evaluate(recs, [(gain_module, gain["fit"].values),
                                 (kiss["fit"].module, kiss["fit"].values)],
                          start=e0.nuisance)
    assert refitted.total < 0.5 * left.total
    assert refitted.total <= alone.evaluation.total * 1.01
    assert gain["params"]["gain"]["value"] == gain["fit"].values[0]



def test_an_engine_delay_before_the_logged_report_is_stated_as_the_logs_timing():
    """A crank torque acting before the ECU's logged report of it is the log's timing, not
    engine physics (library.ENGINE_EARLY_NEGLIGIBLE_S): the statement says so rather than a
    negative delay."""
    delay = Lib.BY_NAME["engine_torque_delay"]
    early = delay.statement(np.array([1.0058, -0.09, -0.0156]))
    assert "16 ms before its logged report (the log's timing)" in early and "-" not in early[:40]
    assert "arrives 30 ms after the ECU reports it" in delay.statement(
        np.array([1.0, 0.0, 0.03]))

"""Cases of the third-party generator (validation/third_party_generator, written blind to the
tool), made by its own functions: a logger that reads the bearing command asynchronously to
the TCU logs some samples a cycle stale, which the diagnosis carries into the residuals'
sigma (``data.input_uncertainty``, thresholds.py twenty-fourth change); a module accepted on
top of an open-clutch drag's stand-in is judged again without it (twenty-fifth change)."""

import sys
from pathlib import Path

import numpy as np
import pytest

from clutch_gym.diagnose import data as D

ROOT = Path(__file__).resolve().parents[1]
THIRD_PARTY = ROOT / "validation" / "third_party_generator"


def _jittery_command(n: int, rng) -> np.ndarray:
    # a slip controller's command on noisy speeds: a ramp with sample-to-sample jitter
    return np.round(5.0 + 0.002 * np.arange(n) + 0.2 * rng.standard_normal(n), 3)


def test_stale_reads_of_a_per_cycle_command_are_flagged_with_their_size():
    rng = np.random.default_rng(3)
    truth = _jittery_command(600, rng)
    stale = rng.random(truth.size) < 0.2
    stale[:2] = False
    logged = truth.copy()
    logged[stale] = truth[np.flatnonzero(stale) - 1]
    reads = D.stale_command_samples(logged)
    flagged, size = reads.flagged, reads.size
    # a flagged sample is a stale one (a read that repeats the sample before it) ...
    assert flagged.sum() > 0.5 * stale.sum()
    assert np.all(stale[flagged])
    # ... and its error size is the command's own sample-to-sample change (~0.28 mm here)
    err = np.abs(truth - logged)[flagged]
    assert 0.5 < np.sqrt(np.mean(err ** 2)) / np.sqrt(np.mean(size[flagged] ** 2)) < 2.0
    # far more than the command's resolution makes by coincidence ...
    assert flagged.sum() > 20 * reads.coincidences
    # ... while the same command logged on time has (almost) nothing flagged
    assert D.stale_command_samples(truth).flagged.sum() <= 2


def test_held_steps_and_a_slower_controllers_staircase_are_not_stale():
    steps = np.repeat([1.0, 3.0, 5.5, 7.0, 4.0], 60)
    assert not D.stale_command_samples(steps).flagged.any()
    # a controller updating every 20 ms logged at 10 ms: every change follows a repeat
    rng = np.random.default_rng(4)
    staircase = np.repeat(_jittery_command(300, rng), 2)
    assert not D.stale_command_samples(staircase).flagged.any()


@pytest.fixture(scope="module")
def third_party(tmp_path_factory) -> dict[int, Path]:
    """The third-party suite's null c25 (no position sensor; its logger reads the command
    0.5 ms early one time in five, i.e. the previous cycle's value) and its open-clutch drag
    c20 (no position sensor either), simulated in one batch by the generator's own
    functions; {case number: recordings folder}."""
    sys.path.insert(0, str(THIRD_PARTY))
    try:
        import make_suite
        from gen.campaign import draw_campaign, log_campaign, simulate_campaigns, write_recordings
        from gen.cases import CASES, case_seed, omit_temps, omit_x
        from gen.effects import CATALOGUE
        from gen.nominal import Nominal
    finally:
        sys.path.remove(str(THIRD_PARTY))
    nominal = Nominal()
    jobs = {}
    for number in (20, 25):
        name, _kind, _target, size = CASES[number - 1]
        effects = [] if name is None else [(CATALOGUE[name], size)]
        jobs[number] = (draw_campaign(case_seed(number - 1), nominal), effects)
    runs, _ = simulate_campaigns(nominal, list(jobs.values()))
    root = tmp_path_factory.mktemp("third_party")
    folders = {}
    for (number, (campaign, effects)), run in zip(jobs.items(), runs, strict=True):
        logged = log_campaign(campaign, run, *make_suite.gains(campaign, effects))
        folders[number] = root / f"c{number}" / "recordings"
        write_recordings(folders[number], campaign, logged, nominal, omit_x(number - 1),
                         omit_temps(number - 1))
    return folders


def test_a_null_campaign_whose_logger_reads_stale_commands_is_not_unexplained(
        third_party, tmp_path):
    from clutch_gym.diagnose import diagnose

    result = diagnose(third_party[25], tmp_path / "out", progress=False, plots=False)
    stale = result["input_alignment"]["x_to_ref_mm_stale"]["samples"]
    assert len(stale) == 10 and sum(stale.values()) > 100
    # without the input's uncertainty this campaign read "unexplained": 1.2 noise sigmas of
    # engine-speed structure while slipping, all of it from the stale commands
    assert result["verdict"] in ("no_significant_mismatch", "explained")
    # a null's only campaign-wide physics is the ECU torque bias it carries
    assert {a["family"] for a in result["accepted"]} <= {"engine_torque_error"}
    assert "Stale command samples" in (tmp_path / "out" / "report.md").read_text()


def test_a_module_accepted_on_top_of_a_drag_stand_in_is_judged_again_without_it(
        third_party, tmp_path):
    from clutch_gym.diagnose import diagnose

    result = diagnose(third_party[20], tmp_path / "out", progress=False, plots=False)
    assert result["verdict"] == "unexplained"
    assert result["unexplained"][0]["candidates"][0]["kind"] == "open_clutch_drag"
    assert [s["module"] for s in result["stand_ins"]] == ["engine_torque_delay"]
    # what round 2 took on top of the engine delay (a grade: the drag's push on the car while
    # open) fails without it: nothing is mislabelled beside the drag
    assert result["accepted"] == []
    rejudged = [r for r in result["later_rounds"]
                if any("withheld as a stand-in" in why for why in r.get("reasons", []))]
    assert [(r["module"], r["round"]) for r in rejudged] == [("road_grade", 2)]


def test_a_replica_of_the_suite_draws_new_campaigns_on_seeds_nothing_else_uses():
    """``make_suite.py --replica R``: the blind check of the tool on the third-party generator
    rests on its campaigns being new (not the frozen suite's, not the null battery's)."""
    sys.path.insert(0, str(THIRD_PARTY))
    try:
        from gen.campaign import draw_campaign
        from gen.cases import CASES, case_seed
        from gen.nominal import Nominal
    finally:
        sys.path.remove(str(THIRD_PARTY))
    frozen = {case_seed(i) for i in range(len(CASES))}
    assert case_seed(0) == 3000 and case_seed(4) == 3068      # the frozen suite's seeds
    nulls = {7000 + 31 * i for i in range(100)}                 # third_party_nulls.py
    replicas = [{case_seed(i, r) for i in range(len(CASES))} for r in (1, 2, 3)]
    for seeds in replicas:
        assert len(seeds) == len(CASES)
        assert not seeds & frozen and not seeds & nulls
    assert not replicas[0] & replicas[1] and not replicas[1] & replicas[2]
    nominal = Nominal()
    a, b = draw_campaign(case_seed(4), nominal), draw_campaign(case_seed(4, 1), nominal)
    assert a["gain"] != b["gain"] and not np.allclose(a["veh"]["mass"], b["veh"]["mass"])

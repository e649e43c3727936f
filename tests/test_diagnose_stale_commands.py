"""A logger that reads the bearing command asynchronously to the TCU logs some samples a
cycle stale; the diagnosis carries that input error into the residuals' sigma
(``data.input_uncertainty``, thresholds.py twenty-fourth change)."""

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
def third_party_null(tmp_path_factory) -> Path:
    """The third-party generator's null campaign c25 (no position sensor; its logger reads
    the command 0.5 ms early one time in five, i.e. the previous cycle's value), written by
    the generator's own functions (validation/third_party_generator, not this project's)."""
    sys.path.insert(0, str(THIRD_PARTY))
    try:
        import make_suite
        from gen.campaign import draw_campaign, log_campaign, simulate_campaigns, write_recordings
        from gen.cases import case_seed, omit_temps, omit_x
        from gen.nominal import Nominal
    finally:
        sys.path.remove(str(THIRD_PARTY))
    i = 24
    nominal = Nominal()
    campaign = draw_campaign(case_seed(i), nominal)
    runs, _ = simulate_campaigns(nominal, [(campaign, [])])
    logged = log_campaign(campaign, runs[0], *make_suite.gains(campaign, []))
    folder = tmp_path_factory.mktemp("c25") / "recordings"
    write_recordings(folder, campaign, logged, nominal, omit_x(i), omit_temps(i))
    return folder


def test_a_null_campaign_whose_logger_reads_stale_commands_is_not_unexplained(
        third_party_null, tmp_path):
    from clutch_gym.diagnose import diagnose

    result = diagnose(third_party_null, tmp_path / "out", progress=False, plots=False)
    stale = result["input_alignment"]["x_to_ref_mm_stale"]["samples"]
    assert len(stale) == 10 and sum(stale.values()) > 100
    # without the input's uncertainty this campaign read "unexplained": 1.2 noise sigmas of
    # engine-speed structure while slipping, all of it from the stale commands
    assert result["verdict"] in ("no_significant_mismatch", "explained")
    # a null's only campaign-wide physics is the ECU torque bias it carries
    assert {a["family"] for a in result["accepted"]} <= {"engine_torque_error"}
    assert "Stale command samples" in (tmp_path / "out" / "report.md").read_text()

"""The concealed-effect cases diagnosed end to end through the ``clutch-gym`` command, shared
by test_diagnose_end_to_end_clutch.py and _driveline.py (two files so that pytest-xdist's two
workers diagnose them side by side: a file's module fixture runs on one worker)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from clutch_gym.cli import main as cli_main
from clutch_gym.diagnose import library as Lib

#: concealed effect (size 0.6) -> (the family it must be named as, the generator's seed)
CASES = {
    "fade_exponential": ("friction_fade", 301),
    "slip_stribeck": ("friction_slip_slope", 302),
    "kiss_drift_quadratic": ("kiss_point_drift", 303),
    "cushion_softening_nonlinear": ("cushion_stiffness", 304),
    "shaft_compliance": ("driveline_compliance", 305),
    "actuator_deadtime_2nd_order": ("actuator_dynamics", 306),
    "engine_torque_bias_delay": ("engine_torque_error", 307),
    "mass_grade": ("road_load_error", 308),
    "speed_sensor_gain": ("sensor_error", 309),
}


def diagnose_cases(root: Path, effects, plots=("fade_exponential",)) -> dict[str, Path]:
    """Generate and diagnose each effect's case with the command line; effect -> out folder."""
    outputs = {}
    for effect in effects:
        rec, out = root / effect / "rec", root / effect / "out"
        assert cli_main(["synth-recordings", "--effect", f"{effect}=0.6", "--seed",
                         str(CASES[effect][1]), "--out", str(rec)]) == 0
        args = ["diagnose", str(rec), "--out", str(out), "--quiet"]
        if effect not in plots:
            args.append("--no-plots")
        assert cli_main(args) == 0
        outputs[effect] = out
    return outputs


def check_named(out: Path, family: str) -> None:
    """The case's concealed family is named (or indistinguishable from the named one, with a
    separating experiment), ranked in the top 3, and the fit improves held out."""
    result = json.loads((out / "diagnosis.json").read_text())
    assert result["verdict"] != "no_significant_mismatch"
    assert result["accepted"], result["ranked"][:3]
    first = result["accepted"][0]
    # named first, or -- for the temperature-driven families, which these test drives leave
    # near-collinear (facing and cushion temperatures move together) -- reported as
    # indistinguishable from the first, with an experiment that would separate them
    alternatives = {Lib.BY_NAME[m].family for m in first["indistinguishable_from"]}
    assert first["family"] == family or (family in alternatives and first["experiment"])
    assert family in [r["family"] for r in result["ranked"][:3]]
    n = result["nrmse"]
    assert n["heldout_after"] < 0.8 * n["heldout_before"]
    assert n["heldout_free_after"] < n["heldout_free_before"]
    for p in result["accepted"][0]["params"].values():
        assert p["ci95"][0] <= p["value"] <= p["ci95"][1]


def end_to_end_tests(effects):
    """A test file's module fixture (``cli_cases``: its effects diagnosed once) and its
    parametrised test that each is named; bind both at the file's top level."""

    @pytest.fixture(scope="module")
    def cli_cases(tmp_path_factory):
        """The file's effects generated and diagnosed through the command, once."""
        return diagnose_cases(tmp_path_factory.mktemp("cli"), effects)

    @pytest.mark.parametrize("effect", effects)
    def test_concealed_effect_is_named_end_to_end(cli_cases, effect):
        check_named(cli_cases[effect], CASES[effect][0])

    return cli_cases, test_concealed_effect_is_named_end_to_end

"""The proving ground: the second, structurally independent generator of concealed-effect
recordings (clutch_gym.diagnose.proving_ground)."""

from __future__ import annotations

import argparse
import ast
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clutch_gym.diagnose.proving_ground import (
    EFFECTS,
    FAMILIES,
    IN_LIBRARY,
    OUT_OF_LIBRARY,
    add_cli,
    simulate_case,
    synthesize,
)
from clutch_gym.diagnose.proving_ground import campaign as CP
from clutch_gym.diagnose.proving_ground import effects as FX
from clutch_gym.diagnose.proving_ground import loop as LP
from clutch_gym.recordings import read_folder

PACKAGE = Path(__file__).resolve().parents[1] / "clutch_gym" / "diagnose" / "proving_ground"
FORBIDDEN = ("clutch_gym.plant", "clutch_gym.tcu", "clutch_gym.envs", "clutch_gym.diagnose")


def _digest(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def null_cases():
    return {seed: simulate_case((), seed=seed) for seed in (0, 1)}


@pytest.fixture(scope="module")
def small_case(tmp_path_factory):
    out = tmp_path_factory.mktemp("pg") / "case"
    key = synthesize(out, ["kiss_follows_facing=0.3", "torque_ripple=0.5"], seed=4,
                     n_launch=2, n_upshift=2)
    return out, key


# --------------------------------------------------------------------------------------
# Physical plausibility of the null case
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_null_case_is_plausible(null_cases, seed):
    case = null_cases[seed]
    assert len(case["runs"]) == 10
    for run in case["runs"]:
        s = run["summary"]
        rows = run["rows"]
        assert np.all(np.isfinite(rows)), run["name"]
        assert s["min_omega_e_rad_s"] > 70.0, (run["name"], s)      # no stall
        assert s["max_omega_e_rad_s"] < 600.0, (run["name"], s)
        assert s["final_locked"], (run["name"], s)
        assert s["breakaways_after_lock"] == 0, (run["name"], s)
        go = run["m"]["plan"][2]
        if run["manoeuvre"] == "launch":
            assert s["lock_time_s"] is not None and 0.8 < s["lock_time_s"] - go < 4.5, s
            assert s["final_gear"] == 1
            assert np.all(rows[:, LP.R_GEAR] == 1)
        else:
            assert s["final_gear"] == 2, (run["name"], s)
            assert s["gear_out_s"] is not None and s["gear_in_s"] is not None
            assert 0.08 < s["gear_in_s"] - s["gear_out_s"] < 0.4, s       # synchroniser
            assert s["lock_time_s"] > s["gear_in_s"]
            assert s["lock_time_s"] - s["gear_in_s"] < 1.5
            assert set(np.unique(rows[:, LP.R_GEAR])) == {0.0, 1.0, 2.0}
        dur = rows[-1, LP.R_T]
        assert 6.0 - 1e-9 <= dur <= 9.0 + 1e-9
    temps = sorted(r["m"]["theta_cm0_C"] for r in case["runs"] if r["manoeuvre"] == "launch")
    assert temps[0] < 130.0 and temps[-1] > 270.0                      # spread 80-320 C
    assert case["effect_to_noise"] == {} and case["total_effect_to_noise"] == 0.0


def test_open_loop_replay_reproduces_the_closed_loop():
    effects = ["kiss_follows_facing=0.5", "halfshaft_joint_friction=0.4",
               "actuator_rate_hysteresis=0.5", "engine_torque_lag_gain=0.5",
               "torque_ripple=0.5", "gearbox_backlash=0.5", "tooth_count=0.5"]
    case = simulate_case(effects, seed=2, n_launch=2, n_upshift=2, effect_to_noise=False)
    gain = 1.0 + case["campaign"]["ecu_bias"]
    sigma = case["campaign"]["speed_noise_rad_s"]
    for run in case["runs"]:
        ev = FX.effect_vector(case["effects"], gain, run["m"]["ripple_phase_rad"])
        rows, _, _ = CP._simulate(run["m"], ev, sigma, run["ticks"], CP._gears(run))
        cols = [LP.R_WE_NF, LP.R_WC_NF, LP.R_WE, LP.R_WC, LP.R_XA, LP.R_GEAR]
        np.testing.assert_array_equal(rows[:, cols], run["rows"][:, cols])


# --------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------


def test_same_seed_gives_byte_identical_files(tmp_path, small_case):
    out, _ = small_case
    again = tmp_path / "again"
    synthesize(again, ["kiss_follows_facing=0.3", "torque_ripple=0.5"], seed=4,
               n_launch=2, n_upshift=2)
    assert _digest(out) == _digest(again)
    other = tmp_path / "other"
    synthesize(other, ["kiss_follows_facing=0.3", "torque_ripple=0.5"], seed=5,
               n_launch=2, n_upshift=2)
    assert _digest(out)["pg_launch_01.csv"] != _digest(other)["pg_launch_01.csv"]


def test_files_read_back_and_validate(small_case):
    out, key = small_case
    recs, others = read_folder(out)
    assert [r.name for r in recs] == key["recordings"] == [
        "pg_launch_01", "pg_launch_02", "pg_upshift_01", "pg_upshift_02"]
    assert sorted(p.name for p in others) == ["answer_key.json", "vehicle.toml"]
    for rec in recs:
        cols = rec.columns()
        assert set(cols) == {"t_s", "omega_e_rad_s", "omega_c_rad_s", "T_e_Nm", "x_to_mm",
                             "x_to_ref_mm", "gear", "theta_cm_C", "theta_cs_C", "theta_a_C",
                             "T_fc_ref_Nm"}
        for name, a in cols.items():
            assert np.all(np.isfinite(a)), (rec.name, name)
        t = rec.t_s
        assert np.all(np.diff(t) > 0.0)
        assert t[0] == 0.0
        assert np.max(np.abs(t - 0.01 * np.arange(len(t)))) <= 0.0015 + 1e-9  # jitter
        for col, q in (("omega_e_rad_s", 0.125), ("omega_c_rad_s", 0.125), ("T_e_Nm", 1.0),
                       ("x_to_mm", 0.01)):
            v = cols[col] / q
            assert np.allclose(v, np.round(v), atol=1e-6), col
        assert np.all(rec.omega_c_rad_s >= 0.0)
        # noise on the speeds, but not more than a few tenths of a rad/s
        d2 = np.diff(rec.omega_e_rad_s, 2)
        sigma = np.median(np.abs(d2)) / 0.6745 / np.sqrt(6.0)
        assert 0.05 < sigma < 0.8
        # the TCU's temperature estimate is a slow, held channel
        changes = np.count_nonzero(np.diff(rec.theta_cm_C))
        assert 2 <= changes <= rec.duration_s * 1.3
        assert len(np.unique(rec.theta_a_C)) == 1
        side = rec.sidecar
        assert side["params"] == "vehicle.toml"
        assert side["manoeuvre"] in ("launch", "upshift")
        assert rec.name.split("_")[1] == side["manoeuvre"]
        assert side["known"] == {"mass_kg": 1300.0, "road_grade_rad": 0.0}
        assert side["tolerance"] == {"theta_cm_C": 10.0, "mass_kg": 26.0,
                                     "road_grade_rad": 0.003}
        assert set(side["initial"]) == {"theta_cm_C", "theta_a_C"}
        truth = key["nuisance"][rec.name]["theta_cm0_C"]
        assert side["initial"]["theta_cm_C"] != truth           # the TCU's estimate only
        assert abs(side["initial"]["theta_cm_C"] - truth) <= 6.1
        gears = set(np.unique(rec.gear))
        assert gears == ({1} if side["manoeuvre"] == "launch" else {0, 1, 2})


def test_file_variants(tmp_path):
    out = tmp_path / "v"
    key = synthesize(out, (), seed=3, n_launch=1, n_upshift=1, position_sensor=False,
                     temperature_channels=False, fmt="parquet", tolerances=False,
                     sample_period_s=0.02)
    recs, _ = read_folder(out)
    assert [r.path.suffix for r in recs] == [".parquet", ".parquet"]
    for rec in recs:
        assert rec.x_to_mm is None and rec.x_to_ref_mm is not None
        assert rec.theta_cm_C is None and rec.theta_cs_C is None
        assert rec.theta_a_C is not None
        assert abs(np.median(np.diff(rec.t_s)) - 0.02) < 1e-3
        assert "mass_kg" not in rec.sidecar["tolerance"]
    assert key["noise"]["sample_period_s"] == 0.02
    assert key["ecu_torque_gain"] == 1.0
    for nuisance in key["nuisance"].values():
        assert nuisance["mass_kg"] == 1300.0 and nuisance["road_grade_rad"] == 0.0


def test_answer_key_shape(small_case):
    out, key = small_case
    assert json.loads((out / "answer_key.json").read_text()) == key
    assert key["generator"] == "proving_ground" and key["seed"] == 4
    for k in ("effects", "total_effect_to_noise", "total_effect_to_noise_window_max",
              "noise", "nuisance", "ecu_torque_gain", "recordings"):
        assert k in key
    assert [e["name"] for e in key["effects"]] == ["kiss_follows_facing", "torque_ripple"]
    for e in key["effects"]:
        assert set(e) >= {"name", "family", "in_library", "size", "params", "effect_to_noise",
                          "effect_to_noise_window_max"}
        assert e["effect_to_noise"] > 0.0
        assert e["effect_to_noise_window_max"] >= e["effect_to_noise"]
    ripple = key["effects"][1]
    assert ripple["family"] == "out_of_library" and not ripple["in_library"]
    assert set(ripple["params"]["phase_rad"]) == set(key["recordings"])
    noise = key["noise"]
    assert noise["torque_delay_samples"] in (1, 2)
    assert 0.15 <= noise["speed_noise_rad_s"] <= 0.35
    assert noise["position_sensor"] is True and noise["temperature_channels"] is True
    assert noise["sample_period_s"] == 0.01
    assert 0.98 <= key["ecu_torque_gain"] <= 1.02
    assert set(key["nuisance"]) == set(key["recordings"])
    for n in key["nuisance"].values():
        assert abs(n["mass_kg"] / 1300.0 - 1.0) <= 0.02
        assert abs(n["road_grade_rad"]) <= 0.003
        assert 80.0 <= n["theta_cm0_C"] <= 320.0
    # the recordings themselves do not name the effect
    for p in out.glob("pg_*.toml"):
        text = p.read_text()
        assert "kiss" not in text and "ripple" not in text


# --------------------------------------------------------------------------------------
# Effects
# --------------------------------------------------------------------------------------


def test_effect_labels():
    assert set(IN_LIBRARY) | set(OUT_OF_LIBRARY) == set(EFFECTS)
    for name in IN_LIBRARY:
        assert EFFECTS[name].family in FAMILIES
    for name in OUT_OF_LIBRARY:
        assert EFFECTS[name].family == "out_of_library"
        assert EFFECTS[name].family not in FAMILIES
    assert {EFFECTS[n].family for n in IN_LIBRARY} == set(FAMILIES)
    assert {"gearbox_backlash", "torque_ripple", "fullload_droop"} <= set(OUT_OF_LIBRARY)
    for name, spec in EFFECTS.items():
        p0, p1 = spec.parameters(0.3), spec.parameters(1.0)
        assert set(p0) == set(p1) and spec.size_range == (0.0, 1.0), name


@pytest.mark.parametrize("name", list(EFFECTS))
def test_each_effect_changes_the_speeds(name):
    case = simulate_case([(name, 0.6)], seed=0)
    assert case["effect_to_noise"][name] > 1.0, name
    assert case["total_effect_to_noise"] == case["effect_to_noise"][name]
    for run in case["runs"]:
        assert np.all(np.isfinite(run["rows"])), (name, run["name"])


def test_bad_arguments():
    with pytest.raises(KeyError, match="unknown effect"):
        simulate_case(["no_such_effect"], n_launch=1, n_upshift=0)
    with pytest.raises(ValueError, match="outside"):
        simulate_case([("fade_logistic", 1.5)], n_launch=1, n_upshift=0)
    with pytest.raises(ValueError, match="whole number of milliseconds"):
        simulate_case((), sample_period_s=0.0105, n_launch=1, n_upshift=0)
    with pytest.raises(ValueError, match="at least one"):
        simulate_case((), n_launch=0, n_upshift=0)


def test_cli(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    add_cli(sub)
    args = parser.parse_args(["synth-proving-ground", "--effect", "tooth_count=0.4",
                              "--effect", "gap_drag", "--seed", "2", "--out",
                              str(tmp_path / "c"), "--launches", "1", "--upshifts", "1",
                              "--no-tolerances", "--sample-period", "0.01"])
    assert args.func(args) == 0
    key = json.loads((tmp_path / "c" / "answer_key.json").read_text())
    assert [(e["name"], e["size"]) for e in key["effects"]] == [("tooth_count", 0.4),
                                                                ("gap_drag", 0.6)]
    assert "synth-proving-ground: 2 recordings" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        parser.parse_args(["synth-proving-ground", "--effect", "nope", "--out", "x"])


# --------------------------------------------------------------------------------------
# Independence from the diagnosis tool and the other generator
# --------------------------------------------------------------------------------------


def test_sources_import_nothing_forbidden():
    for path in sorted(PACKAGE.glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: only siblings inside the package
                    assert node.level == 1, (path.name, node.module)
                    continue
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert not name.startswith(FORBIDDEN), (path.name, name)


def test_import_closure_has_no_forbidden_module():
    # clutch_gym.diagnose's own __init__ imports the tool: stub the parent package so only
    # the proving ground's dependency closure is loaded
    code = f"""
import sys, types
import clutch_gym
stub = types.ModuleType("clutch_gym.diagnose")
stub.__path__ = [{str(PACKAGE.parent)!r}]
sys.modules["clutch_gym.diagnose"] = stub
import clutch_gym.diagnose.proving_ground as pg
import clutch_gym.diagnose.proving_ground.cli
bad = sorted(m for m in sys.modules
             if m.startswith({FORBIDDEN!r}) and m != "clutch_gym.diagnose"
             and not m.startswith("clutch_gym.diagnose.proving_ground"))
print(",".join(bad))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", res.stdout


def test_null_truth_agrees_with_the_nominal_plant():
    """Without effects or tolerances the truth is the nominal physics: the project's plant,
    driven by the truth's own ticks (ECU torque, bearing command, gear request), follows it
    to integration differences (RK4 1 ms + Karnopp band vs Euler 2.5 ms + located events)."""
    from clutch_gym.plant import OMEGA_C, OMEGA_E, T_E, T_E_CMD, X_TO, X_TO_REF, Plant

    case = simulate_case((), seed=0, tolerances=False, effect_to_noise=False)
    sigma = case["campaign"]["speed_noise_rad_s"]
    diffs = []
    for run in case["runs"]:
        init, ticks, rows = run["m"]["init"], run["ticks"], run["rows"]
        plant = Plant(1, thermal_dynamics=True)
        plant.reset(engaged=run["manoeuvre"] == "upshift", omega_e=init[LP.I_WE],
                    theta_cm=init[LP.I_THCM], theta_cs=init[LP.I_THCS],
                    theta_a=init[LP.I_THA])
        s = plant.states[0]
        s[X_TO] = s[X_TO_REF] = init[LP.I_X]
        s[T_E] = s[T_E_CMD] = init[LP.I_TECU]
        we, wc = [s[OMEGA_E]], [s[OMEGA_C]]
        for k in range(len(ticks) - 1):
            if ticks[k, LP.K_TARGET] == 2:
                plant.request_gear(2)
            plant.step(ticks[k, LP.K_TECU], ticks[k, LP.K_XREF])
            we.append(s[OMEGA_E])
            wc.append(s[OMEGA_C])
        in_gear = rows[:, LP.R_GEAR] > 0      # the synchroniser's shape is its own
        d = np.r_[(rows[:, LP.R_WE] - we)[in_gear], (rows[:, LP.R_WC] - wc)[in_gear]]
        assert np.max(np.abs(d)) < 3.0, run["name"]
        diffs.append(d)
    rms = np.sqrt(np.mean(np.concatenate(diffs) ** 2))
    assert rms < 0.3 * sigma, rms

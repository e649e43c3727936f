"""Synthetic truth-plant recordings (clutch_gym.diagnose.synth): the null chain replays through
the nominal plant within the noise, every effect moves the speeds, files are reproducible and
well formed, and the CLI parses."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from clutch_gym.diagnose import synth as S
from clutch_gym.recordings import REQUIRED, read_folder, read_recording

SIGMA = S.SPEED_NOISE_RAD_S


@pytest.fixture(scope="module")
def null_case(tmp_path_factory):
    out = tmp_path_factory.mktemp("null")
    key = S.synthesize(out, [], seed=0)
    recs, others = read_folder(out)
    return out, key, recs, others, S.simulate_case([], seed=0)


def test_null_replay_through_nominal_plant(null_case):
    _, _, recs, _, case = null_case
    truth = {r.m.name: r.out for r in case["runs"]}
    for rec in recs:
        o = truth[rec.name]
        replay = S.replay_nominal(rec, omega0=(o[0, S.O_WE], o[0, S.O_WC]))
        measured = np.stack([rec.omega_e_rad_s, rec.omega_c_rad_s], axis=1)
        exact = np.stack([o[:, S.O_WE], o[:, S.O_WC]], axis=1)
        rms_meas = np.sqrt(np.mean((replay - measured) ** 2))
        rms_truth = np.sqrt(np.mean((replay - exact) ** 2))
        if rec.sidecar["manoeuvre"] == "launch":
            # the brief's bar, and the model-only error (truth without noise) well below it
            assert rms_meas < 1.5 * SIGMA, (rec.name, rms_meas)
            assert rms_truth < 0.3 * SIGMA, (rec.name, rms_truth)
        else:
            # upshifts: the plant starts the synchroniser on its 2.5 ms substep grid, the truth
            # exactly neutral_time after gear-out (up to ~2.5 rad/s on omega_c for ~0.1 s)
            assert rms_meas < 1.5 * SIGMA, (rec.name, rms_meas)
    # the default replay (launch from idle at rest, no truth needed) meets the bar as well
    rec = next(r for r in recs if r.sidecar["manoeuvre"] == "launch")
    replay = S.replay_nominal(rec)
    measured = np.stack([rec.omega_e_rad_s, rec.omega_c_rad_s], axis=1)
    assert np.sqrt(np.mean((replay - measured) ** 2)) < 1.5 * SIGMA


def test_null_recordings_are_well_formed(null_case):
    out, key, recs, others, case = null_case
    assert {p.name for p in others} == {"vehicle.toml", "answer_key.json"}
    assert key["effects"] == [] and key["total_effect_to_noise"] == 0.0
    assert sorted(key["recordings"]) == sorted(r.name for r in recs)
    assert json.loads((out / "answer_key.json").read_text()) == key
    kinds = [r.sidecar["manoeuvre"] for r in recs]
    assert kinds.count("launch") == 6 and kinds.count("upshift") == 4
    for rec in recs:
        cols = rec.columns()
        for c in (*REQUIRED, "x_to_mm", "x_to_ref_mm", "theta_cm_C", "theta_cs_C", "theta_a_C",
                  "T_fc_ref_Nm"):
            assert c in cols, (rec.name, c)
        assert rec.sidecar["params"] == "vehicle.toml"
        assert set(rec.sidecar["initial"]) == {"theta_cm_C", "theta_cs_C", "theta_a_C"}
        assert 6.0 <= rec.duration_s <= 10.0, rec.duration_s
        dt = np.diff(rec.t_s)
        assert (dt > 0).all()
        assert dt.min() >= 0.008 - 1e-12 and dt.max() <= 0.012 + 1e-12
        assert abs(np.median(dt) - 0.01) < 5e-4
        assert rec.omega_e_rad_s.min() > 80.0  # no stall
        # quantisation of the sensor channels
        assert np.allclose(rec.omega_e_rad_s * 10, np.round(rec.omega_e_rad_s * 10))
        assert np.allclose(rec.T_e_Nm * 2, np.round(rec.T_e_Nm * 2))
        assert np.allclose(rec.x_to_mm * 200, np.round(rec.x_to_mm * 200))
        slip_end = np.abs(rec.omega_e_rad_s[-20:] - rec.omega_c_rad_s[-20:]).mean()
        assert slip_end < 1.0, (rec.name, slip_end)  # locked up at the end
        if rec.sidecar["manoeuvre"] == "upshift":
            assert rec.gear[0] == 1 and rec.gear[-1] == 2 and (rec.gear == 0).any()
        else:
            assert (rec.gear == 1).all()
    for run in case["runs"]:
        assert run.out[-1, S.O_LOCKED] == 1.0, run.m.name
    # initial facing temperatures spread over the range
    theta = sorted(r.initial("theta_cm_C") for r in recs if r.sidecar["manoeuvre"] == "launch")
    assert theta[0] < 120.0 and theta[-1] > 250.0


@pytest.mark.parametrize("name", sorted(S.EFFECTS))
def test_each_effect_moves_the_speeds(name):
    case = S.simulate_case([(name, 0.8)], seed=0)
    ratio = case["effect_to_noise"][name]
    if name == "judder":
        # judder acts only while slipping (~1/4 of the samples) and, in the rigid truth
        # driveline, mostly on the light engine side: strong locally, diluted overall
        assert case["effect_to_noise_window_max"][name] > 3.0
        assert ratio > 1.0
    else:
        assert ratio > 3.0, (name, ratio)
    zero = S.simulate_case([(name, 0.0)], seed=0, n_launch=2, n_upshift=1)
    assert zero["effect_to_noise"][name] == 0.0


def test_size_zero_is_the_null_truth():
    null = S.simulate_case([], seed=3, n_launch=1, n_upshift=1)
    zero = S.simulate_case([("shaft_compliance", 0.0), ("judder", 0.0)], seed=3, n_launch=1,
                           n_upshift=1)
    for a, b in zip(null["runs"], zero["runs"], strict=True):
        np.testing.assert_array_equal(a.out, b.out)


def test_two_effects(tmp_path):
    key = S.synthesize(tmp_path, [("shaft_compliance", 0.5), ("backlash", 0.5)], seed=1,
                       n_launch=2, n_upshift=1)
    assert [e["family"] for e in key["effects"]] == ["driveline_compliance", "out_of_library"]
    assert [e["in_library"] for e in key["effects"]] == [True, False]
    assert all(e["effect_to_noise"] > 1.0 for e in key["effects"])
    assert key["total_effect_to_noise"] > 1.0
    assert key["effects"][0]["params"]["first_mode_hz"] == pytest.approx(3.0 / 0.5 ** 0.5)


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_reproducible(tmp_path):
    a = _files_of(tmp_path / "a", seed=5)
    b = _files_of(tmp_path / "b", seed=5)
    c = _files_of(tmp_path / "c", seed=6)
    assert a == b
    assert a.keys() == c.keys()
    assert a["launch_01.csv"] != c["launch_01.csv"]


def _files_of(folder, seed):
    S.synthesize(folder, [("open_drag", 0.5)], seed=seed, n_launch=1, n_upshift=1)
    return _files(folder)


def test_options_and_parquet(tmp_path):
    S.synthesize(tmp_path, [], seed=2, n_launch=1, n_upshift=1, position_sensor=False,
                 temperature_channels=False, fmt="parquet")
    rec = read_recording(tmp_path / "launch_01.parquet")
    assert rec.x_to_mm is None and rec.theta_cm_C is None and rec.theta_cs_C is None
    assert rec.x_to_ref_mm is not None and rec.theta_a_C is not None
    with pytest.raises(ValueError, match="unknown effect"):
        S.synthesize(tmp_path, [("nonsense", 0.5)])
    with pytest.raises(ValueError, match="outside"):
        S.synthesize(tmp_path, [("judder", 1.5)])


def test_effect_specs():
    for name, spec in S.EFFECTS.items():
        assert spec.name == name
        assert spec.in_library == (spec.family != "out_of_library")
        prm = spec.parameters(0.8)
        assert isinstance(prm, dict) and prm
        json.dumps(prm)
    assert S.EFFECTS["slip_stribeck"].parameters(-0.5)["gain"] < 0


def test_cli_parses():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    S.add_cli(sub)
    args = parser.parse_args(["synth-recordings", "--effect", "fade_exponential=0.5",
                              "--effect", "mass_grade", "--out", "X"])
    assert args.effect == [("fade_exponential", 0.5), ("mass_grade", 0.6)]
    assert str(args.out) == "X" and args.seed == 0 and args.format == "csv"
    assert args.launches == 6 and args.upshifts == 4 and callable(args.func)
    args = parser.parse_args(["synth-recordings", "--effect", "none", "--out", "Y",
                              "--no-position-sensor", "--format", "parquet"])
    assert args.effect == [None] and args.no_position_sensor
    with pytest.raises(SystemExit):
        parser.parse_args(["synth-recordings", "--effect", "warp_drive", "--out", "X"])


def test_cli_runs(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    S.add_cli(sub)
    args = parser.parse_args(["synth-recordings", "--effect", "judder=0.4", "--out",
                              str(tmp_path), "--launches", "1", "--upshifts", "1"])
    assert args.func(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and "judder=0.4" in lines[0]
    assert lines[1].endswith("answer_key.json")
    key = json.loads((tmp_path / "answer_key.json").read_text())
    assert key["effects"][0]["name"] == "judder"


# ---- per-run tolerances -------------------------------------------------------------------


def test_tolerances_off_is_unchanged():
    plain = S.simulate_case([("open_drag", 0.5)], seed=4, n_launch=1, n_upshift=1)
    off = S.simulate_case([("open_drag", 0.5)], seed=4, n_launch=1, n_upshift=1,
                          tolerances=False)
    on = S.simulate_case([("open_drag", 0.5)], seed=4, n_launch=1, n_upshift=1,
                         tolerances=True)
    assert off["nuisance"] == {} and plain["effect_to_noise"] == off["effect_to_noise"]
    for a, b, c in zip(plain["runs"], off["runs"], on["runs"], strict=True):
        assert a.m.nuisance is None and b.m.nuisance is None and c.m.nuisance is not None
        for name in ("out", "tcmd", "tfcref", "xref", "reqgear"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        # the tolerance draws have their own streams: ticks, noise and the driver are the same
        for name in ("t", "init", "dp", "noise_e", "noise_c"):
            np.testing.assert_array_equal(getattr(a.m, name), getattr(c.m, name))
        assert a.m.judder_phase == c.m.judder_phase
        # ... while the truth speeds are not
        assert not np.array_equal(a.out[:, [S.O_WE, S.O_WC]], c.out[:, [S.O_WE, S.O_WC]])


def test_tolerances_null_case_speeds_differ_and_ecu_gain():
    off = S.simulate_case([], seed=2, n_launch=1, n_upshift=1)
    on = S.simulate_case([], seed=2, n_launch=1, n_upshift=1, tolerances=True)
    assert on["effect_to_noise"] == {} and on["total_effect_to_noise"] == 0.0
    gains = {u.ecu_torque_gain for u in on["nuisance"].values()}
    assert len(gains) == 1  # one campaign-wide ECU bias
    gain = gains.pop()
    assert 0.98 <= gain <= 1.02 and gain != 1.0
    for a, b in zip(off["runs"], on["runs"], strict=True):
        d = np.abs(a.out[:, S.O_WC] - b.out[:, S.O_WC])
        assert d.max() > 3 * SIGMA, (a.m.name, d.max())
        # the engine delivers gain x the ECU torque; the logged estimate stays the ECU's
        te, crank = b.out[:-1, S.O_TEST], b.out[:-1, S.O_TCRANK]
        np.testing.assert_allclose(crank, gain * te, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(a.out[:-1, S.O_TCRANK], a.out[:-1, S.O_TEST], atol=1e-9)


def test_tolerances_compose_with_mass_grade():
    from clutch_gym import layout as L
    from clutch_gym.diagnose.synth.effects import _P0, _build, _resolve
    from clutch_gym.diagnose.synth.tolerances import _apply
    from clutch_gym.params import pack

    # mass_grade's payload multiplies the run's mass, its grade adds to the run's grade
    u = S.Nuisance(mass_factor=1.01, road_grade_rad=-0.002, ecu_torque_gain=0.99)
    ev, pv = _build(_resolve([("mass_grade", 0.5)]), pack(_P0))
    _apply(u, ev, pv)
    m0 = _P0.vehicle.mass_kg
    assert pv[L.VEHICLE_MASS_KG] == pytest.approx(m0 * 1.15 * 1.01)
    assert pv[L.VEHICLE_ROAD_GRADE_RAD] == pytest.approx(0.03 - 0.002)
    assert ev[S.E_HILL] == 1.0 and ev[S.E_ENG_GAIN] == pytest.approx(0.99)
    assert u.mass_kg == pytest.approx(m0 * 1.01)


def test_tolerances_sidecars_and_answer_key(tmp_path):
    key = S.synthesize(tmp_path / "on", [("mass_grade", 0.3)], seed=1, n_launch=2, n_upshift=1,
                       tolerances=True)
    recs, _ = read_folder(tmp_path / "on")
    m0 = S.effects._P0.vehicle.mass_kg
    for rec in recs:
        assert rec.known("mass_kg") == m0 and rec.known("road_grade_rad") == 0.0
        assert rec.tolerance("mass_kg") == pytest.approx(0.02 * m0)
        assert rec.tolerance("road_grade_rad") == pytest.approx(0.003)
    assert key["tolerances"] is True
    assert 0.98 <= key["ecu_torque_gain"] <= 1.02
    assert sorted(key["nuisance"]) == sorted(key["recordings"])
    masses = [v["mass_kg"] for v in key["nuisance"].values()]
    grades = [v["road_grade_rad"] for v in key["nuisance"].values()]
    assert all(0.98 * m0 <= m <= 1.02 * m0 for m in masses)
    assert all(abs(g) <= 0.003 for g in grades)
    assert len(set(masses)) == len(masses) and len(set(grades)) == len(grades)
    # nuisance is not an effect; the effect's marginal ratio is still computed
    assert [e["name"] for e in key["effects"]] == ["mass_grade"]
    assert key["effects"][0]["effect_to_noise"] > 3.0
    assert json.loads((tmp_path / "on" / "answer_key.json").read_text()) == key
    # without tolerances: no [tolerance] table, no tolerance keys in the answer key
    off = S.synthesize(tmp_path / "off", [], seed=1, n_launch=1, n_upshift=0)
    rec = read_recording(tmp_path / "off" / "launch_01.csv")
    assert "tolerance" not in rec.sidecar and rec.tolerance("mass_kg") is None
    assert not {"tolerances", "nuisance", "ecu_torque_gain"} & off.keys()


def test_cli_tolerances(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    S.add_cli(sub)
    args = parser.parse_args(["synth-recordings", "--out", "X"])
    assert args.tolerances is False
    args = parser.parse_args(["synth-recordings", "--tolerances", "--out", str(tmp_path),
                              "--launches", "1", "--upshifts", "0"])
    assert args.func(args) == 0
    assert "tolerances" in capsys.readouterr().out
    key = json.loads((tmp_path / "answer_key.json").read_text())
    assert key["tolerances"] is True and list(key["nuisance"]) == ["launch_01"]

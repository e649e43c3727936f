"""The sim-to-real loop (issue 13): the real-car stepping adapter and ``clutch-gym sim2real``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from clutch_gym import layout as L
from clutch_gym.baselines.pi import DEFAULT_GAINS
from clutch_gym.envs.core import OBS_NAMES
from clutch_gym.eval import real_car as RC
from clutch_gym.eval import sim2real as S
from clutch_gym.params import ClutchParams, pack
from clutch_gym.physics.driveline import engine_inertia

_I = {n: k for k, n in enumerate(OBS_NAMES)}


class Constant:
    """A controller holding one action (torque mode, no temperatures)."""

    name = "constant"
    action_mode = "torque"
    observe_temperature = False

    def __init__(self, action):
        self.action = np.asarray(action, dtype=np.float32)
        self.compute_times = []

    def reset(self, seed=None):
        self.compute_times = []

    def act(self, observation, info):
        return self.action.copy()


# --------------------------------------------------------------------------------------
# the stepping adapter
# --------------------------------------------------------------------------------------


def test_open_clutch_engine_follows_its_torque_balance():
    """No effects, clutch open (request 0 N m -> the cold kiss point): the true engine speed
    is J_e dw/dt = T_crank - b_e w with the ECU torque in force each period, and the vehicle
    stays at rest."""
    p = ClutchParams()
    pv = pack(p)
    car = RC.RealCar(effects=())
    t_req = 30.0
    a_e = 2.0 * (t_req - p.engine.torque_min_Nm) / (
        p.engine.torque_max_Nm - p.engine.torque_min_Nm) - 1.0
    drive = car.drive(Constant([a_e, -1.0]), 80.0, 80.0, max_steps=60)
    tr = drive.trajectory
    col = {n: k for k, n in enumerate(RC.TRAJECTORY)}
    j_e = float(engine_inertia(pv))
    b_e = p.driveline.engine_damping_Nms_rad
    dt = p.scenario.control_period_s
    w = tr[0, col["omega_e"]]
    previous = float(pv[L.ENGINE_DELIVERED_TORQUE_GAIN] * tr[0, col["T_e"]]
                     + pv[L.ENGINE_DELIVERED_TORQUE_OFFSET_NM])
    allowed = 1e-6
    for k in range(len(tr) - 1):
        torque = float(pv[L.ENGINE_DELIVERED_TORQUE_GAIN] * tr[k + 1, col["T_e"]]
                       + pv[L.ENGINE_DELIVERED_TORQUE_OFFSET_NM])
        w = torque / b_e + (w - torque / b_e) * math.exp(-b_e * dt / j_e)
        # the truth takes a new torque over the first half millisecond of its period (its
        # RK4 interpolates the stage inputs): at most that much speed of the step
        allowed += 0.5e-3 * abs(torque - previous) / j_e
        previous = torque
        assert abs(tr[k + 1, col["omega_e"]] - w) <= allowed
    assert tr[-1, col["omega_e"]] > tr[0, col["omega_e"]] + 20.0   # it did rev up
    assert np.all(tr[:, col["omega_c"]] == 0.0) and np.all(tr[:, col["omega_w"]] == 0.0)
    # the sensors read the truth to within their noise and resolution
    seen = drive.observations[:, _I["omega_e_rad_s"]]
    assert np.abs(seen[5:] - tr[5:len(seen), col["omega_e"]]).max() < 4.0


def test_observation_layout_matches_the_env():
    """The first observation on the real car is the env's first observation (set-points,
    command, previous actions, gear, phase exactly; speeds and bearing within the sensors'
    noise), and the layout (length, slip = difference) is the env's."""
    import gymnasium as gym

    import clutch_gym  # noqa: F401

    env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=(144.0, 110.0),
                   fidelity="vehicle")
    obs_env, _ = env.reset(seed=0)
    car = RC.RealCar()
    drive = car.drive(Constant([-0.5, -1.0]), 144.0, 110.0, max_steps=30)
    o = drive.observations
    assert o.shape[1] == len(obs_env) == 14
    exact = ("omega_e_sp_rad_s", "omega_c_sp_rad_s", "x_to_ref_mm", "prev_action_engine",
             "prev_action_clutch", "gear", "phase", "time_in_phase_s")
    for name in exact:
        assert o[0, _I[name]] == pytest.approx(obs_env[_I[name]], abs=1e-5), name
    assert o[0, _I["omega_e_rad_s"]] == pytest.approx(obs_env[_I["omega_e_rad_s"]], abs=1.5)
    assert o[0, _I["x_to_mm"]] == pytest.approx(obs_env[_I["x_to_mm"]], abs=0.06)
    np.testing.assert_allclose(o[:, 2], o[:, 0] - o[:, 1], atol=1e-4)
    # the previous action of step k is the action of step k - 1
    np.testing.assert_allclose(o[1:, _I["prev_action_engine"]], -0.5, atol=1e-6)
    # set-points follow the env's launch ramp over time
    assert np.all(np.diff(o[:, _I["omega_e_sp_rad_s"]]) > 0)


def test_commands_are_the_envs_action_mapping():
    """commands() gives the engine request and bearing command the env's step applies."""
    import gymnasium as gym

    import clutch_gym  # noqa: F401
    from clutch_gym import plant as P

    pv = pack(ClutchParams())
    for mode in ("torque", "position"):
        env = gym.make("ClutchGym/Launch-v0", temperatures="80_80", action_mode=mode)
        env.reset(seed=0)
        a = np.array([0.3, -0.2], dtype=np.float32)
        env.step(a)
        s = env.unwrapped.core.states[0]
        t_e, x_ref, _ = RC.commands(a, pv, pv, mode == "position")
        assert s[P.T_E_CMD] == pytest.approx(t_e, rel=1e-6)
        assert s[P.X_TO_REF] == pytest.approx(x_ref, rel=1e-6)


def test_concealed_effects_change_the_car():
    """The same controller drives the car with and without the concealed campaign
    differently; bad effect names are refused by name."""
    from clutch_gym.baselines.pi import PISlipController

    ctl = PISlipController()
    plain = RC.RealCar(effects=()).drive(ctl, 275.0, 213.0, max_steps=300)
    real = RC.RealCar().drive(ctl, 275.0, 213.0, max_steps=300)
    diff = np.abs(plain.trajectory[:, 1] - real.trajectory[:, 1]).max()
    assert diff > 2.0
    with pytest.raises(ValueError, match="unknown real-car effect 'nope'"):
        RC.RealCar(effects=({"name": "nope"},))


def test_oracle_parameters_are_the_car_as_far_as_the_file_states_it():
    """The oracle's parameter file carries each concealed effect in the field the diagnosis
    writes it to, and says what it cannot state; driven open loop (a held torque request) at
    a hot facing, the simulator on it follows the car far closer than the nominal one."""
    from clutch_gym.eval.sim2real import sim_drive

    nominal = ClutchParams()
    car = RC.RealCar()
    oracle, not_stated = car.effects.oracle_params(nominal)
    assert np.allclose(oracle.friction.fade_temperature_C,
                       np.asarray(nominal.friction.fade_temperature_C) - 30.0)
    assert oracle.actuator.dead_time_s == 0.025
    assert oracle.engine.delivered_torque_gain == 1.02
    assert (oracle.compliance.halfshaft_stiffness_Nm_rad,
            oracle.compliance.halfshaft_damping_Nms_rad) == (8190.0, 52.0)
    import dataclasses

    from clutch_gym.params import SECTIONS

    moved = {(sec, k) for sec in SECTIONS
             for k, v in dataclasses.asdict(getattr(oracle, sec)).items()
             if v != dataclasses.asdict(getattr(nominal, sec))[k]}
    assert moved == {("friction", "fade_temperature_C"), ("actuator", "dead_time_s"),
                     ("engine", "delivered_torque_gain"),
                     # the car's ECU has no transport delay or manifold lag
                     ("engine", "torque_delay_s"), ("engine", "torque_lag_rise_s"),
                     ("engine", "torque_lag_fall_s"),
                     ("compliance", "halfshaft_stiffness_Nm_rad"),
                     ("compliance", "halfshaft_damping_Nms_rad"),
                     ("compliance", "damper_stage1_angle_rad")}
    assert any("no clutch damper" in n for n in not_stated)
    _, pg = RC.CarEffects.from_list(
        [{"name": "torque_ripple", "params": {"size": 0.5}}]).oracle_params(nominal)
    assert any(n.startswith("torque_ripple (size 0.5)") for n in pg)

    held = Constant([0.6, 0.4])
    drive = car.drive(held, 275.0, 213.0, mass_kg=nominal.vehicle.mass_kg,
                      road_grade_rad=0.0, tcu_params=nominal, seed=3, max_steps=200)

    def distance(params):
        sim = sim_drive(held, params, 275.0, 213.0, seed=3)["trajectory"]
        n = min(len(sim), len(drive.trajectory))
        return float(np.sqrt(np.mean((sim[1:n, 1] - drive.trajectory[1:n, 1]) ** 2)))

    assert distance(oracle) < 0.5 * distance(nominal)


class TorqueSteps(Constant):
    """Clutch open, the engine torque request stepping between two levels every 0.3 s."""

    def __init__(self):
        super().__init__([0.0, -1.0])
        self.k = 0

    def reset(self, seed=None):
        super().reset(seed)
        self.k = 0

    def act(self, observation, info):
        self.k += 1
        return np.array([0.2 if (self.k // 30) % 2 else -0.6, -1.0], dtype=np.float32)


def test_the_oracle_engine_answers_a_torque_request_as_the_cars_does():
    """The car's ECU delivers a torque request at once (rate limit only); the vehicle
    simulator's engine has a transport delay and a manifold lag. The oracle's file states
    the car's (no delay, no lag): with the clutch open and the request stepping, the
    oracle simulator's engine speed follows the car's, the nominal one's falls behind."""
    from clutch_gym.eval.sim2real import sim_drive

    nominal = ClutchParams()
    car = RC.RealCar()
    oracle, _ = car.effects.oracle_params(nominal)
    assert (oracle.engine.torque_delay_s, oracle.engine.torque_lag_rise_s,
            oracle.engine.torque_lag_fall_s) == (0.0, 0.0, 0.0)
    ctl = TorqueSteps()
    drive = car.drive(ctl, 80.0, 80.0, mass_kg=nominal.vehicle.mass_kg, road_grade_rad=0.0,
                      tcu_params=nominal, seed=3, max_steps=150)

    def distance(params):
        sim = sim_drive(ctl, params, 80.0, 80.0, seed=3)["trajectory"]
        n = min(len(sim), len(drive.trajectory), 150)
        return float(np.sqrt(np.mean((sim[1:n, 1] - drive.trajectory[1:n, 1]) ** 2)))

    assert distance(oracle) < 1.0 < 10.0 < distance(nominal)


# --------------------------------------------------------------------------------------
# clutch-gym sim2real --quick
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    from clutch_gym.cli import main

    out = tmp_path_factory.mktemp("s2r") / "out"
    rc = main(["sim2real", "--out", str(out), "--quick", "--quiet"])
    assert rc == 0
    return out, json.loads((out / "sim2real.json").read_text())


def test_quick_json_shape(quick):
    out, data = quick
    assert {"truth_effects", "diagnosis", "runs"} <= set(data)
    assert {"verdict", "accepted"} <= set(data["diagnosis"])
    assert data["diagnosis"]["verdict"] in ("no_significant_mismatch", "explained",
                                            "unexplained", "insufficient_excitation")
    assert [e["name"] for e in data["truth_effects"]] == [
        "fade_onset_earlier", "actuator_dead_time", "ecu_torque_bias",
        "softer_halfshaft"]
    keys = ("controller", "stage", "theta_cm", "launch_engaged", "launch_time_s",
            "upshift_time_s", "jerk_rms_m_s3", "stalled", "tracking_rmse_rad_s")
    for r in data["runs"]:
        assert set(keys) <= set(r)
        assert r["stage"] in ("nominal", "corrected")
        assert isinstance(r["launch_engaged"], bool) and isinstance(r["stalled"], bool)
        assert r["tracking_rmse_rad_s"] > 0.0
        # the gear change (clutch open, speeds set by the gearbox) adds error to the whole
        # drive's figure; without it what is left is the clutch controller's
        if r["upshift_time_s"] is not None:
            assert 0.0 < r["tracking_rmse_outside_gear_change_rad_s"] < r["tracking_rmse_rad_s"]
    stages = {(r["controller"], r["stage"]) for r in data["runs"]}
    assert stages == {(c, s) for c in ("ppo", "mpc_offset_free", "pi")
                      for s in ("nominal", "corrected")}
    temps = {r["theta_cm"] for r in data["runs"]}
    assert len(temps) == 2
    for name in ("sim2real.md", "speeds_ppo.png", "speeds_mpc_offset_free.png",
                 "speeds_pi.png", "diagnosis/diagnosis.json", "diagnosis/fitted_params.toml"):
        assert (out / name).is_file(), name
    md = (out / "sim2real.md").read_text()
    assert data["diagnosis"]["verdict"] in md and "corrected" in md
    # the oracle stage: the same re-design on the car's true parameters, kept out of "runs"
    ora = data["oracle"]
    assert ClutchParams.from_toml(out / ora["params"]).actuator.dead_time_s == 0.025
    assert {(r["controller"], r["stage"]) for r in ora["runs"]} == {
        (c, "oracle") for c in ("ppo", "mpc_offset_free", "pi")}
    assert {r["theta_cm"] for r in ora["runs"]} == temps
    assert (out / ora["finetune"] / "manifest.json").is_file()
    for c, per in data["comparison"].items():
        assert {"nominal", "corrected", "oracle"} <= set(per), c
        assert isinstance(per["oracle_lower_tracking_error"], bool)
    assert "oracle" in md and "cannot state" in md
    # the car's engine answers a request at once: the recordings log the request beside the
    # ECU's torque, the diagnosis identifies that and the corrected file carries it
    assert data["undiagnosable"] == []
    engine = data["diagnosis"]["engine_response"]
    assert engine["identified"] and engine["written"]
    corrected_engine = ClutchParams.from_toml(out / "diagnosis" / "fitted_params.toml").engine
    for name in ("torque_delay_s", "torque_lag_rise_s", "torque_lag_fall_s"):
        assert getattr(corrected_engine, name) < 0.003, name
        assert getattr(ClutchParams.from_toml(out / ora["params"]).engine, name) == 0.0
    assert "the car's engine answers a torque request at once" in md
    assert "the diagnosis found that the engine answers a torque request after 0 ms" in md
    # what each concealed effect costs the nominal designs: the same drives with it taken out
    costs = data["effect_costs"]
    names = [e["name"] for e in data["truth_effects"]]
    for c in ("ppo", "mpc_offset_free", "pi"):
        assert set(costs[c]) == {"none"} | {f"without {n}" for n in names}
        assert costs[c]["none"]["removed"] == names
        assert all(0 <= v["engagements"] <= 2 * v["drives"] for v in costs[c].values())
        real = data["comparison"][c]["nominal"]["mean_tracking_rmse_rad_s"]
        # taking the whole campaign out changes the car the design drives
        assert costs[c]["none"]["mean_tracking_rmse_rad_s"] != pytest.approx(real, abs=0.05)
    assert "What each concealed effect costs" in md


def test_quick_tuned_controllers_are_designed_on_each_simulator_and_checked_on_the_car(
        quick):
    """The PI's gains and the offset-free MPC's weights are chosen on each stage's simulator
    (design_tuning) and the controller that drives the car in that stage has them; every
    candidate was also driven on the car, and each simulator's agreement with it is
    reported."""
    out, data = quick
    md = (out / "sim2real.md").read_text()
    assert set(data["tuning_design"]) == {"pi", "mpc_offset_free"}
    for name, block in data["tuning_design"].items():
        assert set(block["stages"]) == {"nominal", "corrected", "oracle"}
        n_cand = len(S.tuning_candidates(name))
        assert len(block["candidates"]) == n_cand == 27
        for st, d in block["stages"].items():
            sims = [c["simulator"][st] for c in block["candidates"]]
            # the choice is the best the simulator saw among the feasible ones: no better
            # candidate that also engages as often (the hand-set one, index 13, is feasible)
            assert d["sim_mean_tracking_rmse_rad_s"] == pytest.approx(sims[d["chosen"]])
            assert d["sim_mean_tracking_rmse_rad_s"] <= sims[n_cand // 2] + 1e-12
            assert block["candidates"][d["chosen"]]["tuning"] == d["tuning"]
            ag = block["agreement"]
            assert -1.0 <= ag["pearson"][st] <= 1.0 and -1.0 <= ag["spearman"][st] <= 1.0
            assert 1 <= ag["car_rank_of_chosen"][st] <= n_cand
            # the hand-set candidate is always feasible; the chosen one is feasible
            assert block["candidates"][n_cand // 2]["feasible"][st]
            assert block["candidates"][d["chosen"]]["feasible"][st]
            assert 0 <= d["better_and_feasible"] <= d["better_than_hand_set"] < n_cand
        assert all(c["car_mean_tracking_rmse_rad_s"] > 0 for c in block["candidates"])
        # the stage's drives are the chosen design's: its simulated drives, rerun in the
        # stage's simulator beside each car drive, average to the design search's figure
        for st in ("nominal", "corrected"):
            sim = [r["simulator"]["tracking_rmse_rad_s"] for r in data["runs"]
                   if r["controller"] == name and r["stage"] == st]
            assert np.mean(sim) == pytest.approx(
                block["stages"][st]["sim_mean_tracking_rmse_rad_s"], rel=1e-9)
        assert f"## The {name} design on each simulator" in md


def test_an_mpc_tuning_scales_the_slipping_controllers_weights_and_nothing_else():
    """design_tuning's MPC candidates scale MPC1's and MPC3's input and input-rate weights
    and set the references' overshoot; MPC2 (engaged) and the output weights keep the
    controller's own tuning, and the hand-set candidate is the registry's controller."""
    from clutch_gym.baselines.mpc import PAPER_TUNING
    from clutch_gym.baselines.mpc_offset_free import OFFSET_FREE_TUNING

    for name, base in (("mpc_offset_free", OFFSET_FREE_TUNING), ("mpc_thermal", PAPER_TUNING)):
        cands = S.tuning_candidates(name)
        hand = S.build_tuned(name, None, cands[len(cands) // 2])
        ref = S.build_controller(name, None)
        assert type(hand) is type(ref) and hand.name == ref.name == name
        for mpc in ("mpc1", "mpc3"):
            assert getattr(hand, mpc).tuning == getattr(ref, mpc).tuning
        assert hand.overshoot == ref.overshoot
        tuned = S.build_tuned(name, None, {"mpc1_weight_factor": 2.0,
                                           "mpc3_weight_factor": 0.5,
                                           "overshoot_rad_s": 7.5})
        for mpc, key, f in (("mpc1", "MPC1", 2.0), ("mpc3", "MPC3", 0.5)):
            t = getattr(tuned, mpc).tuning
            assert t.input_weight == pytest.approx([f * w for w in base[key].input_weight])
            assert t.input_rate_weight == pytest.approx(
                [f * w for w in base[key].input_rate_weight])
            assert t.output_weight == base[key].output_weight
            assert t.prediction_horizon == base[key].prediction_horizon
        assert tuned.mpc2[1].tuning == base["MPC2"] and tuned.overshoot == 7.5
    with pytest.raises(ValueError, match="no design search"):
        S.tuning_candidates("ppo")


def test_quick_discussion_says_each_controllers_own_reason_once(quick):
    """Each controller's bullet in the discussion carries its own explanation: the PPO
    fine-tune's caveat under PPO only, the rigid-model one under the MPC and the PI."""
    out, _ = quick
    md = (out / "sim2real.md").read_text()
    bullets = {b.split("**")[0]: b.split("\n- ")[0].split("\n\n")[0]
               for b in md.split("\n- **")[1:]}
    assert set(bullets) >= {"ppo", "mpc_offset_free", "pi"}
    assert md.count("the PPO fine-tune is a token one") == 1
    assert "the PPO fine-tune is a token one" in bullets["ppo"]
    for c in ("mpc_offset_free", "pi"):
        assert "rigid 2-state model" in bullets[c] and "PPO" not in bullets[c], c
    assert "Its gains are its design" in bullets["pi"]
    assert "Its weights and overshoot are its design" in bullets["mpc_offset_free"]


def test_pi_design_refuses_a_candidate_that_engages_fewer_launches(monkeypatch):
    """design_tuning takes the lowest simulated tracking error only among candidates that stall
    no more often, engage as many launches and jerk no more than the hand-set gains: a lower
    error bought by not engaging, by a stall or with comfort does not win."""
    cands = S.tuning_candidates("pi")
    hand = len(cands) // 2
    assert cands[hand] == pytest.approx(DEFAULT_GAINS)

    def fake_drive(controller, params, theta_cm, theta_cs, seed=0):
        i = next(k for k, g in enumerate(cands) if g["engine_gain"] == controller.engine_gain
                 and g["slip_gain"] == controller.slip_gain
                 and g["slip_integral"] == controller.slip_integral)
        hot = theta_cm > 300.0  # every candidate, the hand-set one too, stalls there
        return {"tracking_rmse_rad_s": 10.0 - 0.1 * i, "launch_engaged": i != 26,
                "stalled": hot or (i == 25), "jerk_rms_m_s3": 9.0 if i == 24 else 5.0}

    monkeypatch.setattr(S, "sim_drive", fake_drive)
    d = S.design_tuning("pi", None, [(80.0, 80.0), (350.0, 250.0)])
    # 26 engages fewer, 25 stalls once more, 24 jerks more than the hand-set gains: all
    # three track better, all three are refused; the stall every candidate shares is not
    assert d["chosen"] == 23
    assert d["tuning"] == cands[23]
    assert d["candidates"][hand]["stalls"] == 1 and d["candidates"][hand]["feasible"]


def test_ppo_design_keeps_a_fine_tune_only_where_its_simulator_says_it_is_better(
        monkeypatch):
    """design_ppo applies the PI's rule with the shipped policy as the reference: a
    fine-tuned policy that tracks better in the simulator but engages a launch fewer is
    refused; one that tracks better and gives up nothing is taken; with neither, the shipped
    policy stays."""
    class FakeAgent:
        def __init__(self, path):
            self.path = path

    monkeypatch.setattr("clutch_gym.training.agent.PPOAgent.load",
                        classmethod(lambda cls, path, name=None: FakeAgent(path)))
    figures = {}  # policy -> (tracking, engages the hot launch, jerk)

    def fake_drive(controller, params, theta_cm, theta_cs, seed=0):
        rmse, hot_engaged, jerk = figures[controller.path]
        return {"tracking_rmse_rad_s": rmse, "jerk_rms_m_s3": jerk, "stalled": False,
                "launch_engaged": theta_cm < 300.0 or hot_engaged}

    monkeypatch.setattr(S, "sim_drive", fake_drive)
    temps = [(80.0, 80.0), (350.0, 250.0)]
    cands = {"shipped": "A", "fine-tuned, best evaluation": "B", "fine-tuned, final": "C"}
    figures.update(A=(40.0, True, 5.0), B=(39.0, True, 5.0), C=(35.0, False, 5.0))
    d = S.design_ppo(None, cands, temps)
    assert d["label"] == "fine-tuned, best evaluation" and d["policy"] == "B"
    assert [r["feasible"] for r in d["candidates"]] == [True, True, False]
    figures.update(B=(41.0, True, 5.0), C=(38.0, True, 5.5))  # worse; better but jerkier
    d = S.design_ppo(None, cands, temps)
    assert d["label"] == "shipped" and d["chosen"] == 0


def test_a_design_that_stalls_does_not_win_by_the_tracking_of_its_cut_short_drives():
    """choose_design puts stalls before tracking: a reference that stalls (its stalled
    drives end early, their tracking error small) loses to a feasible candidate that does not
    stall, however much better its own tracking figure; among equal stalls tracking decides,
    launches being a constraint (no fewer than the reference's) and not a rank."""
    def row(rmse, stalls, launches, jerk=5.0):
        return {"mean_tracking_rmse_rad_s": rmse, "stalls": stalls,
                "launches_engaged": launches, "mean_jerk_rms_m_s3": jerk}

    rows = [row(40.0, 2, 3), row(52.0, 0, 4), row(44.0, 0, 4), row(30.0, 1, 3)]
    assert S.choose_design(rows, 0) == 2
    assert all(r["feasible"] for r in rows)
    rows = [row(40.0, 0, 3), row(45.0, 0, 4), row(35.0, 0, 3), row(20.0, 0, 4, jerk=6.0),
            row(10.0, 0, 2)]
    # 3 jerks more, 4 engages fewer than the reference; 2 tracks best of the rest
    assert S.choose_design(rows, 0) == 2
    assert [r["feasible"] for r in rows] == [True, True, True, False, False]
    rows = [row(40.0, 0, 4), row(38.0, 0, 4), row(35.0, 1, 4)]
    assert S.choose_design(rows, 0) == 1            # 2 stalls more than the reference
    # comfort is compared at the resolution the car's per-run mass spread gives jerk: 1 %
    # more is no more, 3 % more is
    assert S.JERK_RESOLUTION == S.MASS_TOL == 0.02
    rows = [row(40.0, 0, 4), row(38.0, 0, 4, jerk=5.05), row(36.0, 0, 4, jerk=5.15)]
    assert S.choose_design(rows, 0) == 1
    assert [r["feasible"] for r in rows] == [True, True, False]


def test_quick_ppo_is_chosen_on_the_corrected_simulator(quick):
    """The corrected PPO is design_ppo's choice among the shipped policy and the fine-tune's
    policies, and sim2real.json says which one drove the car."""
    out, data = quick
    for stage, chosen in (("corrected", data["finetune"]["chosen"]),
                          ("oracle", data["oracle"]["ppo_policy"])):
        st = data["ppo_design"]["stages"][stage]
        labels = [c["label"] for c in st["candidates"]]
        assert labels[0] == "shipped" and labels[-1] == "fine-tuned, final"
        assert st["candidates"][0]["feasible"]
        assert st["policy"] == chosen
        assert chosen.startswith("shipped:") or (out / chosen / "manifest.json").is_file()
        final = st["candidates"][-1]["policy"]
        assert (out / final / "manifest.json").is_file()
        # the check after the choice: every candidate drove the car as well
        for c in st["candidates"]:
            assert c["car"]["drives"] == 2 and 0 <= c["car"]["engagements"] <= 4
            assert c["car"]["mean_tracking_rmse_rad_s"] > 0.0
    # the chosen candidate's car figures are the corrected stage's drives
    chosen = next(c for c in data["ppo_design"]["stages"]["corrected"]["candidates"]
                  if c["policy"] == data["finetune"]["chosen"])
    rows = [r for r in data["runs"] if r["controller"] == "ppo" and r["stage"] == "corrected"]
    assert chosen["car"]["mean_tracking_rmse_rad_s"] == pytest.approx(
        np.mean([r["tracking_rmse_rad_s"] for r in rows]))
    assert "design_ppo" in (out / "sim2real.md").read_text()


def test_quick_real_car_is_not_the_nominal_simulator(quick):
    """The nominal MPC's drive on the real car differs measurably from the same drive in
    the nominal simulator."""
    _, data = quick
    for r in data["runs"]:
        if r["controller"] == "mpc_offset_free" and r["stage"] == "nominal":
            sim = r["simulator"]
            assert abs(r["tracking_rmse_rad_s"] - sim["tracking_rmse_rad_s"]) > 1.0 or abs(
                r["jerk_rms_m_s3"] - sim["jerk_rms_m_s3"]) > 1.0


def test_quick_recordings_are_readable_and_diagnosed(quick):
    from clutch_gym.params import ClutchParams
    from clutch_gym.recordings import read_folder

    out, data = quick
    recs, _ = read_folder(out / "recordings" / "nominal")
    assert len(recs) == 6
    for rec in recs:
        assert rec.x_to_mm is not None and rec.x_to_ref_mm is not None
        assert rec.sidecar["manoeuvre"] == "launch_upshift"
        assert np.all(np.diff(rec.t_s) > 0)
    assert len(read_folder(out / "recordings" / "corrected")[0]) == 6
    diag = json.loads((out / "diagnosis" / "diagnosis.json").read_text())
    assert diag["verdict"] == data["diagnosis"]["verdict"]
    assert [a["module"] for a in diag["accepted"]] == [
        a["module"] for a in data["diagnosis"]["accepted"]]
    ClutchParams.from_toml(out / "diagnosis" / "fitted_params.toml")
    assert (out / "ppo_finetune" / "policy" / "manifest.json").is_file()


def test_quick_rerun_replaces_an_earlier_output(quick, capsys):
    """An earlier sim2real folder may be given again; a foreign folder or a file may not."""
    from clutch_gym.cli import main

    out, _ = quick
    foreign = out.parent / "foreign"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    assert main(["sim2real", "--out", str(foreign), "--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("clutch-gym sim2real: --out")
    assert (foreign / "keep.txt").read_text() == "mine"
    afile = out.parent / "afile"
    afile.write_text("x")
    assert main(["sim2real", "--out", str(afile), "--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a folder" in err[0]


@pytest.mark.parametrize("argv, needle", [
    (["--quick"], "--out"),
    (["--out", "x", "--bogus"], "unrecognized"),
    (["--out", "x", "--controllers", "nope"], "--controllers: unknown nope"),
    (["--out", "x", "--finetune-steps", "-3"], "--finetune-steps must be >= 0"),
])
def test_bad_arguments_one_line(tmp_path, capsys, argv, needle):
    from clutch_gym.cli import main

    argv = [a if a != "x" else str(tmp_path / "o") for a in argv]
    with pytest.raises(SystemExit) if needle in ("--out", "unrecognized") else _nullctx():
        rc = main(["sim2real", *argv])
        assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "o").exists()


class _nullctx:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_a_command_delay_found_by_the_alignment_names_the_actuator():
    from clutch_gym.eval.sim2real import family_match

    truth = [{"name": "actuator_dead_time", "family": "actuator_dynamics"},
             {"name": "ecu_torque_bias", "family": "engine_torque_error"}]
    late = {"x_to_ref_mm": {"delay_s": 0.02, "actuator_dead_time_s": 0.02}}
    rows = family_match(truth, [], alignment=late)
    assert rows[0]["named"] and "20 ms" in rows[0]["modules"][0]
    assert not rows[1]["named"]
    # a command logged late against the position: the diagnosis put no dead time in the file
    rows = family_match(truth, [], alignment={"x_to_ref_mm": {"delay_s": -0.01}})
    assert not rows[0]["named"] and "why_not" in rows[0]


def test_outside_gear_change_drops_request_to_second_gear_in():
    from clutch_gym.eval.real_car import outside_gear_change, tracking_rmse

    t = np.arange(10) * 0.5
    gear = np.array([1, 1, 1, 1, 0, 0, 2, 2, 2, 2])
    keep = outside_gear_change(t, gear, request_time_s=1.5)
    assert keep.tolist() == [True, True, True, False, False, False, True, True, True, True]
    # never in 2nd after the request (a stall in neutral): everything after it is dropped
    assert outside_gear_change(t, np.ones(10), 1.5).tolist() == [True] * 3 + [False] * 7
    we, sp = np.zeros(10), np.zeros(10)
    wc = np.where(keep, 1.0, 100.0)
    assert tracking_rmse(we, wc, sp, sp, keep=keep) == pytest.approx(np.sqrt(0.5))
    assert tracking_rmse(we, wc, sp, sp) == pytest.approx(np.sqrt((3 * 100.0 ** 2 + 7) / 20))
    # the real car's and the env's trajectories share the columns tracking_metrics reads
    from clutch_gym.eval.rollout import TRAJECTORY_COLUMNS

    assert RC.TRAJECTORY[:5] == TRAJECTORY_COLUMNS[:5] == (
        "time", "omega_e", "omega_c", "omega_e_sp", "omega_c_sp")

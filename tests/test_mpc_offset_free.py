"""The offset-free and adaptive MPCs (clutch_gym/baselines/mpc_offset_free.py, estimation.py).

Closed loop on the paper plant with the temperature-blind TCU, against the paper MPC in the
same scenario; the estimators on data from the plant's own physics functions (the ZOH
driveline, eq. 4) with known injected errors.
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import clutch_gym  # noqa: F401  (registers the ids)
from clutch_gym.baselines.estimation import (
    ClutchMapEstimator,
    DisturbanceKalmanFilter,
    augmented_model,
    engine_side_clutch_torque,
    load_disturbance_model,
)
from clutch_gym.baselines.mpc import PAPER_TUNING, SwitchedMPC
from clutch_gym.baselines.mpc_offset_free import AdaptiveMPC, OffsetFreeMPC
from clutch_gym.baselines.protocol import Controller
from clutch_gym.baselines.registry import CONTROLLERS, make
from clutch_gym.envs.core import N_OBS_BASE
from clutch_gym.eval.rollout import TRAJECTORY_COLUMNS, run_episode
from clutch_gym.params import ClutchParams, pack
from clutch_gym.physics.clutch import clutch_torque
from clutch_gym.physics.cushion import kiss_point_mm
from clutch_gym.physics.driveline import discrete_model

ENV_ID = "ClutchGym/LaunchUpshift-v0"
PV = pack(ClutchParams())
DT = ClutchParams().scenario.control_period_s


def _episode(ctl, temperatures, noise=0.0, seed=0):
    """Metrics and the final launch slip of one episode; the env never shows temperatures."""
    env = gymnasium.make(ENV_ID, temperatures=temperatures, action_mode=ctl.action_mode,
                         observe_temperature=False, sensor_noise=noise)
    seen = []
    act = ctl.act

    def checked_act(observation, info):
        seen.append(len(observation))
        return act(observation, info)

    ctl.act = checked_act
    try:
        traj, info, _ = run_episode(env, ctl, seed=seed)
    finally:
        env.close()
        del ctl.act
    assert set(seen) == {N_OBS_BASE}  # no temperature element was there to read
    return info["metrics"], traj


@pytest.fixture(scope="module")
def hot():
    """The three controllers at (350, 250) C, no noise."""
    return {name: _episode(make(name), (350.0, 250.0))
            for name in ("mpc_paper", "mpc_offset_free", "mpc_adaptive")}


# ---- closed loop ---------------------------------------------------------------------------
def test_offset_free_closes_the_slip_offset_the_paper_mpc_leaves(hot):
    paper, _ = hot["mpc_paper"]
    assert np.isnan(paper["engagement_time_s"])  # the paper's failure: a slip offset
    for name in ("mpc_offset_free", "mpc_adaptive"):
        m, _ = hot[name]
        assert not np.isnan(m["engagement_time_s"]), f"{name}: launch not engaged at (350, 250)"
        assert not np.isnan(m["upshift_time_s"]), f"{name}: upshift not engaged at (350, 250)"
        assert not m["stalled"] and m["success"]


def test_neither_reads_true_temperatures(hot):
    for cls in (OffsetFreeMPC, AdaptiveMPC):
        ctl = cls()
        assert ctl.observe_temperature is False
        assert isinstance(ctl, Controller)
    # the episodes of ``hot`` ran with observe_temperature=False (checked in _episode)
    assert hot["mpc_adaptive"][0]["success"]


@pytest.mark.parametrize("temperatures", [(80.0, 80.0), (275.0, 213.0)])
def test_speed_noise_jerk_at_most_a_third_of_the_paper_mpc(temperatures):
    paper, _ = _episode(SwitchedMPC(), temperatures, noise=0.5, seed=3)
    for cls in (OffsetFreeMPC, AdaptiveMPC):
        m, _ = _episode(cls(), temperatures, noise=0.5, seed=3)
        assert m["success"] and not m["stalled"]
        assert m["jerk_rms_m_s3"] <= paper["jerk_rms_m_s3"] / 3.0, (
            f"{cls.__name__}: jerk {m['jerk_rms_m_s3']:.1f} vs paper "
            f"{paper['jerk_rms_m_s3']:.1f} m/s^3")


def test_heavy_car_uphill_at_80_engages():
    """1600 kg on a 3 % grade at (80, 80): the paper MPC's launch never locks; the
    offset-free one engages without stalling, also built for a 1300 kg car it is not."""
    heavy = ClutchParams().replace(vehicle={"mass_kg": 1600.0, "road_grade_rad": 0.03})
    light = ClutchParams().replace(vehicle={"road_grade_rad": 0.03})
    results = {}
    for name, known in (("mpc_paper", heavy), ("mpc_offset_free", heavy),
                        ("mpc_offset_free_1300", light)):
        ctl = make(name.removesuffix("_1300"), known)
        env = gymnasium.make(ENV_ID, temperatures=(80.0, 80.0), params=heavy,
                             action_mode=ctl.action_mode)
        _, info, _ = run_episode(env, ctl, seed=0, record=False)
        env.close()
        results[name] = info["metrics"]
    assert np.isnan(results["mpc_paper"]["engagement_time_s"])
    for name in ("mpc_offset_free", "mpc_offset_free_1300"):
        assert results[name]["success"] and not results[name]["stalled"], name


@pytest.mark.parametrize("temperatures,launch", [((80.0, 80.0), True), ((350.0, 250.0), False)])
def test_vehicle_fidelity_engages_without_stalling(temperatures, launch):
    """The compliant driveline with engine delay/lag and actuator dead time (fidelity
    "vehicle"): the filter measures the clutch side's momentum speed and predicts with the
    delivered torques, so neither controller reads the shuffle as a clutch-torque error and
    stalls the engine (both did, in every run, before); the upshift locks. At (350, 250) on
    the level road the hot launch does not lock within the episode for any MPC here, the
    paper's included (an open item), so there only the stall and the upshift are checked."""
    for cls in (OffsetFreeMPC, AdaptiveMPC):
        ctl = cls()
        env = gymnasium.make(ENV_ID, temperatures=temperatures, action_mode=ctl.action_mode,
                             observe_temperature=False, fidelity="vehicle")
        _, info, _ = run_episode(env, ctl, seed=0, record=False)
        env.close()
        m = info["metrics"]
        assert not m["stalled"], f"{cls.__name__} stalled at {temperatures}"
        if launch:
            assert not np.isnan(m["engagement_time_s"]), f"{cls.__name__}: launch"
        assert not np.isnan(m["upshift_time_s"]), f"{cls.__name__}: upshift at {temperatures}"


def _locked_first_gear_error(traj, metrics, params):
    """Largest |omega_e - omega_e_sp| [rad/s] from 0.5 s after the launch locks to the upshift
    request, and the samples it is taken over."""
    t, we, we_sp = (traj[:, TRAJECTORY_COLUMNS.index(c)] for c in ("time", "omega_e",
                                                                    "omega_e_sp"))
    window = (t > metrics["engagement_time_s"] + 0.5) & (t < params.scenario.upshift_request_s)
    return float(np.max(np.abs(we - we_sp)[window])), int(window.sum())


def test_locked_driveline_has_no_limit_cycle_behind_a_lagging_engine():
    """On the vehicle plant (compliant driveline; an engine with a 30 ms delay and a 100 ms
    manifold lag) Table II's dead-beat MPC2 overshoots every lock-up into a limit cycle of
    the whole car (engine speed 50-100 rad/s off its set-point); the offset-free MPC's locked
    driveline (OFFSET_FREE_TUNING's rate weight and 1 s horizon, the momentum speed, a slow
    load estimate) keeps the locked engine on its set-point."""
    params = ClutchParams()
    results = {}
    for label, ctl in (("offset_free", OffsetFreeMPC()), ("adaptive", AdaptiveMPC()),
                       ("table_ii", OffsetFreeMPC(tuning={"MPC2": PAPER_TUNING["MPC2"]}))):
        env = gymnasium.make(ENV_ID, temperatures=(200.0, 154.3), action_mode=ctl.action_mode,
                             observe_temperature=False, fidelity="vehicle", sensor_noise=0.5)
        traj, info, _ = run_episode(env, ctl, seed=0)
        env.close()
        m = info["metrics"]
        assert not np.isnan(m["engagement_time_s"]), label
        error, samples = _locked_first_gear_error(traj, m, params)
        assert samples > 200, label
        results[label] = (error, m["jerk_rms_m_s3"])
    for label in ("offset_free", "adaptive"):
        error, jerk = results[label]
        assert error < 25.0 and jerk < 20.0, f"{label}: {results[label]}"
    error, jerk = results["table_ii"]
    assert error > 50.0 and jerk > 40.0, f"Table II's MPC2 no longer cycles: {results}"


def test_momentum_speed_is_the_rigid_models_clutch_speed():
    """The filter's clutch measurement, J_cs w = (J_c + J_a1) omega_c + (J_a2 + J_w) omega_w
    / r, equals omega_c on the rigid plant (omega_w = omega_c / r) and lies between the disc
    and the wheel speed (referred) when the compliance twists."""
    ctl = OffsetFreeMPC()
    o = np.zeros(N_OBS_BASE)
    idx = {n: k for k, n in enumerate(clutch_gym.envs.core.OBS_NAMES)}
    r_w = ctl.params.vehicle.wheel_radius_m
    for gear in (1, 2):
        r = ctl._ratio[gear]
        o[idx["omega_e_rad_s"]], o[idx["omega_c_rad_s"]] = 150.0, 120.0
        o[idx["vehicle_speed_m_s"]] = 120.0 / r * r_w
        y, _ = ctl._measurement(o, gear)
        assert y[1] == pytest.approx(120.0, rel=1e-12)
        o[idx["omega_c_rad_s"]] = 130.0  # the disc ahead of the wheels: the shaft twists
        y, _ = ctl._measurement(o, gear)
        assert 120.0 < y[1] < 120.0 + 0.05 * 10.0  # the disc is ~2 % of the momentum


def test_load_disturbance_filter_separates_clutch_error_and_load():
    """On the ZOH model with the engine torque known: an error on the clutch torque (seen
    by the engine shaft) and on the road load (seen only by the driven side) are told apart."""
    gear = 1
    a, b, _ = discrete_model(PV, gear, engaged=False, dt=DT)
    kf = DisturbanceKalmanFilter({0: load_disturbance_model(PV, gear, False, DT)}, 0.5, 0.02,
                                 (2.0, 5.0), (50.0, 150.0))
    rng = np.random.default_rng(5)
    d_fc, d_w = -30.0, 60.0
    x = np.array([250.0, 120.0])
    estimates = []
    for k in range(800):
        u = np.array([90.0 + 10.0 * np.sin(0.05 * k), 80.0 + 20.0 * np.cos(0.03 * k)])
        kf.update(x + rng.normal(0.0, 0.5, 2))
        estimates.append(kf.disturbance.copy())
        kf.predict(0, u, 40.0)
        x = a @ x + b[:, 0] * u[0] + b[:, 1] * (u[1] + d_fc) + b[:, 2] * (40.0 + d_w)
    d_hat = np.mean(estimates[-200:], axis=0)
    assert d_hat[0] == pytest.approx(d_fc, abs=3.0)
    assert d_hat[1] == pytest.approx(d_w, abs=25.0)  # at the wheels: 1/r as strong a signal


# ---- the Kalman filter on the linear model ---------------------------------------------------
@pytest.mark.parametrize("gear", [1, 2])
def test_kalman_disturbance_converges_to_injected_bias(gear):
    """Simulate the plant's ZOH model with a constant input bias d on (T_e, T_fc) and 0.5
    rad/s speed noise; the filter's d estimate converges to it."""
    a, b, _ = discrete_model(PV, gear, engaged=False, dt=DT)
    models = {(gear, False): augmented_model(PV, gear, False, DT)}
    kf = DisturbanceKalmanFilter(models, 0.5, 0.02, (0.5, 2.0), (20.0, 50.0))
    rng = np.random.default_rng(1)
    d_true = np.array([6.0, -35.0])  # N m: engine torque error, a weaker clutch
    x = np.array([250.0, 120.0])
    estimates = []
    for k in range(600):
        u = np.array([90.0 + 10.0 * np.sin(0.05 * k), 80.0 + 20.0 * np.cos(0.03 * k)])
        w = 40.0
        kf.update(x + rng.normal(0.0, 0.5, 2))
        estimates.append(kf.disturbance.copy())
        kf.predict((gear, False), u, w)
        x = a @ x + b[:, :2] @ (u + d_true) + b[:, 2] * w
    d_hat = np.mean(estimates[-100:], axis=0)
    np.testing.assert_allclose(d_hat, d_true, atol=2.0)


def test_kalman_filtered_speeds_beat_the_measurement():
    gear = 1
    a, b, _ = discrete_model(PV, gear, engaged=False, dt=DT)
    kf = DisturbanceKalmanFilter({0: augmented_model(PV, gear, False, DT)}, 0.5, 0.02,
                                 (0.5, 2.0), (20.0, 50.0))
    rng = np.random.default_rng(2)
    x = np.array([200.0, 50.0])
    err_kf, err_meas = [], []
    for _ in range(400):
        u = np.array([80.0, 70.0])
        y = x + rng.normal(0.0, 0.5, 2)
        kf.update(y)
        err_kf.append(kf.speeds - x)
        err_meas.append(y - x)
        kf.predict(0, u, 30.0)
        x = a @ x + b[:, :2] @ u + b[:, 2] * 30.0
    rms_kf = np.sqrt(np.mean(np.square(err_kf[100:]), axis=0))
    rms_meas = np.sqrt(np.mean(np.square(err_meas[100:]), axis=0))
    assert np.all(rms_kf < 0.75 * rms_meas)


# ---- the clutch-map estimator -------------------------------------------------------------------
def test_engine_side_torque_inverts_the_zoh_engine_row():
    a, b, _ = discrete_model(PV, 1, engaged=False, dt=DT)
    w0, t_e, t_fc = 180.0, 95.0, 72.5
    w1 = a[0, 0] * w0 + b[0, 0] * t_e + b[0, 1] * t_fc
    assert engine_side_clutch_torque(w0, w1, t_e, a, b) == pytest.approx(t_fc, abs=1e-9)


@pytest.mark.parametrize("scale,theta_cs,expansion", [(0.7, 213.0, 3.0e-4),
                                                      (0.45, 250.0, 1.0e-3)])
def test_map_estimator_recovers_kiss_shift_and_mu_scale(scale, theta_cs, expansion):
    """Torques from the plant's eq. (4) (``clutch_torque``) for a clutch with friction scale
    ``scale`` and a hot cushion (kiss point advanced by the thermal expansion), at the
    calibration facing temperature (no fade), plus 2 N m noise: the estimator, which knows
    only the cold nominal clutch, recovers s = scale and dx = the kiss-point advance. (With
    the ~14 N m of one engine-side sample at 0.5 rad/s speed noise, s and dx trade off along
    a nearly flat valley of the progressive cushion curve: the map is then still right, the
    pair less so.)"""
    nominal = ClutchParams().replace(cushion={"expansion_mm_per_K": expansion})
    truth = nominal.replace(friction={"scale": scale})
    pv_nom, pv_true = pack(nominal), pack(truth)
    t_ref = float(pv_nom[clutch_gym.layout.TCU_CALIBRATION_TEMPERATURE_C])
    dx_true = float(kiss_point_mm(t_ref, pv_nom) - kiss_point_mm(theta_cs, pv_nom))
    assert dx_true > 0.1  # a real shift to find
    est = ClutchMapEstimator(pv_nom, torque_noise_Nm=2.0, forgetting=0.999)
    rng = np.random.default_rng(4)
    kiss = float(kiss_point_mm(theta_cs, pv_true))
    for _ in range(1500):
        x = rng.uniform(kiss, kiss + 2.5)  # over the cushion's travel
        slip = rng.uniform(5.0, 150.0)
        t = float(clutch_torque(x, theta_cs, t_ref, slip, pv_true))
        est.update(x, slip, t + rng.normal(0.0, 2.0))
    s_hat, dx_hat = est.theta
    assert s_hat == pytest.approx(scale, abs=0.03)
    assert dx_hat == pytest.approx(dx_true, abs=0.05)
    # the corrected inversion then commands the position that gives the requested torque
    for request in (20.0, 60.0, 100.0):
        x_ref = est.position_for_torque(request, 40.0)
        got = float(clutch_torque(x_ref, theta_cs, t_ref, 40.0, pv_true))
        assert got == pytest.approx(request, rel=0.08, abs=2.0)


# ---- registry --------------------------------------------------------------------------------
def test_registry_builds_the_new_controllers_for_params():
    heavy = ClutchParams().replace(vehicle={"mass_kg": 1600.0})
    for name, cls in (("mpc_offset_free", OffsetFreeMPC), ("mpc_adaptive", AdaptiveMPC)):
        ctl = CONTROLLERS[name](heavy)
        assert isinstance(ctl, cls) and ctl.name == name
        assert ctl.params.vehicle.mass_kg == 1600.0
    assert make("mpc_adaptive").action_mode == "position"
    assert make("mpc_offset_free").action_mode == "torque"
    with pytest.raises(ValueError, match="unknown controller"):
        make("mpc_nope")

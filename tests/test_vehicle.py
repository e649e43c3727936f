"""Vehicle fidelity: compliance, engine and actuator dynamics, comfort metrics (issue 10)."""

import gymnasium as gym
import numpy as np
import pytest
from numpy.testing import assert_allclose

import clutch_gym  # noqa: F401
from clutch_gym import comfort, plant
from clutch_gym import layout as L
from clutch_gym.params import ClutchParams, ParameterError, pack
from clutch_gym.physics import compliance as C
from clutch_gym.plant import Plant

PV = pack(ClutchParams())


# ---- compliance physics ------------------------------------------------------------------
def test_damper_curve_is_continuous_odd_and_inverted():
    a1, a2 = PV[L.COMPLIANCE_DAMPER_STAGE1_ANGLE_RAD], PV[L.COMPLIANCE_DAMPER_STOP_ANGLE_RAD]
    for corner in (a1, a2):
        below, above = C.damper_spring_torque(corner - 1e-9, PV), C.damper_spring_torque(
            corner + 1e-9, PV)
        assert abs(above - below) < 1e-4
    phi = np.linspace(-0.4, 0.4, 161)
    t = np.array([C.damper_spring_torque(x, PV) for x in phi])
    assert_allclose(t, -t[::-1], atol=1e-12)
    assert np.all(np.diff(t) > 0)
    back = np.array([C.damper_twist_for_torque(x, PV) for x in t])
    assert_allclose(back, phi, atol=1e-12)
    # the stop stiffens it: past the stop the slope is the stop's
    assert C.damper_stiffness(a2 + 0.01, PV) == PV[L.COMPLIANCE_DAMPER_STOP_STIFFNESS_NM_RAD]


def test_damper_potential_is_the_integral_of_its_torque():
    phi = np.linspace(0.0, 0.35, 3501)
    t = np.array([C.damper_spring_torque(x, PV) for x in phi])
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (t[1:] + t[:-1]) * np.diff(phi))])
    pot = np.array([C.damper_potential_J(x, PV) for x in phi])
    assert_allclose(pot, integral, rtol=1e-5, atol=1e-6)


def test_first_mode_in_the_shuffle_band():
    """Issue 10: the first shuffle mode of a small/mid car lies at 2-6 Hz in 1st."""
    f1 = C.first_mode_hz(PV, 1)
    f2 = C.first_mode_hz(PV, 2)
    assert 2.0 <= f1 <= 6.0
    assert f2 > f1        # a smaller ratio refers less engine inertia to the wheels


def test_compliance_step_is_stable_on_the_stop_and_splits_the_twist():
    """A stiff stop and a 2.5 ms step: the linearly implicit split neither oscillates nor
    diverges; the total twist moves by exactly rel_rate * h; the node's torque balances."""
    ratio = 12.6
    phi_d, phi_s = 0.3, 0.0              # damper on its stop, shaft relaxed: far from balance
    total0 = phi_d / ratio + phi_s
    for _ in range(400):
        phi_d, phi_s = C.compliance_step(phi_d, phi_s, 0.0, ratio, 0.0025, PV)
    assert_allclose(phi_d / ratio + phi_s, total0, rtol=1e-12)
    # equilibrium: r * K_d(phi_d) = k_s * phi_s
    assert_allclose(ratio * C.damper_spring_torque(phi_d, PV),
                    PV[L.COMPLIANCE_HALFSHAFT_STIFFNESS_NM_RAD] * phi_s, rtol=1e-6)
    # in neutral nothing holds the node: both relax to zero
    d, s = 0.3, 0.05
    for _ in range(400):
        d, s = C.compliance_relax(d, s, 0.0025, PV)
    assert abs(d) < 1e-6 and abs(s) < 1e-9


def test_compliance_parameters_are_validated():
    with pytest.raises(ParameterError, match="damper_stage1_angle_rad"):
        ClutchParams().replace(compliance={"damper_stage1_angle_rad": 0.3})
    with pytest.raises(ParameterError, match="halfshaft_damping_Nms_rad"):
        ClutchParams().replace(compliance={"halfshaft_damping_Nms_rad": 0.0})


# ---- the plant ---------------------------------------------------------------------------
def _launch_with_torque_step(fidelity, substeps=4, steps=500):
    params = ClutchParams().replace(scenario={"substeps": float(substeps)})
    p = Plant(1, params=params, fidelity=fidelity)
    p.reset(engaged=False, theta_cm=80.0, theta_cs=80.0)
    e0 = plant.kinetic_energy(p.states, p.param_rows)[0]
    accel, locked = [], []
    for k in range(steps):
        t = k * 0.01
        x_ref = min(4.8 + 2.0 * t, 8.0)
        t_e = 60.0 + 40.0 * min(t, 1.0) + (60.0 if t >= 3.0 else 0.0)   # tip-in at 3 s
        p.step(t_e, x_ref)
        accel.append(p.states[0, plant.ACCEL])
        locked.append(p.states[0, plant.LOCKED])
    return p, np.array(accel), np.array(locked), e0


def _energy_error(p, e0):
    s = p.states
    ke = plant.kinetic_energy(s, p.param_rows)[0]
    pe = plant.potential_energy(s, p.param_rows)[0]
    return (s[0, plant.WORK_ENGINE] - (ke - e0) - pe - plant.dissipated_energy(s)[0]) \
        / s[0, plant.WORK_ENGINE]


def test_torque_step_after_lock_up_rings_in_the_shuffle_band():
    """Locked in 1st, a 60 N m tip-in: the vehicle acceleration oscillates at 2-10 Hz and the
    oscillation decays; the rigid paper plant shows no such ringing."""
    p, accel, locked, _ = _launch_with_torque_step("vehicle")
    assert locked[250:].all(), "the launch must be locked before the tip-in"
    # from the arrival of the torque (delay + manifold lag), the slow trend taken out
    # (before the engine nears its full-load knee, where the rigid plant's acceleration bends)
    t = np.arange(120) * 0.01
    a = accel[340:460] - np.polyval(np.polyfit(t, accel[340:460], 1), t)
    spectrum = np.abs(np.fft.rfft(a * np.hanning(a.size)))
    freqs = np.fft.rfftfreq(a.size, 0.01)
    peak = freqs[np.argmax(spectrum)]
    assert 2.0 <= peak <= 10.0
    first, later = np.ptp(a[0:40]), np.ptp(a[80:120])
    assert later < 0.5 * first                     # it decays
    assert first > 0.1                             # and it is there (m/s^2)
    _, accel_rigid, _, _ = _launch_with_torque_step("paper")
    b = accel_rigid[340:460] - np.polyval(np.polyfit(t, accel_rigid[340:460], 1), t)
    assert np.ptp(b) < 0.2 * first


@pytest.mark.parametrize("fidelity", ["paper", "vehicle"])
def test_energy_closes_with_every_store_and_loss(fidelity):
    """Engine work = kinetic + spring energy + every booked loss (slip, drag, road,
    synchroniser, compliance damping), to < 0.5 % (issue 10); in fact far better."""
    p, _, _, e0 = _launch_with_torque_step(fidelity)
    assert abs(_energy_error(p, e0)) < 1e-3
    if fidelity == "vehicle":
        assert p.states[0, plant.WORK_COMPLIANCE] > 0.0
        assert plant.potential_energy(p.states, p.param_rows)[0] > 0.0


def test_engine_delay_and_lag():
    """A torque step reaches the crank after the transport delay and rises with the manifold
    lag (63 % after delay + tau_rise); the paper's engine follows at once (rate limited)."""
    p = Plant(1, fidelity="vehicle")
    p.reset(engaged=False, theta_cm=80.0, theta_cs=80.0)
    x_open = 0.0
    t_e = []
    base = p.states[0, plant.T_E]
    for _ in range(40):
        p.step(base + 40.0, x_open)
        t_e.append(p.states[0, plant.T_E] - base)
    t_e = np.array(t_e)
    delay = PV[L.ENGINE_TORQUE_DELAY_S]
    tau = PV[L.ENGINE_TORQUE_LAG_RISE_S]
    n_delay = int(round(delay / 0.01))
    assert np.all(np.abs(t_e[:n_delay - 1]) < 1.0)
    k63 = n_delay + int(round(tau / 0.01))
    assert 0.5 * 40 < t_e[k63] < 0.75 * 40
    q = Plant(1, fidelity="paper")
    q.reset(engaged=False, theta_cm=80.0, theta_cs=80.0)
    q.step(q.states[0, plant.T_E] + 40.0, x_open)
    assert_allclose(q.states[0, plant.T_E] - base, 40.0, atol=1e-9)


def test_idle_governor_holds_the_engine_that_the_paper_engine_lets_stall():
    """Zero torque command with the clutch dragging just past the kiss point (creeping): the
    paper's ideal engine stalls; the vehicle's idle governor adds torque and holds idle."""
    out = {}
    for fidelity in ("paper", "vehicle"):
        p = Plant(1, fidelity=fidelity)
        p.reset(engaged=False, theta_cm=80.0, theta_cs=80.0)
        for _ in range(300):
            p.step(0.0, 5.2)
        out[fidelity] = p.states[0, plant.OMEGA_E]
    assert out["paper"] < 80.0
    assert abs(out["vehicle"] - PV[L.ENGINE_IDLE_SPEED_RAD_S]) < 10.0


def test_actuator_dead_time_rate_limit_and_play():
    p = Plant(1, fidelity="vehicle")
    p.reset(engaged=False, theta_cm=80.0, theta_cs=80.0)
    x0 = p.states[0, plant.X_TO]
    x = []
    for _ in range(30):
        p.step(p.states[0, plant.T_E], 8.0)
        x.append(p.states[0, plant.X_TO])
    x = np.array(x)
    n_dead = int(round(PV[L.ACTUATOR_DEAD_TIME_S] / 0.01))
    assert_allclose(x[:n_dead], x0, atol=1e-12)          # nothing moves during the dead time
    assert np.max(np.diff(np.r_[x0, x])) <= PV[L.ACTUATOR_RATE_LIMIT_MM_S] * 0.01 + 1e-9
    # play: after a reversal the position settles half the play short of the reference
    for _ in range(200):
        p.step(p.states[0, plant.T_E], 6.0)
    assert_allclose(p.states[0, plant.X_TO], 6.0 + 0.5 * PV[L.ACTUATOR_PLAY_MM], atol=1e-3)


def test_breakaway_ratio_raises_what_a_locked_clutch_holds():
    force, fade = 3000.0, 1.0
    base = plant.static_capacity(force, fade, PV)
    pv = pack(ClutchParams().replace(friction={"breakaway_ratio": 1.2}))
    assert_allclose(plant.static_capacity(force, fade, pv), 1.2 * base)


# ---- the environments --------------------------------------------------------------------
def test_vehicle_env_passes_the_checkers():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("clutch_gym:ClutchGym/LaunchUpshift-v0", fidelity="vehicle")
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    venv = gym.make_vec("clutch_gym:ClutchGym/LaunchUpshift-v0", num_envs=3,
                        vectorization_mode="vector_entry_point", fidelity="vehicle")
    obs, _ = venv.reset(seed=0)
    for _ in range(50):
        obs, *_ = venv.step(venv.action_space.sample())
    assert np.isfinite(obs).all()


def test_bad_fidelity_is_refused():
    with pytest.raises(ValueError, match="fidelity"):
        gym.make("clutch_gym:ClutchGym/Launch-v0", fidelity="simulink")


def _pi_metrics(substeps, temperatures):
    from clutch_gym.baselines.pi import PISlipController
    from clutch_gym.eval.rollout import run_episode

    params = ClutchParams().replace(scenario={"substeps": float(substeps)})
    ctl = PISlipController(None)
    env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=temperatures, params=params,
                   fidelity="vehicle", action_mode=ctl.action_mode)
    _, info, _ = run_episode(env, ctl, seed=0, record=False)
    return info["metrics"]


@pytest.mark.parametrize("temperatures", ["80_80", "275_213"])
def test_jerk_and_shuffle_converged_in_substeps(temperatures):
    """Issue 10: jerk and shuffle change by < 5 % between the default substeps and 4x."""
    base = _pi_metrics(int(PV[L.SCENARIO_SUBSTEPS]), temperatures)
    fine = _pi_metrics(4 * int(PV[L.SCENARIO_SUBSTEPS]), temperatures)
    assert base["success"] and fine["success"]
    for key in ("jerk_rms_m_s3", "shuffle_m_s2", "vdv_m_s1_75"):
        assert abs(base[key] / fine[key] - 1.0) < 0.05, key


def test_success_needs_every_manoeuvre_engaged():
    """The paper MPC at (350, 250) never locks the launch; its upshift into 2nd must not make
    the LaunchUpshift episode a success (it did: success only checked the final gear)."""
    from clutch_gym.baselines.mpc import SwitchedMPC
    from clutch_gym.eval.rollout import run_episode

    ctl = SwitchedMPC(None)
    env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures="350_250",
                   action_mode=ctl.action_mode)
    _, info, _ = run_episode(env, ctl, seed=0, record=False)
    m = info["metrics"]
    assert np.isnan(m["engagement_time_s"]) and np.isfinite(m["upshift_time_s"])
    assert m["success"] is False
    ctl = SwitchedMPC(None)
    env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures="80_80",
                   action_mode=ctl.action_mode)
    _, info, _ = run_episode(env, ctl, seed=0, record=False)
    assert info["metrics"]["success"] is True


# ---- comfort measures --------------------------------------------------------------------
def test_vdv_of_a_sine_matches_iso_weighting():
    """VDV of a 1 m/s^2 sine at 4 Hz: (integral of (W_d a)^4)^(1/4) with |W_d(4 Hz)| from the
    standard's formula, over 8 s."""
    dt, f = 0.01, 4.0
    t = np.arange(0.0, 8.0, dt)
    a = np.sin(2 * np.pi * f * t)
    w4 = 2 * np.pi * comfort.WD_TRANSITION_HZ
    s = 2j * np.pi * f
    hh = s ** 2 / (s ** 2 + s * (2 * np.pi * comfort.WD_HIGHPASS_HZ) * np.sqrt(2)
                   + (2 * np.pi * comfort.WD_HIGHPASS_HZ) ** 2)
    ht = (1 + s / w4) / (1 + s / (comfort.WD_TRANSITION_Q * w4) + (s / w4) ** 2)
    gain = abs(hh * ht)
    expected = (gain ** 4 * 3.0 / 8.0 * 8.0) ** 0.25    # mean of sin^4 is 3/8
    assert_allclose(comfort.vdv(a, dt), expected, rtol=0.05)


def test_env_vdv_equals_the_offline_value():
    """The env's online VDV is the offline computation on its own acceleration record."""
    from clutch_gym.baselines.pi import PISlipController
    from clutch_gym.eval.rollout import run_episode

    ctl = PISlipController(None)
    env = gym.make("ClutchGym/Launch-v0", temperatures="80_80", fidelity="vehicle",
                   action_mode=ctl.action_mode)
    traj, info, _ = run_episode(env, ctl, seed=0)
    accel = traj[1:, list(plant_columns()).index("accel")]
    assert_allclose(info["metrics"]["vdv_m_s1_75"], comfort.vdv(accel, 0.01), rtol=1e-9)
    assert info["metrics"]["shuffle_m_s2"] > 0.0


def plant_columns():
    from clutch_gym.envs.core import TRAJECTORY_COLUMNS

    return TRAJECTORY_COLUMNS


# ---- the diagnosis writes what the vehicle plant simulates ---------------------------------
def test_diagnosed_shaft_and_actuator_load_into_the_vehicle_env(tmp_path):
    """A diagnosed drive shaft and actuator dead time / play land in the parameter file (the
    compliance and actuator sections) and drive the environments at vehicle fidelity."""
    from clutch_gym.diagnose import library as Lib

    base = ClutchParams()
    fitted, notes = Lib.fitted_params(base, [
        (Lib.BY_NAME["drive_shaft"], np.array([9000.0, 120.0])),
        (Lib.BY_NAME["actuator_lag_dead_time"], np.array([0.12, 0.03, 0.2]))])
    assert fitted.compliance.halfshaft_stiffness_Nm_rad == 9000.0
    assert fitted.compliance.halfshaft_damping_Nms_rad == 120.0
    assert fitted.actuator.dead_time_s == pytest.approx(0.03)
    assert fitted.actuator.play_mm == pytest.approx(0.2)
    assert all("fidelity='vehicle'" in n for n in notes)
    path = tmp_path / "fitted.toml"
    fitted.to_toml(path)
    env = gym.make("clutch_gym:ClutchGym/Launch-v0", params=str(path), fidelity="vehicle")
    assert env.unwrapped.params.compliance.halfshaft_stiffness_Nm_rad == 9000.0
    softer = C.first_mode_hz(pack(fitted), 1)
    assert softer < C.first_mode_hz(PV, 1)



def _replayable_params():
    """The vehicle plant without what a replay of its logged inputs cannot see (engine torque
    delay and lag, idle governor, actuator dead time, play and rate limit)."""
    return ClutchParams().replace(engine={"torque_delay_s": 0.0, "torque_lag_rise_s": 0.0,
                                          "torque_lag_fall_s": 0.0, "idle_governor_max_Nm": 0.0},
                                  actuator={"dead_time_s": 0.0, "play_mm": 0.0,
                                            "rate_limit_mm_s": 1e6})

def test_replay_drive_shaft_is_the_vehicle_plants_driveline():
    """The diagnosis replay with the drive_shaft module runs the vehicle plant's compliant
    substep: replaying a vehicle-plant launch (inputs as recorded, speeds initialised once)
    reproduces the plant's speeds, which the rigid replay cannot."""
    from clutch_gym.diagnose import replay as R

    params = _replayable_params()
    p = Plant(1, params=params, fidelity="vehicle")
    p.reset(engaged=False, theta_cm=80.0, theta_cs=80.0)
    rows = [p.states[0].copy()]
    for k in range(300):
        t = k * 0.01
        p.step(60.0 + 40.0 * min(t, 1.0) + (50.0 if t >= 2.0 else 0.0), min(4.8 + 2.0 * t, 8.0))
        rows.append(p.states[0].copy())
    rows = np.array(rows)
    n = rows.shape[0]
    t = rows[:, plant.TIME]
    te = np.r_[rows[1:, plant.T_E], rows[-1, plant.T_E]]       # torque held over each period
    nan = np.full(n, np.nan)
    window = np.zeros(n, bool)
    window[0] = True
    pv = pack(params)
    outs = {}
    for name, k_shaft in (("rigid", 0.0), ("compliant", 1.0)):
        cv = R.NEUTRAL.copy()
        cv[R.CV_SHAFT_K] = k_shaft
        out = np.empty((n, R.N_OUT))
        R.replay(pv, cv, t, te, rows[:, plant.X_TO], nan, np.ones(n, np.int64),
                 np.ones(n, np.int64), np.zeros(n), nan, nan, 25.0, 80.0, 80.0,
                 rows[:, plant.OMEGA_E], rows[:, plant.OMEGA_C], rows[:, plant.X_TO], window,
                 4, out)
        outs[name] = out
    err = {k: np.max(np.abs(o[:, R.O_WC] - rows[:, plant.OMEGA_C])) for k, o in outs.items()}
    assert err["compliant"] < 0.2 * err["rigid"]


def _neutral_duration(fidelity, **driveline):
    """Upshift from 1st locked at 350 rad/s, clutch opened and engine torque cut: time from
    the gear-out to the gear-in [s]."""
    params = ClutchParams().replace(driveline=driveline) if driveline else ClutchParams()
    p = Plant(1, params=params, fidelity=fidelity)
    p.reset(engaged=True, theta_cm=80.0, theta_cs=80.0)
    e0 = plant.kinetic_energy(p.states, p.param_rows)[0] + plant.potential_energy(
        p.states, p.param_rows)[0]
    p.request_gear(2)
    for _ in range(150):
        p.step(0.0, 0.0)
        if p.states[0, plant.GEAR] == 2.0:
            break
    for _ in range(30):             # and close the clutch in 2nd: the dog meshed with a
        p.step(40.0, 8.0)           # small speed difference, which the compliance takes
    s = p.states[0]
    assert s[plant.GEAR] == 2.0, fidelity
    stored = plant.kinetic_energy(p.states, p.param_rows)[0] + plant.potential_energy(
        p.states, p.param_rows)[0]
    balance = s[plant.WORK_ENGINE] - (stored - e0) - plant.dissipated_energy(p.states)[0]
    assert abs(balance) < 1e-3 * plant.dissipated_energy(p.states)[0], (fidelity, balance)
    return s[plant.GEAR_IN_TIME] - s[plant.GEAR_OUT_TIME]


def test_synchroniser_blocking_phase_and_sleeve_travel():
    """Vehicle fidelity: the cone torque builds over sync_torque_rise_s and the dog teeth
    mesh sync_engage_time_s after synchronism: the shift through neutral takes about
    rise / 2 + engage longer than with the paper's constant-torque synchroniser (both on the
    vehicle plant, which opens its clutch through the actuator's dead time and rate limit)."""
    plain = _neutral_duration("vehicle", sync_torque_rise_s=0.0, sync_engage_time_s=0.0)
    assert abs(plain - _neutral_duration("paper")) < 0.02
    full = _neutral_duration("vehicle")
    extra = 0.5 * PV[L.DRIVELINE_SYNC_TORQUE_RISE_S] + PV[L.DRIVELINE_SYNC_ENGAGE_TIME_S]
    assert full - plain == pytest.approx(extra, abs=0.006)


def test_replay_starting_in_gear_starts_with_its_shafts_carrying_the_torque():
    """A recording cut from a drive already under way in gear (locked, accelerating) replays
    with the drive_shaft module from the twist that carries the engine's torque share
    (``physics.driveline.locked_shaft_torque``): no start ring the car does not have. Untwisted,
    the same replay rings by several rad/s at the start."""
    from clutch_gym.diagnose import replay as R
    from clutch_gym.physics.driveline import locked_shaft_torque, road_load_torque, total_ratio

    params = _replayable_params()
    p = Plant(1, params=params, fidelity="vehicle")
    p.reset(engaged=True, theta_cm=80.0, theta_cs=80.0)
    t_cruise = p.states[0, plant.T_E]
    rows = []
    for k in range(400):    # a slow tip-in: the car accelerates without ringing
        p.step(t_cruise + (50.0 - t_cruise) * min(k / 300.0, 1.0), 8.0)
        rows.append(p.states[0].copy())
    rows = np.array(rows[250:])          # the recording starts 2.5 s into the drive
    pv = pack(params)
    s0 = rows[0]
    assert s0[plant.LOCKED] == 1.0
    # the plant's own shafts carry what the rigid split says, to a per cent
    net = s0[plant.T_E] - (params.driveline.engine_damping_Nms_rad
                           + params.driveline.gearbox_damping_Nms_rad) * s0[plant.OMEGA_E]
    split = locked_shaft_torque(net, road_load_torque(s0[plant.OMEGA_W], pv),
                                total_ratio(1, pv), pv)
    assert split == pytest.approx(s0[plant.T_SHAFT], rel=0.01)
    n = rows.shape[0]
    t = rows[:, plant.TIME] - rows[0, plant.TIME]
    te = np.r_[rows[1:, plant.T_E], rows[-1, plant.T_E]]
    nan = np.full(n, np.nan)
    window = np.zeros(n, bool)
    window[0] = True
    cv = R.NEUTRAL.copy()
    cv[R.CV_SHAFT_K] = 1.0
    out = np.empty((n, R.N_OUT))
    R.replay(pv, cv, t, te, rows[:, plant.X_TO], nan, np.ones(n, np.int64),
             np.ones(n, np.int64), np.zeros(n), nan, nan, 25.0, 80.0, 80.0,
             rows[:, plant.OMEGA_E], rows[:, plant.OMEGA_C], rows[:, plant.X_TO], window, 4, out)
    start = np.abs(out[:50, R.O_WC] - rows[:50, plant.OMEGA_C]).max()
    # untwisted (the replay before session 30) the clutch speed rang by 6.7 rad/s here
    assert start < 0.2

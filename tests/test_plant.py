"""The compiled batched plant: lock-up, energy balance, batching, shifts, thermal, robustness."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from clutch_gym import plant, tcu
from clutch_gym.params import ClutchParams
from clutch_gym.physics.driveline import total_ratio
from clutch_gym.plant import Plant

DT = 0.01


def launch_commands(t, torque_scale=1.0, clutch_scale=1.0, pv=None):
    """Launch set-points at time t: engine torque ramp and the TCU position of a torque ramp."""
    t_e = torque_scale * (40.0 + 60.0 * min(t / 1.5, 1.0))
    x_ref = tcu.position_for_torque(clutch_scale * min(20.0 + 60.0 * t, 120.0), pv)
    return t_e, x_ref


def run_launch(params=None, steps=400, n=1, torque_scale=None, clutch_scale=None,
               theta_cm=80.0, theta_cs=80.0):
    """Drive a launch from idle; returns the plant and the states (steps + 1, n, N_STATE)."""
    p = Plant(n=n, params=params)
    p.reset(engaged=False, theta_cm=theta_cm, theta_cs=theta_cs)
    torque_scale = np.ones(n) if torque_scale is None else np.asarray(torque_scale, float)
    clutch_scale = np.ones(n) if clutch_scale is None else np.asarray(clutch_scale, float)
    record = [p.states.copy()]
    for k in range(steps):
        t = k * DT
        cmds = [launch_commands(t, torque_scale[i], clutch_scale[i], p.param_rows[i])
                for i in range(n)]
        p.step(np.array([c[0] for c in cmds]), np.array([c[1] for c in cmds]))
        record.append(p.states.copy())
    return p, np.array(record)


@pytest.fixture(scope="module")
def default_launch():
    return run_launch()


def _lock_index(states):
    locked = states[:, plant.LOCKED] > 0.5
    assert locked.any(), "the clutch never locked"
    return int(np.argmax(locked))


def _lock_instant(states):
    """Lock-up instant inside the period that locked: last slip over the slip rate at lock."""
    j = _lock_index(states)
    slip = states[j - 1, plant.OMEGA_E] - states[j - 1, plant.OMEGA_C]
    return states[j - 1, plant.TIME] + slip / states[j, plant.LURCH]


def _energy_residual(p, states):
    ke = plant.kinetic_energy(states[[0, -1]], np.tile(p.param_rows[0], (2, 1)))
    end = states[-1]
    sinks = (ke[1] - ke[0] + end[plant.WORK_FRICTION] + end[plant.WORK_DAMPING]
             + end[plant.WORK_ROAD] + end[plant.WORK_SYNC])
    return end[plant.WORK_ENGINE], sinks


# ---- launch ---------------------------------------------------------------------------


def test_launch_locks(default_launch):
    p, rec = default_launch
    s = rec[:, 0, :]
    j = _lock_index(s)
    assert 0.5 < s[j, plant.TIME] < 4.0
    locked = s[:, plant.LOCKED] > 0.5
    assert locked[j:].all()  # stays locked once the torque request exceeds the engine's
    assert s[:, plant.LOCK_EVENTS].sum() == 1
    # while locked the two sides turn together, exactly
    assert_array_equal(s[locked, plant.OMEGA_E], s[locked, plant.OMEGA_C])
    # before lock-up the engine is faster than the clutch disc (slipping, driving the car)
    slip = s[1:j, plant.OMEGA_E] - s[1:j, plant.OMEGA_C]
    assert np.all(slip > 0.0)
    # in 1st all along, the vehicle moves, wheels turn at omega_c / r
    assert_array_equal(s[:, plant.GEAR], 1.0)
    r1 = total_ratio(1, p.param_rows[0])
    assert_allclose(s[:, plant.OMEGA_C], r1 * s[:, plant.OMEGA_W], rtol=1e-9, atol=1e-9)
    assert s[-1, plant.OMEGA_W] > 10.0
    assert s[-1, plant.WORK_FRICTION] > 0.0


@pytest.mark.parametrize("grade", [0.0, 0.05])
def test_launch_energy_balance(default_launch, grade):
    if grade == 0.0:
        p, rec = default_launch
    else:
        p, rec = run_launch(ClutchParams().replace(vehicle={"road_grade_rad": grade}))
    s = rec[:, 0, :]
    work_engine, sinks = _energy_residual(p, s)
    assert work_engine > 1e4
    assert abs(work_engine - sinks) <= 5e-3 * work_engine
    # the plant books every flow with the states' own discretisation (plant.py docstring), so
    # the balance is exact up to rounding; a flow booked at the wrong speed shows up here
    assert abs(work_engine - sinks) <= 1e-6 * work_engine
    assert s[-1, plant.WORK_ROAD] > 0.0
    if grade:
        _lock_index(s)  # still a successful launch uphill
        # uphill, the road takes at least the potential energy of the climb
        p_ = p.params.vehicle
        climbed = np.sum(0.5 * (s[1:, plant.OMEGA_W] + s[:-1, plant.OMEGA_W]) * DT) \
            * p_.wheel_radius_m * np.sin(grade)
        assert s[-1, plant.WORK_ROAD] > p_.mass_kg * p_.gravity_m_s2 * climbed * 0.99


def test_lock_up_converged_in_substeps(default_launch):
    _, rec4 = default_launch
    _, rec50 = run_launch(ClutchParams().replace(scenario={"substeps": 50}))
    s4, s50 = rec4[:, 0, :], rec50[:, 0, :]
    assert abs(_lock_index(s4) - _lock_index(s50)) <= 1
    # the default integration (midpoint clamp load, exact lock-up location) is within ~1 ms
    assert abs(_lock_instant(s4) - _lock_instant(s50)) < 0.002
    wf4, wf50 = s4[-1, plant.WORK_FRICTION], s50[-1, plant.WORK_FRICTION]
    assert abs(wf4 - wf50) <= 1e-3 * wf50


# ---- batching ---------------------------------------------------------------------------


def test_batched_equals_single():
    theta_cm = np.array([80.0, 144.0, 275.0, 350.0])
    theta_cs = np.array([80.0, 110.0, 213.0, 250.0])
    t_scale = np.array([1.0, 1.3, 0.8, 1.6])
    c_scale = np.array([1.0, 0.7, 1.2, 1.5])
    steps = 300
    _, batched = run_launch(steps=steps, n=4, torque_scale=t_scale, clutch_scale=c_scale,
                            theta_cm=theta_cm, theta_cs=theta_cs)
    # rows really differ (otherwise the comparison proves nothing)
    assert len(set(batched[-1, :, plant.OMEGA_E])) == 4
    for i in range(4):
        _, single = run_launch(steps=steps, n=1, torque_scale=t_scale[i:i + 1],
                               clutch_scale=c_scale[i:i + 1], theta_cm=theta_cm[i],
                               theta_cs=theta_cs[i])
        assert_array_equal(batched[:, i, :], single[:, 0, :])


# ---- gear shift -----------------------------------------------------------------------


def test_upshift_through_neutral_then_lock_in_second():
    p = Plant(n=1)
    p.reset(engaged=True, omega_e=350.0)
    pv = p.param_rows[0]
    p.request_gear(2)
    rec = []
    for _ in range(100):
        p.step(0.0, 0.0)
        rec.append(p.states[0].copy())
    s = np.array(rec)
    gears = s[:, plant.GEAR]
    assert gears[0] == 1.0 or gears[0] == 0.0
    first_neutral = int(np.argmax(gears == 0.0))
    first_second = int(np.argmax(gears == 2.0))
    assert gears[first_neutral] == 0.0 and gears[first_second] == 2.0
    assert first_neutral < first_second
    assert_array_equal(gears[:first_neutral], 1.0)
    assert_array_equal(gears[first_neutral:first_second], 0.0)
    assert_array_equal(gears[first_second:], 2.0)
    g_out, g_in = s[-1, plant.GEAR_OUT_TIME], s[-1, plant.GEAR_IN_TIME]
    assert np.isfinite(g_out) and np.isfinite(g_in)
    assert 0.0 < g_out < g_in <= 1.0
    assert g_in - g_out >= p.params.driveline.neutral_time_s
    r2 = total_ratio(2, pv)
    after = s[first_second:]
    assert_allclose(after[:, plant.OMEGA_C], r2 * after[:, plant.OMEGA_W], rtol=0, atol=1e-9)
    assert s[-1, plant.LOCKED] == 0.0  # clutch open after the shift

    rec = []
    for _ in range(200):
        p.step(50.0, 8.0)
        rec.append(p.states[0].copy())
    s2 = np.array(rec)
    assert_array_equal(s2[:, plant.GEAR], 2.0)
    locked = s2[:, plant.LOCKED] > 0.5
    assert locked.any(), "no lock-up in 2nd within 2 s"
    assert_array_equal(s2[locked, plant.OMEGA_E], s2[locked, plant.OMEGA_C])
    assert_allclose(s2[-1, plant.OMEGA_C], r2 * s2[-1, plant.OMEGA_W], rtol=1e-12)


# ---- thermal ----------------------------------------------------------------------------


def test_cushion_temperature_follows_eq3():
    p = Plant(n=1)
    p.reset(engaged=False, theta_cm=200.0, theta_cs=80.0, theta_a=25.0)
    u, h, c = 0.1, 0.04, 1.0
    tau, ss = c / (u + h), (u * 200.0 + h * 25.0) / (u + h)
    for k in range(1, 101):
        p.step(40.0, 0.0)
        exact = ss + (80.0 - ss) * np.exp(-k * DT / tau)
        assert p["theta_cs"][0] == pytest.approx(exact, abs=1e-9)
    assert p["theta_cm"][0] == 200.0  # imposed without thermal dynamics
    assert p["theta_cs"][0] > 85.0


def test_paper_pair_is_steady_with_default_ambient():
    p = Plant(n=2)
    p.reset(engaged=False, theta_cm=[275.0, 144.0], theta_cs=[213.0, 110.0])
    for _ in range(100):
        p.step(40.0, 0.0)
    assert_allclose(p["theta_cs"], [213.0, 110.0], rtol=0, atol=1e-9)
    assert_allclose(p["theta_a"], [58.0, 25.0], atol=0.5)


# ---- robustness -----------------------------------------------------------------------


def test_random_and_extreme_actions_stay_finite():
    n, steps = 64, 3000
    rng = np.random.default_rng(42)
    p = Plant(n=n)
    p.reset(engaged=False)
    nan_ok = [plant.GEAR_OUT_TIME, plant.GEAR_IN_TIME, plant.LURCH]
    other = [i for i in range(plant.N_STATE) if i not in nan_ok]
    x_min, x_max = np.inf, -np.inf
    for k in range(steps):
        kind = rng.integers(0, 3, size=(2, n))
        t_e = np.choose(kind[0], [np.full(n, -50.0), np.full(n, 250.0),
                                  rng.uniform(-50.0, 250.0, n)])
        x = np.choose(kind[1], [np.zeros(n), np.full(n, 8.0), rng.uniform(0.0, 8.0, n)])
        if k % 250 == 0:
            p.states[:, plant.TARGET_GEAR] = rng.integers(1, 3, size=n)
        p.step(t_e, x)
        st = p.states
        assert np.isfinite(st[:, other]).all(), f"non-finite state at step {k}"
        assert not np.isinf(st[:, nan_ok]).any()
        x_min = min(x_min, st[:, plant.X_TO].min())
        x_max = max(x_max, st[:, plant.X_TO].max())
    assert 0.0 <= x_min and x_max <= 8.0
    assert x_max - x_min > 4.0  # the actions did drive the actuator around
    assert (p.states[:, plant.GEAR] >= 0).all() and (p.states[:, plant.GEAR] <= 2).all()


def test_engine_with_closed_throttle_does_not_run_backwards():
    p = Plant(n=1)
    p.reset(engaged=False)
    for _ in range(1000):
        p.step(-50.0, 0.0)  # clutch open, closed throttle, 10 s
    assert p["omega_e"][0] > -1.0


def test_synchroniser_waits_for_an_open_clutch():
    """Gear-out at zero clutch torque is allowed with the clutch closed (torque-neutral
    engine), but the synchroniser only works once the clutch is open: it is sized for the
    primary shaft, not to brake the engine through a closed clutch."""
    p = Plant(n=1)
    p.reset(engaged=True, omega_e=350.0)
    p.request_gear(2)
    pv = p.param_rows[0]
    # hold the clutch closed and cut the engine torque until the dogs are torque-free
    for _ in range(200):
        p.step(5.0, 8.0)
        if p["gear"][0] == 0:
            break
    assert p["gear"][0] == 0, "no torque-neutral gear-out with the clutch closed"
    for _ in range(100):  # 1 s in neutral with the clutch closed: no synchronisation
        p.step(0.0, 8.0)
    assert p["gear"][0] == 0
    assert p.states[0, plant.WORK_SYNC] == 0.0
    for _ in range(100):  # open it: the synchroniser brings the primary shaft to r2 * w_w
        p.step(0.0, 0.0)
        if p["gear"][0] == 2:
            break
    assert p["gear"][0] == 2
    assert p["omega_c"][0] == pytest.approx(total_ratio(2, pv) * p["omega_w"][0], abs=1e-9)

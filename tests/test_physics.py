"""Physics modules against their defining equations, computed independently here."""

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose, assert_array_equal

from clutch_gym import tcu
from clutch_gym.params import ClutchParams, pack
from clutch_gym.physics import actuator, clutch, cushion, driveline, engine, friction, thermal

P = ClutchParams()
PV = pack(P)


@pytest.fixture
def pv():
    return PV.copy()


# ---- friction -------------------------------------------------------------------------


def test_friction_rises_with_sliding_speed_to_asymptote(pv):
    v = np.linspace(0.0, 40.0, 401)
    mu = friction.friction_coefficient(v, np.full_like(v, 0.24), np.full_like(v, 80.0), pv)
    assert np.all(np.diff(mu) >= 0.0)
    assert mu[-1] > mu[0]
    mu20 = friction.friction_coefficient(20.0, 0.24, 80.0, pv)
    mu40 = friction.friction_coefficient(40.0, 0.24, 80.0, pv)
    assert abs(mu40 - mu20) / mu40 < 1e-3
    # at rest: static_ratio times the asymptote
    mu0 = friction.friction_coefficient(0.0, 0.24, 80.0, pv)
    assert_allclose(mu0, P.friction.static_ratio * mu40, rtol=1e-6)
    # sliding direction does not matter
    assert friction.friction_coefficient(-3.0, 0.24, 80.0, pv) == pytest.approx(
        friction.friction_coefficient(3.0, 0.24, 80.0, pv), rel=1e-15)


def test_friction_rises_with_pressure_nearly_linear(pv):
    lo = friction.friction_coefficient(10.0, 0.24, 80.0, pv)
    hi = friction.friction_coefficient(10.0, 0.48, 80.0, pv)
    assert hi > lo
    a24 = friction.pressure_asymptote(0.24, pv)
    a36 = friction.pressure_asymptote(0.36, pv)
    a48 = friction.pressure_asymptote(0.48, pv)
    assert abs(a36 - 0.5 * (a24 + a48)) < 1e-9
    assert a48 > a24
    assert a24 == pytest.approx(P.friction.asymptote_ref, rel=1e-12)


def test_temperature_factor_flat_then_sharp_fade(pv):
    t_flat = np.linspace(100.0, 250.0, 151)
    f_flat = friction.temperature_factor(t_flat, pv)
    f100 = friction.temperature_factor(100.0, pv)
    f250 = friction.temperature_factor(250.0, pv)
    f350 = friction.temperature_factor(350.0, pv)
    assert np.all(np.abs(f_flat - f100) <= 0.05 * f100 + 1e-12)
    assert f350 < 0.5 * f250
    slope_flat = abs(f250 - f100) / 150.0
    slope_fade = abs(f350 - f250) / 100.0
    assert slope_fade > 5.0 * slope_flat
    # the fade never increases mu with temperature over the table's range
    t = np.linspace(-50.0, 600.0, 651)
    assert np.all(np.diff(friction.temperature_factor(t, pv)) <= 0.0)


def test_friction_scalar_and_array_agree(pv):
    rng = np.random.default_rng(0)
    v = rng.uniform(0.0, 30.0, 50)
    p = rng.uniform(0.05, 0.6, 50)
    th = rng.uniform(-80.0, 650.0, 50)  # also beyond both table ends
    mu_arr = friction.friction_coefficient(v, p, th, pv)
    mu_sc = np.array([friction.friction_coefficient(float(a), float(b), float(c), pv)
                      for a, b, c in zip(v, p, th, strict=True)])
    assert_allclose(mu_arr, mu_sc, rtol=1e-14, atol=0)
    f_arr = friction.temperature_factor(th, pv)
    f_sc = np.array([friction.temperature_factor(float(c), pv) for c in th])
    assert_allclose(f_arr, f_sc, rtol=1e-14, atol=0)
    assert_allclose(f_arr, np.interp(th, P.friction.fade_temperature_C, P.friction.fade_factor),
                    rtol=1e-14)


# ---- cushion spring -------------------------------------------------------------------


def test_kiss_point_earlier_when_hot(pv):
    assert cushion.kiss_point_mm(80.0, pv) == pytest.approx(4.8, rel=1e-12)
    assert cushion.kiss_point_mm(213.0, pv) < cushion.kiss_point_mm(80.0, pv)
    expected = (P.cushion.clearance_ref_mm - P.cushion.expansion_mm_per_K * (213.0 - 80.0)) \
        * P.cushion.lever_ratio
    assert cushion.kiss_point_mm(213.0, pv) == pytest.approx(expected, rel=1e-12)


def test_clamp_force_larger_when_hot(pv):
    for x in (4.9, 5.5, 6.5, 7.5):
        assert cushion.clamp_force(x, 213.0, pv) > cushion.clamp_force(x, 80.0, pv)


def test_clamp_force_shape(pv):
    fmax = P.cushion.max_force_N
    for theta in (20.0, 80.0, 213.0, 250.0):
        kiss = cushion.kiss_point_mm(theta, pv)
        x = np.linspace(0.0, 10.0, 2001)
        f = cushion.clamp_force(x, np.full_like(x, theta), pv)
        assert_array_equal(f[x < kiss], 0.0)
        assert np.all(np.diff(f) >= 0.0)
        assert np.all(f <= fmax * (1 + 1e-12))
        closed = kiss + P.cushion.travel_mm * P.cushion.lever_ratio
        assert_allclose(f[x >= closed], fmax, rtol=1e-12)
        assert f[(x > kiss + 0.01) & (x < closed)].min() > 0.0


def test_cushion_curve_formula(pv):
    c = P.cushion
    d = np.linspace(0.0, c.travel_mm, 17)
    f = cushion.cushion_force(d, np.full_like(d, 80.0), pv)
    a = c.progressivity
    assert_allclose(f, c.max_force_N * (np.exp(a * d / c.travel_mm) - 1) / (np.exp(a) - 1),
                    rtol=1e-12, atol=1e-9)


def test_a_hot_cushion_whose_progressivity_changes_keeps_its_ends(pv):
    """progressivity_per_K changes the curve's shape with cushion temperature: the load at
    the kiss point (0) and fully compressed (F_max) stay, the load in between moves (a more
    progressive curve carries less at part travel), and at the reference temperature nothing
    changes."""
    from clutch_gym import layout as L

    c = P.cushion
    d = np.linspace(0.0, c.travel_mm, 17)
    hot = np.full_like(d, c.reference_temperature_C + 150.0)
    ref = np.full_like(d, c.reference_temperature_C)
    changed = pv.copy()
    changed[L.CUSHION_PROGRESSIVITY_PER_K] = 2e-3
    cold_f, hot_f = cushion.cushion_force(d, ref, changed), cushion.cushion_force(d, hot, changed)
    assert_allclose(cold_f, cushion.cushion_force(d, ref, pv), rtol=1e-12)
    assert hot_f[0] == 0.0 and hot_f[-1] == pytest.approx(c.max_force_N, rel=1e-12)
    a = c.progressivity * (1.0 + 2e-3 * 150.0)
    assert_allclose(hot_f, c.max_force_N * np.expm1(a * d / c.travel_mm) / np.expm1(a),
                    rtol=1e-12, atol=1e-9)
    assert np.all(hot_f[1:-1] < cold_f[1:-1])
    # never below the share of the file's progressivity that keeps the formula finite
    changed[L.CUSHION_PROGRESSIVITY_PER_K] = -0.01
    far = cushion.progressivity(c.reference_temperature_C + 500.0, changed)
    assert far == pytest.approx(cushion.MIN_PROGRESSIVITY_SHARE * c.progressivity)


def test_deflection_for_force_inverts_cushion_force(pv):
    d = np.linspace(0.0, P.cushion.travel_mm, 101)
    f = cushion.cushion_force(d, np.full_like(d, 80.0), pv)
    assert_allclose(cushion.deflection_for_force(f, pv), d, rtol=0, atol=1e-9)
    forces = np.linspace(0.0, P.cushion.max_force_N, 101)
    back = cushion.cushion_force(cushion.deflection_for_force(forces, pv),
                                 np.full_like(forces, 80.0), pv)
    assert_allclose(back, forces, rtol=1e-9, atol=1e-9)
    # scalar path too
    assert cushion.deflection_for_force(float(f[40]), pv) == pytest.approx(d[40], abs=1e-9)


# ---- clutch torque, eq. (4) -----------------------------------------------------------


def test_clutch_torque_is_n_mu_rm_f(pv):
    rng = np.random.default_rng(1)
    g = P.geometry
    r_m = 0.5 * (g.outer_radius_m + g.inner_radius_m)
    area = np.pi * (g.outer_radius_m**2 - g.inner_radius_m**2)
    for _ in range(40):
        x = rng.uniform(4.0, 8.0)
        th_cs = rng.uniform(20.0, 260.0)
        th_cm = rng.uniform(20.0, 400.0)
        slip = rng.uniform(-150.0, 300.0)
        force = cushion.clamp_force(x, th_cs, pv)
        p_mpa = clutch.contact_pressure_MPa(force, pv)
        assert p_mpa == pytest.approx(force / area * 1e-6, rel=1e-12, abs=1e-300)
        mu = friction.friction_coefficient(r_m * abs(slip), p_mpa, th_cm, pv)
        expected = g.friction_surfaces * mu * r_m * force
        got = clutch.clutch_torque(x, th_cs, th_cm, slip, pv)
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_clutch_torque_zero_when_open(pv):
    assert clutch.clutch_torque(2.0, 80.0, 80.0, 50.0, pv) == 0.0


# ---- TCU ----------------------------------------------------------------------------------


def _capacity():
    g = P.geometry
    return (g.friction_surfaces * P.friction.nominal * 0.5 * (g.outer_radius_m + g.inner_radius_m)
            * P.cushion.max_force_N)


def test_tcu_position_inverts_torque(pv):
    for x in np.linspace(4.8, 8.0, 65):
        assert tcu.position_for_torque(tcu.nominal_torque(x, pv), pv) == pytest.approx(x, abs=1e-9)


def test_tcu_torque_inverts_position(pv):
    cap = _capacity()
    for t in np.linspace(0.0, cap, 64):
        assert tcu.nominal_torque(tcu.position_for_torque(t, pv), pv) == pytest.approx(t, abs=1e-9)
    assert tcu.position_for_torque(0.0, pv) == pytest.approx(4.8, abs=1e-12)
    assert tcu.position_for_torque(cap, pv) == pytest.approx(8.0, abs=1e-9)
    # 315 N m, the torque bound of eq. (12): realised up to the parameters' rounding of F_max
    t315 = tcu.nominal_torque(tcu.position_for_torque(315.0, pv), pv)
    assert t315 == pytest.approx(315.0, rel=1e-5)


def test_tcu_map_ignores_temperature(pv):
    g = P.geometry
    r_m = 0.5 * (g.outer_radius_m + g.inner_radius_m)
    mu0 = P.friction.nominal
    for x in np.linspace(0.0, 8.0, 33):
        expected = g.friction_surfaces * mu0 * r_m * cushion.clamp_force(x, 80.0, pv)
        assert tcu.nominal_torque(x, pv) == pytest.approx(expected, rel=1e-12, abs=1e-12)
    # the map follows the calibration temperature, not the clutch's actual one
    cal = pack(P.replace(tcu={"calibration_temperature_C": 213.0}))
    for x in (5.0, 6.0, 7.0):
        expected = g.friction_surfaces * mu0 * r_m * cushion.clamp_force(x, 213.0, cal)
        assert tcu.nominal_torque(x, cal) == pytest.approx(expected, rel=1e-12)
        assert tcu.nominal_torque(x, cal) > tcu.nominal_torque(x, pv)


# ---- thermal --------------------------------------------------------------------------


def test_cushion_temperature_first_order_response(pv):
    u, h, c = 0.1, 0.04, 1.0
    assert (P.thermal.conductance_facing_cushion_W_K, P.thermal.conductance_cushion_air_W_K,
            P.thermal.cushion_heat_capacity_J_K) == (u, h, c)
    tau = c / (u + h)
    assert thermal.cushion_time_constant_s(pv) == pytest.approx(1 / 0.14, rel=1e-12)
    th_ss = (u * 200.0 + h * 25.0) / (u + h)
    dt, theta0 = 0.01, 20.0
    theta = theta0
    worst = 0.0
    for k in range(1, 2001):
        theta = thermal.cushion_temperature_step(theta, 200.0, 25.0, dt, pv)
        exact = th_ss + (theta0 - th_ss) * np.exp(-k * dt / tau)
        worst = max(worst, abs(theta - exact))
    assert worst < 1e-9
    assert theta == pytest.approx(th_ss + (theta0 - th_ss) * np.exp(-20.0 / tau), abs=1e-9)


def test_implied_ambient_of_paper_pairs(pv):
    pairs = [(80.0, 80.0), (144.0, 110.0), (275.0, 213.0), (350.0, 250.0)]
    expected = [80.0, 25.0, 58.0, 0.0]
    got = [thermal.implied_ambient_C(cm, cs, pv) for cm, cs in pairs]
    assert_allclose(got, expected, atol=0.5)
    # and with that ambient the pair is a steady state of eq. (3)
    for (cm, cs), ta in zip(pairs, got, strict=True):
        assert thermal.cushion_temperature_step(cs, cm, ta, 1.0, pv) == pytest.approx(cs, abs=1e-9)


def test_facing_temperature_relaxes_to_ambient(pv):
    c, g = P.thermal.facing_heat_capacity_J_K, P.thermal.facing_cooling_W_K
    theta, prev = 200.0, 200.0
    for k in range(1, 201):
        theta = thermal.facing_temperature_step(theta, 25.0, 0.0, 1.0, pv)
        assert 25.0 < theta < prev
        assert theta == pytest.approx(25.0 + 175.0 * np.exp(-k * g / c), rel=1e-10)
        prev = theta
    assert thermal.facing_temperature_step(0.0, 25.0, 0.0, 1.0, pv) > 0.0
    # slip power heats the facings
    assert thermal.facing_temperature_step(80.0, 25.0, 5000.0, 0.01, pv) > 80.0


# ---- actuator -------------------------------------------------------------------------


def test_actuator_first_order_lag(pv):
    dt = 0.0025
    x = 0.0
    worst = 0.0
    for k in range(1, 401):
        x = actuator.actuator_step(x, 5.0, dt, pv)
        worst = max(worst, abs(x - 5.0 * (1 - np.exp(-k * dt / 0.1))))
    assert worst < 1e-9


def test_actuator_stays_in_stroke(pv):
    rng = np.random.default_rng(2)
    x = 4.0
    for _ in range(500):
        x = actuator.actuator_step(x, rng.uniform(-20.0, 30.0), rng.uniform(0.001, 0.5), pv)
        assert 0.0 <= x <= 8.0
    assert actuator.actuator_step(7.9, 100.0, 10.0, pv) == 8.0
    assert actuator.actuator_step(0.1, -100.0, 10.0, pv) == 0.0
    xs = actuator.actuator_step(np.array([1.0, 7.0]), np.array([-5.0, 50.0]), 1.0, pv)
    assert np.all((xs >= 0.0) & (xs <= 8.0))


# ---- engine ---------------------------------------------------------------------------


def _full_load(w):
    return np.interp(w, P.engine.full_load_speed_rad_s, P.engine.full_load_torque_Nm)


def _motoring(w):
    # drag opposes rotation; its constant part fades through zero speed
    return np.maximum(-(10.0 * np.tanh(w) + 0.06 * w), -50.0)


def test_engine_torque_rate_limit_and_envelope(pv):
    rng = np.random.default_rng(3)
    for _ in range(400):
        w = rng.uniform(0.0, 700.0)
        lo, hi = _motoring(w), _full_load(w)
        prev = rng.uniform(lo, hi)
        cmd = rng.uniform(-150.0, 400.0)
        dt = rng.choice([0.0025, 0.01])
        t = engine.engine_torque(cmd, prev, w, dt, pv)
        assert abs(t - prev) <= 10000.0 * dt + 1e-9
        assert lo - 1e-9 <= t <= hi + 1e-9
        expected = np.clip(np.clip(np.clip(cmd, -50.0, 250.0), prev - 10000.0 * dt,
                                   prev + 10000.0 * dt), lo, hi)
        assert t == pytest.approx(expected, abs=1e-9)


def test_engine_torque_specific_cases(pv):
    # 100 N m per 0.01 s step
    assert engine.engine_torque(250.0, 0.0, 300.0, 0.01, pv) == pytest.approx(100.0)
    # full-load curve: 150 N m at 100 rad/s, 0 at cut-off
    assert engine.engine_torque(250.0, 150.0, 100.0, 0.01, pv) == pytest.approx(150.0)
    assert engine.engine_torque(250.0, 0.0, 650.0, 0.01, pv) == pytest.approx(0.0)
    # motoring floor: closed throttle cannot brake more than its drag
    assert engine.engine_torque(-50.0, 0.0, 300.0, 0.01, pv) == pytest.approx(-28.0)
    # bound T_e^max when the rate limit does not bind
    assert engine.engine_torque(400.0, 250.0, 300.0, 0.01, pv) == pytest.approx(250.0)


# ---- driveline ------------------------------------------------------------------------


@pytest.mark.parametrize("gear", [1, 2])
@pytest.mark.parametrize("engaged", [False, True])
def test_discrete_model_is_zoh(pv, gear, engaged):
    a, b, c = driveline.linear_model(pv, gear, engaged)
    d = np.zeros((c.shape[0], b.shape[1]))
    ad_ref, bd_ref, cd_ref, _, _ = scipy.signal.cont2discrete((a, b, c, d), 0.01, method="zoh")
    ad, bd, cd = driveline.discrete_model(pv, gear, engaged)
    assert_allclose(ad, ad_ref, rtol=0, atol=1e-12)
    assert_allclose(bd, bd_ref, rtol=0, atol=1e-12)
    assert_allclose(cd, cd_ref, rtol=0, atol=1e-12)
    if engaged:
        assert_array_equal(b[:, 1], 0.0)
        assert_allclose(bd[:, 1], 0.0, atol=1e-15)
    else:
        assert np.all(b[:, 1] != 0.0)


def _j_w():
    v = P.vehicle
    return v.wheel_inertia_kg_m2 + v.mass_kg * v.wheel_radius_m**2


def test_clutch_side_inertia(pv):
    d = P.driveline
    for gear in (1, 2):
        r = d.gear_ratios[gear - 1] * d.final_drive_ratio
        assert driveline.total_ratio(gear, pv) == pytest.approx(r, rel=1e-15)
        expected = (d.clutch_inertia_kg_m2 + d.primary_shaft_inertia_kg_m2
                    + (d.secondary_inertia_kg_m2 + _j_w()) / r**2)
        assert driveline.clutch_side_inertia(r, pv) == pytest.approx(expected, rel=1e-13)
    assert driveline.engine_inertia(pv) == pytest.approx(
        d.engine_inertia_kg_m2 + d.flywheel_inertia_kg_m2, rel=1e-15)


def test_linear_model_slipping_entries(pv):
    d = P.driveline
    r = driveline.total_ratio(1, pv)
    j_e = d.engine_inertia_kg_m2 + d.flywheel_inertia_kg_m2
    j_c = driveline.clutch_side_inertia(r, pv)
    a, b, _ = driveline.linear_model(pv, 1, False)
    a_ref = [[-d.engine_damping_Nms_rad / j_e, 0], [0, -d.gearbox_damping_Nms_rad / j_c]]
    assert_allclose(a, a_ref, rtol=1e-13)
    assert_allclose(b, [[1 / j_e, -1 / j_e, 0], [0, 1 / j_c, -1 / (r * j_c)]], rtol=1e-13)


def test_road_load(pv):
    assert driveline.road_load_torque(0.0, pv) == 0.0
    v = P.vehicle
    # at speed on a flat road: rolling (saturated tanh) plus aero
    w = 20.0
    speed = v.wheel_radius_m * w
    expected = v.wheel_radius_m * (v.rolling_resistance * v.mass_kg * v.gravity_m_s2
                                   + 0.5 * v.air_density_kg_m3 * v.drag_area_m2 * speed**2)
    assert driveline.road_load_torque(w, pv) == pytest.approx(expected, rel=1e-9)
    # on a grade, a vehicle at rest feels the slope component only
    pg = pack(P.replace(vehicle={"road_grade_rad": 0.05}))
    assert driveline.road_load_torque(0.0, pg) == pytest.approx(
        v.wheel_radius_m * v.mass_kg * v.gravity_m_s2 * np.sin(0.05), rel=1e-12)

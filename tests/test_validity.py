"""Physical validity (issue 11): a parameter set that validates can never create energy or
produce NaN; impossible temperatures are refused by name."""

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import clutch_gym  # noqa: F401
from clutch_gym import plant as P
from clutch_gym.envs.core import EnvCore
from clutch_gym.params import ClutchParams, ParameterError, min_slip_gradient


def test_a_negative_slip_gradient_that_would_make_mu_negative_is_refused():
    """Issue 11 item 2: g between -0.04 (its bound) and about -0.01 made mu negative above
    a sliding speed of 1/|g| (the engine ran away, the car rolled backwards)."""
    g_min = min_slip_gradient(ClutchParams())
    assert -0.02 < g_min < 0.0
    ClutchParams().replace(friction={"slip_gradient_s_per_m": 0.95 * g_min})
    for g in (1.05 * g_min, -0.02, -0.04):
        with pytest.raises(ParameterError, match="friction.slip_gradient_s_per_m"):
            ClutchParams().replace(friction={"slip_gradient_s_per_m": g})


@pytest.mark.parametrize("section,field,value", [
    ("cushion", "progressivity", 709.0),                 # exp(a) overflowed: NaN from step 0
    ("thermal", "conductance_cushion_air_W_K", 0.0),     # implied ambient divided by zero
])
def test_values_that_gave_nan_are_refused(section, field, value):
    with pytest.raises(ParameterError, match=f"{section}.{field}"):
        ClutchParams().replace(**{section: {field: value}})


@pytest.mark.parametrize("temperatures,word", [
    ((1000.0, 80.0), "theta_cm"),            # implied an ambient of -2220 C
    ((80.0, 600.0), "ambient"),              # implies an ambient far beyond the fade table
    ({"theta_cm_C": (80.0, 900.0)}, "TemperatureRange.theta_cm_C"),
])
def test_impossible_temperatures_are_refused_by_name(temperatures, word):
    with pytest.raises(ValueError, match=word):
        gym.make("ClutchGym/Launch-v0", temperatures=temperatures)


def test_a_non_finite_state_raises_naming_the_row():
    core = EnvCore(2, "launch", temperatures="80_80")
    core.reset_indices(np.arange(2), np.random.default_rng(0))
    core.states[1, P.OMEGA_E] = np.nan          # what no valid parameter set can produce
    with pytest.raises(FloatingPointError, match="row 1"):
        core.step(np.zeros((2, 2)))


#: state columns that are physics (NaN marks "not yet" in the event times and the lurch)
_PHYSICAL = [k for k in range(P.N_STATE) if k not in (P.GEAR_OUT_TIME, P.GEAR_IN_TIME, P.LURCH)]

_FIELDS = {
    ("friction", "slip_gradient_s_per_m"): st.floats(-0.04, 0.04),
    ("friction", "scale"): st.floats(0.3, 2.0),
    ("friction", "static_ratio"): st.floats(0.05, 1.0),
    ("cushion", "progressivity"): st.floats(0.05, 50.0),
    ("cushion", "expansion_mm_per_K"): st.floats(-3e-3, 3e-3),
    ("thermal", "conductance_cushion_air_W_K"): st.floats(1e-3, 1.0),
    ("thermal", "conductance_facing_cushion_W_K"): st.floats(0.0, 1.0),
    ("vehicle", "mass_kg"): st.floats(500.0, 3000.0),
    ("vehicle", "road_grade_rad"): st.floats(-0.15, 0.15),
    ("engine", "delivered_torque_gain"): st.floats(0.5, 1.5),
    ("actuator", "time_constant_s"): st.floats(0.01, 1.0),
}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_valid_parameter_sets_stay_finite_and_dissipative(data):
    """Property (issue 11): any parameter set inside the declared bounds that validates,
    driven by random actions at either fidelity, keeps every state finite and the clutch's
    friction work non-negative and non-decreasing (a clutch never creates energy)."""
    changes: dict = {}
    for (section, field), strategy in _FIELDS.items():
        if data.draw(st.booleans(), label=f"change {section}.{field}"):
            changes.setdefault(section, {})[field] = data.draw(strategy, label=field)
    try:
        params = ClutchParams().replace(**changes)
    except ParameterError:
        assume(False)
    fidelity = data.draw(st.sampled_from(["paper", "vehicle"]), label="fidelity")
    theta_cm = data.draw(st.floats(80.0, 350.0), label="theta_cm")
    try:
        core = EnvCore(4, "launch_upshift", params=params,
                       temperatures={"theta_cm_C": (theta_cm, theta_cm),
                                     "theta_a_C": (20.0, 30.0)}, fidelity=fidelity)
    except ValueError:
        assume(False)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    core.reset_indices(np.arange(4), rng)
    work = core.states[:, P.WORK_FRICTION].copy()
    for _ in range(250):
        core.step(rng.uniform(-1.0, 1.0, (4, 2)))
        assert np.isfinite(core.states[:, _PHYSICAL]).all() and np.isfinite(core.obs_full).all()
        now = core.states[:, P.WORK_FRICTION]
        assert (now >= work - 1e-9).all()
        work = now.copy()
        done = core.terminated | core.truncated
        if done.any():
            core.reset_indices(np.flatnonzero(done), rng)
            work[done] = core.states[done, P.WORK_FRICTION]

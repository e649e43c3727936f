"""Concealed effects of the clutch itself (fade, slip curve, kiss drift, cushion), each named
end to end through the command; the fitted parameter file runs in an environment."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from end_to_end import end_to_end_tests

import clutch_gym  # noqa: F401
from clutch_gym.params import ClutchParams

EFFECTS = ("fade_exponential", "slip_stribeck", "kiss_drift_quadratic",
           "cushion_softening_nonlinear")


cli_cases, test_concealed_effect_is_named_end_to_end = end_to_end_tests(EFFECTS)


def test_report_and_fitted_parameters_load_into_an_environment(cli_cases):
    out = cli_cases["fade_exponential"]
    report = (out / "report.md").read_text()
    assert "fade_hinge" in report and "![residuals.png](residuals.png)" in report
    for fig in ("residuals.png", "fit_before_after.png", "mismatch_map.png"):
        assert (out / fig).stat().st_size > 10_000
    fitted = ClutchParams.from_toml(out / "fitted_params.toml")
    nominal = ClutchParams()
    # the accepted fade is folded into the fade table: hotter facings lose more friction
    hot = np.interp(330.0, fitted.friction.fade_temperature_C, fitted.friction.fade_factor)
    hot0 = np.interp(330.0, nominal.friction.fade_temperature_C, nominal.friction.fade_factor)
    assert hot < 0.95 * hot0
    env = gym.make("clutch_gym:ClutchGym/LaunchUpshift-v0", params=str(out / "fitted_params.toml"))
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample())
    assert np.all(np.isfinite(obs))
    assert env.unwrapped.params == fitted

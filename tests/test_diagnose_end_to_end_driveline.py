"""Concealed effects around the clutch (drive shaft, actuator, engine torque, road load, a
speed sensor), each named end to end through the command."""

from __future__ import annotations

import pytest
from end_to_end import CASES, check_named, diagnose_cases

EFFECTS = ("shaft_compliance", "actuator_deadtime_2nd_order", "engine_torque_bias_delay",
           "mass_grade", "speed_sensor_gain")


@pytest.fixture(scope="module")
def cli_cases(tmp_path_factory):
    return diagnose_cases(tmp_path_factory.mktemp("cli"), EFFECTS)


@pytest.mark.parametrize("effect", EFFECTS)
def test_concealed_effect_is_named_end_to_end(cli_cases, effect):
    check_named(cli_cases[effect], CASES[effect][0])


def test_every_case_is_in_one_of_the_two_files():
    from test_diagnose_end_to_end_clutch import EFFECTS as CLUTCH

    assert sorted(CLUTCH + EFFECTS) == sorted(CASES)

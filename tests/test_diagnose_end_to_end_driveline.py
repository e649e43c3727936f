"""Concealed effects around the clutch (drive shaft, actuator, engine torque, road load, a
speed sensor), each named end to end through the command."""

from __future__ import annotations

from end_to_end import CASES, end_to_end_tests

EFFECTS = ("shaft_compliance", "actuator_deadtime_2nd_order", "engine_torque_bias_delay",
           "mass_grade", "speed_sensor_gain")


cli_cases, test_concealed_effect_is_named_end_to_end = end_to_end_tests(EFFECTS)


def test_every_case_is_in_one_of_the_two_files():
    from test_diagnose_end_to_end_clutch import EFFECTS as CLUTCH

    assert sorted(CLUTCH + EFFECTS) == sorted(CASES)

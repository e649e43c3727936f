"""Parameter set: validation, TOML round trip, error messages, packing."""

import re

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from clutch_gym import layout
from clutch_gym.params import MAX_KNOTS, ClutchParams, ParameterError, pack


def test_defaults_validate():
    p = ClutchParams()
    # validation runs in __post_init__; a few derived values the rest of the package relies on
    assert p.kiss_point_mm == pytest.approx(4.8)
    assert p.gear_ratio(1) == pytest.approx(12.6)
    assert p.gear_ratio(2) == pytest.approx(7.35)


def test_toml_round_trip_defaults(tmp_path):
    p = ClutchParams()
    path = tmp_path / "params.toml"
    p.to_toml(path)
    assert ClutchParams.from_toml(path) == p


def test_toml_round_trip_non_default(tmp_path):
    p = ClutchParams().replace(
        vehicle={"mass_kg": 1512.5, "road_grade_rad": -0.04},
        engine={"full_load_speed_rad_s": (0.0, 200.0, 600.0),
                "full_load_torque_Nm": (0.0, 240.0, 100.0)},
        friction={"scale": 0.9},
        scenario={"substeps": 7},
    )
    assert p != ClutchParams()
    path = tmp_path / "custom.toml"
    p.to_toml(path)
    q = ClutchParams.from_toml(path)
    assert q == p
    assert q.engine.full_load_torque_Nm == (0.0, 240.0, 100.0)
    assert q.vehicle.mass_kg == 1512.5


def test_to_toml_is_atomic(tmp_path):
    path = tmp_path / "params.toml"
    path.write_text("stale content that is not TOML [[[")
    p = ClutchParams().replace(vehicle={"mass_kg": 1400.0})
    p.to_toml(path)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["params.toml"]
    assert not list(tmp_path.glob("*.tmp"))
    assert ClutchParams.from_toml(path) == p


# ---- validation errors name the field ---------------------------------------------------


def test_negative_inertia_rejected():
    with pytest.raises(ParameterError, match=r"driveline\.engine_inertia_kg_m2"):
        ClutchParams().replace(driveline={"engine_inertia_kg_m2": -1.0})


def test_kiss_point_outside_stroke_rejected():
    # 3.0 mm clearance x lever 4 = 12 mm kiss point, beyond the 8 mm stroke
    with pytest.raises(ParameterError, match=r"cushion\.clearance_ref_mm") as exc:
        ClutchParams().replace(cushion={"clearance_ref_mm": 3.0})
    assert "12.000" in str(exc.value)


def test_temperature_below_absolute_zero_rejected():
    with pytest.raises(ParameterError, match=r"thermal\.ambient_C.*absolute zero"):
        ClutchParams().replace(thermal={"ambient_C": -300.0})


def test_gear_ratios_must_decrease():
    with pytest.raises(ParameterError, match=r"driveline\.gear_ratios"):
        ClutchParams().replace(driveline={"gear_ratios": (2.1, 3.6)})
    with pytest.raises(ParameterError, match=r"driveline\.gear_ratios"):
        ClutchParams().replace(driveline={"gear_ratios": (3.0, 3.0)})


def test_fade_table_must_increase():
    temps = list(ClutchParams().friction.fade_temperature_C)
    temps[3], temps[4] = temps[4], temps[3]  # 300 before 275
    with pytest.raises(ParameterError, match=r"friction\.fade_temperature_C"):
        ClutchParams().replace(friction={"fade_temperature_C": tuple(temps)})
    temps = list(ClutchParams().friction.fade_temperature_C)
    temps[2] = temps[1]  # repeated knot
    with pytest.raises(ParameterError, match=r"friction\.fade_temperature_C"):
        ClutchParams().replace(friction={"fade_temperature_C": tuple(temps)})


def test_too_many_knots_rejected():
    n = MAX_KNOTS + 1
    with pytest.raises(ParameterError, match=r"engine\.full_load_speed_rad_s"):
        ClutchParams().replace(engine={
            "full_load_speed_rad_s": tuple(float(i * 50) for i in range(n)),
            "full_load_torque_Nm": tuple(100.0 for _ in range(n))})


def _write(path, text):
    path.write_text(text)
    return path


def test_toml_string_for_number(tmp_path):
    path = _write(tmp_path / "bad.toml", '[vehicle]\nmass_kg = "heavy"\n')
    with pytest.raises(ParameterError, match=r"vehicle\.mass_kg must be a number") as exc:
        ClutchParams.from_toml(path)
    assert str(path) in str(exc.value)


def test_toml_unknown_field(tmp_path):
    path = _write(tmp_path / "bad.toml", "[vehicle]\nmass_kg = 1300.0\nmass_lbs = 2866\n")
    with pytest.raises(ParameterError, match=r"mass_lbs") as exc:
        ClutchParams.from_toml(path)
    assert str(path) in str(exc.value)
    assert "vehicle" in str(exc.value)


def test_toml_unknown_section(tmp_path):
    path = _write(tmp_path / "bad.toml", "[vehicle]\nmass_kg = 1300.0\n\n[turbo]\nboost = 1.0\n")
    with pytest.raises(ParameterError, match=r"turbo") as exc:
        ClutchParams.from_toml(path)
    assert str(path) in str(exc.value)


def test_toml_out_of_bounds_value_names_file_and_field(tmp_path):
    path = _write(tmp_path / "bad.toml", "[actuator]\ntime_constant_s = 0.0\n")
    with pytest.raises(ParameterError, match=re.escape(str(path)) + r".*actuator\.time_constant_s"):
        ClutchParams.from_toml(path)


def test_toml_partial_file_keeps_defaults(tmp_path):
    path = _write(tmp_path / "partial.toml", "[vehicle]\nmass_kg = 1450\n")
    p = ClutchParams.from_toml(path)
    assert p.vehicle.mass_kg == 1450.0
    assert p.replace(vehicle={"mass_kg": 1300.0}) == ClutchParams()


def test_missing_file(tmp_path):
    path = tmp_path / "does_not_exist.toml"
    with pytest.raises(ParameterError, match=r"not found") as exc:
        ClutchParams.from_toml(path)
    assert str(path) in str(exc.value)


def test_replace_unknown_section():
    with pytest.raises(ParameterError, match=r"turbo"):
        ClutchParams().replace(turbo={"boost": 1.0})


# ---- packing --------------------------------------------------------------------------


def test_pack_layout_defaults():
    p = ClutchParams()
    pv = pack(p)
    assert pv.shape == (layout.PACKED_SIZE,)
    assert pv.dtype == np.float64
    assert pv[layout.FRICTION_NOMINAL] == p.friction.nominal
    assert pv[layout.VEHICLE_MASS_KG] == p.vehicle.mass_kg
    assert pv[layout.SCENARIO_SUBSTEPS] == p.scenario.substeps
    assert pv[layout.DRIVELINE_GEAR_RATIOS] == p.driveline.gear_ratios[0]
    assert pv[layout.DRIVELINE_GEAR_RATIOS + 1] == p.driveline.gear_ratios[1]
    assert pv[layout.GEOMETRY_MEAN_RADIUS_M] == pytest.approx(0.5 * (0.114 + 0.0775), rel=1e-15)
    assert pv[layout.GEOMETRY_FACE_AREA_M2] == pytest.approx(
        np.pi * (0.114**2 - 0.0775**2), rel=1e-15)


def test_pack_knot_tables_padded():
    p = ClutchParams()
    pv = pack(p)
    n_e = len(p.engine.full_load_speed_rad_s)
    n_f = len(p.friction.fade_temperature_C)
    assert pv[layout.ENGINE_FULL_LOAD_KNOTS] == n_e
    assert pv[layout.FRICTION_FADE_KNOTS] == n_f
    s0 = layout.ENGINE_FULL_LOAD_SPEED_RAD_S
    assert_array_equal(pv[s0:s0 + n_e], p.engine.full_load_speed_rad_s)
    assert_array_equal(pv[s0 + n_e:s0 + MAX_KNOTS], p.engine.full_load_speed_rad_s[-1])
    t0 = layout.ENGINE_FULL_LOAD_TORQUE_NM
    assert t0 - s0 == MAX_KNOTS
    assert_array_equal(pv[t0:t0 + n_e], p.engine.full_load_torque_Nm)
    f0 = layout.FRICTION_FADE_FACTOR
    assert_array_equal(pv[f0:f0 + n_f], p.friction.fade_factor)
    assert_array_equal(pv[f0 + n_f:f0 + MAX_KNOTS], p.friction.fade_factor[-1])


def test_pack_follows_changed_values():
    p = ClutchParams().replace(
        friction={"nominal": 0.35},
        vehicle={"road_grade_rad": 0.05},
        engine={"full_load_speed_rad_s": (0.0, 300.0, 650.0),
                "full_load_torque_Nm": (0.0, 250.0, 0.0)},
    )
    pv = pack(p)
    assert pv[layout.FRICTION_NOMINAL] == 0.35
    assert pv[layout.VEHICLE_ROAD_GRADE_RAD] == 0.05
    assert pv[layout.ENGINE_FULL_LOAD_KNOTS] == 3
    s0 = layout.ENGINE_FULL_LOAD_SPEED_RAD_S
    assert_array_equal(pv[s0:s0 + MAX_KNOTS], [0.0, 300.0] + [650.0] * (MAX_KNOTS - 2))


def test_layout_indices_distinct():
    from clutch_gym.params import LAYOUT

    covered = np.zeros(layout.PACKED_SIZE, int)
    for start, n in LAYOUT.values():
        covered[start:start + n] += 1
    assert_array_equal(covered, 1)  # every slot belongs to exactly one field

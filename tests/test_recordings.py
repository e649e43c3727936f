"""Recording files (clutch_gym.recordings): round trips, and every validation error naming the
file, the column and the row."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from clutch_gym.params import ClutchParams
from clutch_gym.recordings import (
    COLUMNS,
    REQUIRED,
    Recording,
    RecordingError,
    read_folder,
    read_recording,
    write_recording,
)

N = 30


def base_columns(n: int = N) -> dict[str, np.ndarray]:
    """A plausible launch: every column present, all checks pass."""
    i = np.arange(n, dtype=np.float64)
    return {
        "t_s": 0.01 * i,
        "omega_e_rad_s": 150.0 + 0.5 * i,
        "omega_c_rad_s": 5.0 * i,
        "T_e_Nm": np.full(n, 80.0),
        "x_to_mm": np.linspace(0.0, 8.0, n),
        "x_to_ref_mm": np.linspace(0.0, 8.2, n),
        "gear": np.ones(n, dtype=np.int64),
        "theta_cm_C": np.full(n, 150.0),
        "theta_cs_C": np.full(n, 120.0),
        "theta_a_C": np.full(n, 25.0),
        "T_fc_ref_Nm": np.full(n, 60.0),
        "T_e_req_Nm": np.full(n, 82.0),
    }


def make_rec(name: str = "run", **changes) -> Recording:
    cols = base_columns()
    cols.update(changes)
    cols = {k: v for k, v in cols.items() if v is not None}
    return Recording(name=name, path=None, **cols)


def cells(n: int = N) -> dict[str, list[str]]:
    """Base columns as CSV cell text, to be edited cell by cell."""
    return {c: [repr(v) for v in a.tolist()] for c, a in base_columns(n).items()}


def write_csv(folder: Path, cols: dict[str, list[str]], name: str = "run",
              sidecar: str | None = "", extra_lines: str = "") -> Path:
    """Write CSV text by hand, so a test controls every cell (pandas would 'fix' some)."""
    names = list(cols)
    rows = [",".join(names)]
    rows += [",".join(cols[c][i] for c in names) for i in range(len(cols[names[0]]))]
    path = folder / f"{name}.csv"
    path.write_text("\n".join(rows) + "\n" + extra_lines)
    if sidecar is not None:
        (folder / f"{name}.toml").write_text(sidecar)
    return path


def write_parquet(folder: Path, cols: dict, name: str = "run", sidecar: str = "") -> Path:
    path = folder / f"{name}.parquet"
    pd.DataFrame(cols).to_parquet(path, engine="pyarrow", index=False)
    (folder / f"{name}.toml").write_text(sidecar)
    return path


def raises(pattern: str):
    return pytest.raises(RecordingError, match=pattern)


def bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


# --------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_is_bit_exact(tmp_path: Path, suffix: str):
    rng = np.random.default_rng(7)
    n = 200
    cols = base_columns(n)
    # awkward doubles: 17 significant digits, subnormal, negative zero, huge exponent spread
    cols["t_s"] = np.cumsum(rng.uniform(1e-4, 2e-3, n))
    cols["omega_e_rad_s"] = rng.uniform(80.0, 600.0, n)
    cols["omega_c_rad_s"] = rng.uniform(-10.0, 600.0, n)
    cols["T_e_Nm"] = rng.uniform(-50, 300, n) * 10.0 ** rng.integers(-300, 1, n)
    cols["T_e_Nm"][:3] = [5e-324, -0.0, 1 / 3]
    cols["x_to_mm"] = rng.uniform(-0.5, 8.5, n)
    cols["gear"] = rng.integers(0, 3, n)
    (tmp_path / "vehicle.toml").write_text("[vehicle]\nmass_kg = 1500.0\n")
    sidecar = {"params": "vehicle.toml", "manoeuvre": "launch",
               "initial": {"theta_cm_C": 180.0, "theta_cs_C": 150.0, "theta_a_C": 25.0},
               "known": {"road_grade_rad": 0.02, "mass_kg": 1500.0}}
    rec = Recording(name="run", path=None, sidecar=sidecar,
                    params_path=tmp_path / "vehicle.toml", **cols)
    write_recording(rec, tmp_path / f"run{suffix}")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f"run{suffix}", "run.toml", "vehicle.toml"])  # no temp file left behind

    back = read_recording(tmp_path / f"run{suffix}")
    assert back.name == "run" and back.path == tmp_path / f"run{suffix}"
    assert list(back.columns()) == list(COLUMNS)
    for c, a in rec.columns().items():
        b = getattr(back, c)
        assert b.dtype == (np.int64 if c == "gear" else np.float64), c
        assert bits(b) == bits(a.astype(b.dtype)), c
    assert np.signbit(back.T_e_Nm[1]) and back.T_e_Nm[0] == 5e-324
    assert back.sidecar == sidecar
    assert back.params_path == (tmp_path / "vehicle.toml").resolve()
    assert back.params().vehicle.mass_kg == 1500.0
    assert back.params() is back.params()  # cached


def test_params_written_relative_to_sidecar(tmp_path: Path):
    (tmp_path / "vehicle.toml").write_text("[vehicle]\nmass_kg = 1400.0\n")
    (tmp_path / "runs").mkdir()
    rec = make_rec(params_path=None)
    rec.params_path = tmp_path / "vehicle.toml"
    write_recording(rec, tmp_path / "runs" / "a.parquet")
    assert 'params = "../vehicle.toml"' in (tmp_path / "runs" / "a.toml").read_text()
    # outside the recordings folder: only where the caller names the folder as a params root
    with raises(r"a\.toml: params resolves outside .*runs"):
        read_recording(tmp_path / "runs" / "a.parquet")
    back = read_recording(tmp_path / "runs" / "a.parquet", params_root=tmp_path)
    assert back.params_path == (tmp_path / "vehicle.toml").resolve()
    assert back.params().vehicle.mass_kg == 1400.0


def test_no_params_means_nominal_vehicle(tmp_path: Path):
    write_recording(make_rec(), tmp_path / "run.csv")
    back = read_recording(tmp_path / "run.csv")
    assert back.params_path is None and "params" not in back.sidecar
    assert back.params() == ClutchParams()


def test_accessors():
    rec = make_rec(sidecar={"initial": {"theta_cm_C": 180}, "known": {"mass_kg": 1300.0}})
    rec.validate()
    assert rec.n == N
    assert rec.duration_s == pytest.approx(0.01 * (N - 1))
    assert rec.initial("theta_cm_C") == 180.0 and isinstance(rec.initial("theta_cm_C"), float)
    assert rec.initial("theta_a_C") is None and rec.initial("theta_a_C", 20.0) == 20.0
    assert rec.known("mass_kg") == 1300.0 and rec.known("road_grade_rad", 0.0) == 0.0
    with pytest.raises(KeyError, match="theta_cm"):
        rec.initial("theta_cm")  # a typo must not silently give the default
    assert list(rec.columns()) == list(COLUMNS)
    part = make_rec(x_to_ref_mm=None, theta_cm_C=None, theta_cs_C=None, theta_a_C=None,
                    T_fc_ref_Nm=None, T_e_req_Nm=None)
    assert list(part.columns()) == [*REQUIRED[:4], "x_to_mm", "gear"]
    assert "n=30" in repr(rec)


def test_validate_casts_lists_and_integer_floats():
    cols = {c: a.tolist() for c, a in base_columns().items()}
    cols["gear"] = [1.0] * N  # integer-valued floats are gears
    rec = Recording(name="r", path=None, **cols)
    rec.validate()
    assert rec.gear.dtype == np.int64 and rec.t_s.dtype == np.float64


def test_fully_empty_optional_column_is_absent(tmp_path: Path):
    c = cells()
    c["theta_a_C"] = [""] * N
    rec = read_recording(write_csv(tmp_path, c))
    assert rec.theta_a_C is None and rec.theta_cm_C is not None


def test_trailing_blank_lines_are_ignored(tmp_path: Path):
    rec = read_recording(write_csv(tmp_path, cells(), extra_lines="\n\n"))
    assert rec.n == N


# --------------------------------------------------------------------------------------
# Column-name errors
# --------------------------------------------------------------------------------------


def test_missing_required_column(tmp_path: Path):
    c = cells()
    del c["T_e_Nm"]
    with raises(r"run\.csv: missing required column\(s\) T_e_Nm; present: t_s, omega_e_rad_s"):
        read_recording(write_csv(tmp_path, c))


def test_neither_position_column(tmp_path: Path):
    c = cells()
    del c["x_to_mm"], c["x_to_ref_mm"]
    with raises(r"run\.csv: needs x_to_mm .* or x_to_ref_mm .*found neither"):
        read_recording(write_csv(tmp_path, c))
    with raises(r"<in-memory recording run>: needs x_to_mm"):
        make_rec(x_to_mm=None, x_to_ref_mm=None).validate()


def test_misnamed_rpm_column_suggests_name_and_conversion(tmp_path: Path):
    c = cells()
    c["omega_e_rpm"] = [repr(v) for v in (base_columns()["omega_e_rad_s"] * 30 / np.pi).tolist()]
    del c["omega_e_rad_s"]
    with raises(r"run\.csv: unknown column 'omega_e_rpm': did you mean omega_e_rad_s\? "
                r"\(values look like rpm: convert with \* pi / 30\)"):
        read_recording(write_csv(tmp_path, c))


@pytest.mark.parametrize("bad, hint", [
    ("x_to_m", r"did you mean x_to_mm\? \(metres\? convert with \* 1000\)"),
    ("theta_cm_K", r"did you mean theta_cm_C\? \(Kelvin\? convert with - 273\.15\)"),
    (" T_e_Nm", r"did you mean T_e_Nm\? \(stray whitespace"),
    ("banana", r"known columns: t_s, omega_e_rad_s"),
])
def test_unknown_column_hints(tmp_path: Path, bad: str, hint: str):
    c = cells()
    c[bad] = ["1.0"] * N
    # a name that is not an identifier is described, not repeated
    name = "'" + re.escape(bad) + "'" if bad.isidentifier() else r"<a \d+-character name .*>"
    with raises(r"run\.csv: unknown column " + name + ": " + hint):
        read_recording(write_csv(tmp_path, c))


@pytest.mark.parametrize("body", ["0,0;100,0\n0,01;100,0\n", "0.0;100.0\n0.01;100.0\n"])
def test_semicolon_separator_is_recognised(tmp_path: Path, body: str):
    path = tmp_path / "run.csv"
    path.write_text("t_s;omega_e_rad_s\n" + body)
    (tmp_path / "run.toml").write_text("")
    with raises(r"run\.csv: .*seems to use ';' as separator"):
        read_recording(path)


def test_duplicate_column_csv(tmp_path: Path):
    path = write_csv(tmp_path, cells())
    text = path.read_text().splitlines()
    path.write_text("\n".join([text[0] + ",gear"] + [ln + ",1" for ln in text[1:]]) + "\n")
    with raises(r"run\.csv: duplicate column name\(s\) \['gear'\]"):
        read_recording(path)


def test_duplicate_column_parquet(tmp_path: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = base_columns()
    table = pa.table([pa.array(a) for a in cols.values()] + [pa.array(cols["t_s"])],
                     names=[*cols, "t_s"])
    pq.write_table(table, tmp_path / "run.parquet")
    (tmp_path / "run.toml").write_text("")
    with raises(r"run\.parquet: duplicate column name\(s\) \['t_s'\]"):
        read_recording(tmp_path / "run.parquet")


def test_line_with_extra_field_names_the_line(tmp_path: Path):
    path = write_csv(tmp_path, cells())
    lines = path.read_text().splitlines()
    lines[4] += ",7"
    path.write_text("\n".join(lines) + "\n")
    with raises(r"run\.csv: cannot parse CSV: .*line 5"):
        read_recording(path)


# --------------------------------------------------------------------------------------
# Cell errors
# --------------------------------------------------------------------------------------


def test_non_numeric_cell_names_row_and_line(tmp_path: Path):
    c = cells()
    c["T_e_Nm"][16] = "abc"
    with raises(r"run\.csv: column T_e_Nm, row 17 \(line 18\): "
                r"not a number \(text of 3 characters\)"):
        read_recording(write_csv(tmp_path, c))


def test_non_numeric_cell_parquet(tmp_path: Path):
    cols = {c: a.tolist() for c, a in base_columns().items()}
    cols["omega_c_rad_s"] = [repr(v) for v in cols["omega_c_rad_s"]]
    cols["omega_c_rad_s"][3] = "n/a rad/s"
    with raises(r"run\.parquet: column omega_c_rad_s, row 4: "
                r"not a number \(text of 9 characters\)"):
        read_recording(write_parquet(tmp_path, cols))


def test_boolean_column_is_not_numbers(tmp_path: Path):
    cols = dict(base_columns())
    cols["gear"] = np.ones(N, dtype=bool)
    with raises(r"run\.parquet: column gear, row 1: booleans"):
        read_recording(write_parquet(tmp_path, cols))


@pytest.mark.parametrize("col, bad_rows, cell, first", [
    ("x_to_mm", [4, 8], "", "nan"),            # empty cells
    ("T_e_Nm", [11], "inf", "inf"),
    ("omega_e_rad_s", [0, 1, 2], "NaN", "nan"),
    ("t_s", [29], "-inf", "-inf"),
])
def test_non_finite_cells(tmp_path: Path, col: str, bad_rows: list[int], cell: str, first: str):
    c = cells()
    for i in bad_rows:
        c[col][i] = cell
    r = bad_rows[0] + 1
    with raises(rf"run\.csv: column {col}, row {r} \(line {r + 1}\): {first}: "
                rf"{len(bad_rows)} value\(s\) are NaN, empty or inf"):
        read_recording(write_csv(tmp_path, c))


def test_partially_empty_optional_column(tmp_path: Path):
    c = cells()
    c["theta_a_C"][5:] = [""] * (N - 5)
    with raises(r"run\.csv: column theta_a_C, row 6 \(line 7\): nan: 25 value\(s\)"):
        read_recording(write_csv(tmp_path, c))


def test_null_in_parquet_names_row_without_line(tmp_path: Path):
    cols = dict(base_columns())
    cols["T_fc_ref_Nm"] = cols["T_fc_ref_Nm"].copy()
    cols["T_fc_ref_Nm"][9] = np.nan
    with pytest.raises(RecordingError) as err:
        read_recording(write_parquet(tmp_path, cols))
    msg = str(err.value)
    assert re.search(r"run\.parquet: column T_fc_ref_Nm, row 10: nan: 1 value", msg), msg
    assert "line" not in msg


def test_blank_line_inside_data_is_an_error(tmp_path: Path):
    path = write_csv(tmp_path, cells())
    lines = path.read_text().splitlines()
    lines.insert(6, "")  # becomes line 7, data row 6
    path.write_text("\n".join(lines) + "\n")
    with raises(r"run\.csv: column t_s, row 6 \(line 7\): nan"):
        read_recording(path)


def test_row_with_missing_fields(tmp_path: Path):
    path = write_csv(tmp_path, cells())
    lines = path.read_text().splitlines()
    lines[3] = ",".join(lines[3].split(",")[:-1])  # drops the last column's cell of row 3
    path.write_text("\n".join(lines) + "\n")
    with raises(r"run\.csv: column T_e_req_Nm, row 3 \(line 4\): nan: 1 value"):
        read_recording(path)


# --------------------------------------------------------------------------------------
# Time, gear and unit checks
# --------------------------------------------------------------------------------------


def test_time_not_strictly_increasing(tmp_path: Path):
    c = cells()
    c["t_s"][9] = "0.08"  # row 10 repeats row 9's value
    with raises(r"run\.csv: column t_s, row 10 \(line 11\): not strictly increasing: "
                r"t_s = 0\.08 after 0\.08"):
        read_recording(write_csv(tmp_path, c))
    t = base_columns()["t_s"].copy()
    t[20] = 0.1
    with raises(r"<in-memory recording run>: column t_s, row 21: not strictly increasing: "
                r"t_s = 0\.1 after 0\.19"):
        make_rec(t_s=t).validate()


def test_fewer_than_two_rows(tmp_path: Path):
    with raises(r"run\.csv: column t_s: needs at least 2 rows, got 1"):
        read_recording(write_csv(tmp_path, cells(1)))


@pytest.mark.parametrize("value, row", [(1.5, 7), (-1.0, 3), (11.0, 30)])
def test_bad_gear(tmp_path: Path, value: float, row: int):
    c = cells()
    c["gear"][row - 1] = repr(value)
    with raises(rf"run\.csv: column gear, row {row} \(line {row + 1}\): {value!r} is not a "
                r"gear: expected an integer 0\.\.10"):
        read_recording(write_csv(tmp_path, c))


def _set(col: str, row: int, value: float, **more) -> Recording:
    a = base_columns()[col].astype(np.float64).copy()
    a[row - 1] = value
    return make_rec(**{col: a}, **more)


@pytest.mark.parametrize("col, row, value, pattern", [
    ("omega_e_rad_s", 12, 6000.0, r"looks like rpm \(max \|value\| 6000\.0\); expected rad/s"),
    ("omega_c_rad_s", 5, -1300.0, r"looks like rpm"),
    ("T_e_Nm", 8, 6000.0, r"6000\.0 is implausible for a car; unit\? expected N m"),
    ("T_e_req_Nm", 7, -7000.0, r"-7000\.0 is implausible for a car; unit\? expected N m"),
    ("x_to_mm", 9, 800.0, r"800\.0 looks like um or percent"),
    ("x_to_ref_mm", 2, -2.0, r"-2\.0 is below -1 mm"),
    ("theta_cm_C", 4, 900.0, r"900\.0 looks like Kelvin or Fahrenheit"),
    ("theta_a_C", 6, 298.15, r"298\.15 is outside -60\.\.100 C for ambient air: looks like "
                             r"Kelvin/Fahrenheit"),
    ("theta_cs_C", 3, -80.0, r"-80\.0 is below -60 C"),
])
def test_implausible_units(col: str, row: int, value: float, pattern: str):
    with raises(rf"<in-memory recording run>: column {col}, row {row}: " + pattern):
        _set(col, row, value).validate()


def test_position_in_metres():
    x = base_columns()["x_to_mm"] / 1000.0  # 0 .. 0.008
    with raises(r"column x_to_mm, row 30: looks like metres \(max \|value\| 0\.008\)"):
        make_rec(x_to_mm=x).validate()
    make_rec(x_to_mm=np.zeros(N)).validate()  # constantly open is fine


def test_plausibility_errors_name_the_csv_line(tmp_path: Path):
    c = cells()
    c["omega_e_rad_s"][11] = "6000.0"
    with raises(r"run\.csv: column omega_e_rad_s, row 12 \(line 13\): looks like rpm"):
        read_recording(write_csv(tmp_path, c))


def test_coarse_sampling():
    t = np.arange(N) * 2.0
    with raises(r"column t_s: median sample step 2 s is too coarse for driveline dynamics"):
        make_rec(t_s=t).validate()
    t = np.arange(N) * 0.01
    t[-1] = 100.0  # one gap is jitter, not coarse sampling
    make_rec(t_s=t).validate()


def test_length_mismatch_and_dtype_in_memory():
    with raises(r"<in-memory recording run>: column T_e_Nm: has 29 values but t_s has 30"):
        make_rec(T_e_Nm=np.zeros(N - 1)).validate()
    with raises(r"column gear: must hold real numbers, got dtype <U1"):
        make_rec(gear=np.array(["1"] * N)).validate()
    with raises(r"column gear: must hold real numbers, got dtype bool"):
        make_rec(gear=np.ones(N, dtype=bool)).validate()


# --------------------------------------------------------------------------------------
# Sidecar
# --------------------------------------------------------------------------------------


def test_missing_sidecar(tmp_path: Path):
    path = write_csv(tmp_path, cells(), sidecar=None)
    with raises(r"run\.csv: sidecar .*run\.toml not found"):
        read_recording(path)


def test_unknown_sidecar_key(tmp_path: Path):
    path = write_csv(tmp_path, cells(), sidecar='parms = "vehicle.toml"\n')
    with raises(r"run\.toml: unknown sidecar key 'parms'; allowed keys: params, manoeuvre, "
                r"initial, known"):
        read_recording(path)


@pytest.mark.parametrize("text, pattern", [
    ("[known]\ndriver = 3.0\n", r"unknown key 'driver' in \[known\]; allowed keys: "
                                r"road_grade_rad, mass_kg"),
    ("[initial]\ntheta_e_C = 90.0\n", r"unknown key 'theta_e_C' in \[initial\]"),
    ('[known]\nmass_kg = "heavy"\n',
     r"known\.mass_kg must be a finite number, got text of 5 characters"),
    ("[initial]\ntheta_cm_C = true\n", r"initial\.theta_cm_C must be a finite number"),
    ("[initial]\ntheta_a_C = 298.0\n", r"initial\.theta_a_C: 298\.0 is outside"),
    ("[known]\nroad_grade_rad = 5.0\n", r"known\.road_grade_rad: .*degrees or percent"),
    ("manoeuvre = 3\n", r"manoeuvre must be a string"),
    ("initial = 3\n", r"\[initial\] must be a table"),
    ("params = [\n", r"not valid TOML"),
])
def test_bad_sidecar_values(tmp_path: Path, text: str, pattern: str):
    path = write_csv(tmp_path, cells(), sidecar=text)
    with raises(r"run\.toml: " + pattern):
        read_recording(path)


def test_params_file_missing_names_both_files(tmp_path: Path):
    path = write_csv(tmp_path, cells(), sidecar='params = "car.toml"\n')
    with raises(r"run\.toml: params file 'car\.toml' not found \(looked for .*car\.toml\)"):
        read_recording(path)


def test_bad_params_file_names_the_field(tmp_path: Path):
    (tmp_path / "car.toml").write_text("[vehicle]\nmass_kg = -5.0\n")
    path = write_csv(tmp_path, cells(), sidecar='params = "car.toml"\n')
    with raises(r"run\.toml: params file .*car\.toml is invalid: .*vehicle\.mass_kg"):
        read_recording(path)


# --------------------------------------------------------------------------------------
# Folders
# --------------------------------------------------------------------------------------


def test_read_folder_sorts_and_lists_other_files(tmp_path: Path):
    (tmp_path / "vehicle.toml").write_text("[vehicle]\nmass_kg = 1350.0\n")
    write_csv(tmp_path, cells(), name="b_upshift", sidecar='params = "vehicle.toml"\n')
    write_parquet(tmp_path, base_columns(), name="a_launch")
    write_csv(tmp_path, cells(), name="c_launch")
    (tmp_path / "answer_key.json").write_text("{}")
    sub = tmp_path / "more"
    sub.mkdir()
    write_csv(sub, cells(), name="0_hidden")  # subfolders are not searched
    recs, others = read_folder(tmp_path)
    assert [r.name for r in recs] == ["a_launch", "b_upshift", "c_launch"]
    assert others == [tmp_path / "answer_key.json", tmp_path / "vehicle.toml"]
    assert recs[1].params().vehicle.mass_kg == 1350.0


def test_read_folder_errors(tmp_path: Path):
    with raises(r"nope: folder not found"):
        read_folder(tmp_path / "nope")
    (tmp_path / "notes.txt").write_text("x")
    with raises(r"holds no recording"):
        read_folder(tmp_path)
    write_csv(tmp_path, cells(), name="run")
    write_parquet(tmp_path, base_columns(), name="run")
    with raises(r"two recordings named 'run': run\.csv and run\.parquet"):
        read_folder(tmp_path)


def test_read_folder_stops_at_a_bad_recording(tmp_path: Path):
    write_csv(tmp_path, cells(), name="good")
    c = cells()
    c["gear"][0] = "x"
    write_csv(tmp_path, c, name="bad")
    with raises(r"bad\.csv: column gear, row 1 \(line 2\): not a number \(text of 1 characters\)"):
        read_folder(tmp_path)


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def test_write_format_and_suffix(tmp_path: Path):
    rec = make_rec()
    write_recording(rec, tmp_path / "x", fmt="parquet")
    assert (tmp_path / "x.parquet").is_file() and (tmp_path / "x.toml").is_file()
    assert read_recording(tmp_path / "x.parquet").n == N
    with raises(r"suffix '\.csv' does not match fmt 'parquet'"):
        write_recording(rec, tmp_path / "y.csv", fmt="parquet")
    with raises(r"y\.txt: expected suffix \.csv or \.parquet"):
        write_recording(rec, tmp_path / "y.txt")
    with raises(r"not a recording: expected suffix"):
        read_recording(tmp_path / "x.toml")


def test_write_refuses_invalid_and_ambiguous(tmp_path: Path):
    with raises(r"column gear, row 7: 1\.5 is not a gear"):
        _set("gear", 7, 1.5).validate()
    gear = base_columns()["gear"].astype(float)
    gear[6] = 1.5
    with raises(r"column gear, row 7"):
        write_recording(make_rec(gear=gear), tmp_path / "r.csv")
    assert list(tmp_path.iterdir()) == []  # nothing written
    rec = make_rec(sidecar={"params": "vehicle.toml"})
    with raises(r"sidecar names params 'vehicle\.toml' but params_path is None"):
        write_recording(rec, tmp_path / "r.csv")


# --------------------------------------------------------------------------------------
# Confinement (issue 11): nothing outside the recordings folder is read or repeated
# --------------------------------------------------------------------------------------


SECRET = "hunter2-secret-line"


@pytest.fixture
def outside(tmp_path: Path) -> Path:
    """A valid parameter file and a 'secret' file outside the recordings folder."""
    out = tmp_path / "outside"
    out.mkdir()
    (out / "car.toml").write_text("[vehicle]\nmass_kg = 1777.0\n")
    (out / "secret.csv").write_text(SECRET + "\n" + SECRET + "\n")
    (out / "secret.toml").write_text("")
    (tmp_path / "rec").mkdir()
    return out


@pytest.mark.parametrize("params", ["../outside/car.toml", "ABS", "/proc/self/environ",
                                    "sub/../../outside/car.toml", "link.toml"])
def test_params_outside_the_folder_is_refused(tmp_path: Path, outside: Path, params: str):
    rec_dir = tmp_path / "rec"
    (rec_dir / "link.toml").symlink_to(outside / "car.toml")
    if params == "ABS":
        params = str(outside / "car.toml")
    path = write_csv(rec_dir, cells(), sidecar=f"params = {params!r}\n".replace("'", '"'))
    with raises(r"run\.toml: params (must be a path relative|resolves outside)"):
        read_recording(path)
    with raises(r"run\.toml: params"):
        read_folder(rec_dir)


def test_params_root_admits_a_named_folder(tmp_path: Path, outside: Path):
    rec_dir = tmp_path / "rec"
    (rec_dir / "link.toml").symlink_to(outside / "car.toml")
    path = write_csv(rec_dir, cells(), sidecar='params = "../outside/car.toml"\n')
    rec = read_folder(rec_dir, params_root=outside)[0][0]
    assert rec.params().vehicle.mass_kg == 1777.0
    path.with_suffix(".toml").write_text('params = "link.toml"\n')   # a link into the root
    assert read_recording(path, params_root=outside).params().vehicle.mass_kg == 1777.0
    # a symlink inside the folder to a file inside it is fine
    (rec_dir / "own.toml").write_text("[vehicle]\nmass_kg = 1555.0\n")
    (rec_dir / "alias.toml").symlink_to(rec_dir / "own.toml")
    path.with_suffix(".toml").write_text('params = "alias.toml"\n')
    assert read_recording(path).params().vehicle.mass_kg == 1555.0


@pytest.mark.parametrize("what", ["data", "sidecar"])
def test_symlinked_recording_out_of_the_folder_is_refused(tmp_path: Path, outside: Path,
                                                           what: str):
    rec_dir = tmp_path / "rec"
    if what == "data":
        (rec_dir / "run.csv").symlink_to(outside / "secret.csv")
        (rec_dir / "run.toml").write_text("")
    else:
        write_csv(rec_dir, cells(), sidecar=None)
        (rec_dir / "run.toml").symlink_to(outside / "secret.toml")
    for read in (lambda: read_folder(rec_dir), lambda: read_recording(rec_dir / "run.csv")):
        with pytest.raises(RecordingError, match="symlink to a file outside") as err:
            read()
        assert SECRET not in str(err.value)


def test_first_line_of_a_non_recording_is_not_echoed(tmp_path: Path):
    path = tmp_path / "run.csv"
    (tmp_path / "run.toml").write_text("")
    for text in (SECRET + "\n1\n", SECRET.replace("-", ";") + "\n1\n", "a,b\nx,y\n",
                 f"t_s,{SECRET}\n0.0,1.0\n"):
        path.write_text(text)
        with pytest.raises(RecordingError) as err:
            read_recording(path)
        assert SECRET not in str(err.value) and SECRET.replace("-", ";") not in str(err.value)
        assert "run.csv" in str(err.value)


def test_non_utf8_files_are_clean_errors(tmp_path: Path):
    path = write_csv(tmp_path, cells(), sidecar=None)
    (tmp_path / "run.toml").write_bytes(b'manoeuvre = "d\xe9part"\n')
    with raises(r"run\.toml: not UTF-8 text \(first undecodable byte at offset 14\)"):
        read_recording(path)
    (tmp_path / "run.toml").write_text("")
    lines = path.read_bytes().split(b"\n")
    lines[5] = lines[5].replace(b"1", b"\xff", 1)
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(RecordingError, match=r"run\.csv: not UTF-8 text") as err:
        read_recording(path)
    assert "0xff" not in str(err.value) and "\\xff" not in str(err.value)
    (tmp_path / "car.toml").write_bytes(b"[vehicle]\nmass_kg = 1\xff00.0\n")
    (tmp_path / "run.toml").write_text('params = "car.toml"\n')
    path.write_text("\n".join(",".join(r) for r in zip(*[[k, *v] for k, v in cells().items()],
                                                         strict=True)) + "\n")
    with raises(r"run\.toml: params file .*car\.toml is not UTF-8 text"):
        read_recording(path)


def test_csv_is_read_in_chunks_with_the_right_rows(tmp_path: Path, monkeypatch):
    import clutch_gym.recordings as recordings

    monkeypatch.setattr(recordings, "CSV_CHUNK_ROWS", 7)
    rec = read_recording(write_csv(tmp_path, cells(), extra_lines="\n\n\n"))
    assert rec.n == N and bits(rec.t_s) == bits(base_columns()["t_s"])
    c = cells()
    c["T_e_Nm"][23] = "abc"
    with raises(r"run\.csv: column T_e_Nm, row 24 \(line 25\): not a number"):
        read_recording(write_csv(tmp_path, c))

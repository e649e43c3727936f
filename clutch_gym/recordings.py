"""Measured runs of a real vehicle (or of another simulator) as files clutch_gym can read.

Data file
---------
One file per run, CSV (``.csv``) or Parquet (``.parquet``), one row per sample. Column names
carry the unit, so a file explains itself and a unit slip shows in the name:

=================  ======  ==============  ==================================================
column             unit    required        meaning
=================  ======  ==============  ==================================================
``t_s``            s       yes             time, strictly increasing
``omega_e_rad_s``  rad/s   yes             engine speed
``omega_c_rad_s``  rad/s   yes             clutch / primary-shaft speed
``T_e_Nm``         N m     yes             engine torque (command or ECU estimate)
``x_to_mm``        mm      one of the two  measured throwout-bearing position
                                           (0 = open, ~8 = closed)
``x_to_ref_mm``    mm      one of the two  actuator position command
``gear``           \\-      yes             engaged gear, 0 = neutral
``theta_cm_C``     C       no              clutch-facing temperature
``theta_cs_C``     C       no              cushion-spring temperature
``theta_a_C``      C       no              ambient temperature
``T_fc_ref_Nm``    N m     no              clutch torque the controller asked for
``T_e_req_Nm``     N m     no              engine torque the TCU requested (its torque
                                           intervention, the engine's input: before the
                                           engine's delay and lag, which ``T_e_Nm`` comes
                                           after; the diagnosis identifies them from the pair)
=================  ======  ==============  ==================================================

Every cell of a present column must be a finite number; nothing is dropped, clipped or
interpolated. An optional column is all or nothing: a column whose every cell is empty is
read as absent, a column with some empty cells is an error. In CSV, trailing blank lines are
ignored; a blank line inside the data is an error (its row is empty). CSV is written with
``repr`` floats, so a written file reads back bit for bit.

Sidecar
-------
Beside each data file sits a TOML sidecar with the same stem (``run_01.csv`` ->
``run_01.toml``); it is required, even if empty. Schema (every key optional)::

    params = "vehicle.toml"   # parameter file of the vehicle, relative to the sidecar
                              # (absent = clutch_gym's built-in nominal vehicle, ClutchParams())
    manoeuvre = "launch"      # free text ("launch", "upshift", ...)
    [initial]                 # initial temperatures, C
    theta_cm_C = 180.0
    theta_cs_C = 150.0
    theta_a_C = 25.0
    [known]                   # anything known about the run
    road_grade_rad = 0.0
    mass_kg = 1300.0
    [tolerance]               # how well the [known] / [initial] values are known: the true
    mass_kg = 26.0            # value lies within value +- tolerance (about 95 %), in the
    road_grade_rad = 0.003    # key's own unit
    theta_cm_C = 10.0

=========================  ======  ======================================================
key                        type    meaning
=========================  ======  ======================================================
``params``                 string  parameter file (``clutch_gym.params.load_params``)
``manoeuvre``              string  what the run was
``initial.theta_cm_C``     number  facing temperature at ``t_s[0]``, C
``initial.theta_cs_C``     number  cushion-spring temperature at ``t_s[0]``, C
``initial.theta_a_C``      number  ambient temperature, C
``known.road_grade_rad``   number  road grade, rad, positive uphill
``known.mass_kg``          number  vehicle mass, kg
``tolerance.mass_kg``      number  half-width of the ~95 % interval of the run's mass, kg
``tolerance.road_grade_rad`` number  ... of its road grade, rad
``tolerance.theta_cm_C``   number  ... of its initial facing temperature, C
=========================  ======  ======================================================

A tolerance says how far the run's true value may lie from the stated one (a driver, fuel
and instrumentation change the mass run to run; a test track is surveyed to a few tenths of
a percent of grade). The diagnosis estimates such per-run quantities as nuisance parameters
held within the tolerance (``clutch_gym.diagnose.nuisance``); where a run states none, the
documented defaults there apply.

Any other key is an error (a typo must not silently mean "unknown"). The parameter file must
exist and load; both are checked when the recording is read.

Confinement: ``params`` must be a relative path that resolves (symlinks followed) inside the
recordings folder, or inside the ``params_root`` folder given to :func:`read_recording` /
:func:`read_folder` (``clutch-gym diagnose --params-root``); absolute paths, ``../`` out of
both and symlinks pointing outside are refused. A data file or sidecar that is a symlink to
a file outside its folder is refused too. A recording is read only from where it says it is.

Errors
------
Every problem raises :class:`RecordingError`, whose message names the file and, where there
is one, the column and the 1-based data row; for CSV also the file line (the header is line
1), e.g. ``run.csv: column T_e_Nm, row 17 (line 18): not a number (text of 3 characters)``.
Messages never repeat a file's text (a cell, a header line, a sidecar string): the file may
not be a recording at all, and its first line is nobody's business. Column and key names are
quoted only when they are plain identifiers; parsed numbers are quoted (they carry a unit
hint).
"""

from __future__ import annotations

import difflib
import math
import os
import re
import tomllib
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clutch_gym.params import ClutchParams, ParameterError, load_params

COLUMNS: dict[str, str] = {
    "t_s": "s: time, strictly increasing",
    "omega_e_rad_s": "rad/s: engine speed",
    "omega_c_rad_s": "rad/s: clutch / primary-shaft speed",
    "T_e_Nm": "N m: engine torque (command or ECU estimate)",
    "x_to_mm": "mm: measured throwout-bearing position (0 = open, ~8 = closed)",
    "x_to_ref_mm": "mm: actuator position command",
    "gear": "-: engaged gear, 0 = neutral",
    "theta_cm_C": "C: clutch-facing temperature",
    "theta_cs_C": "C: cushion-spring temperature",
    "theta_a_C": "C: ambient temperature",
    "T_fc_ref_Nm": "N m: clutch torque the controller asked for",
    "T_e_req_Nm": "N m: engine torque the TCU requested (before the engine's delay and lag)",
}
REQUIRED: tuple[str, ...] = ("t_s", "omega_e_rad_s", "omega_c_rad_s", "T_e_Nm", "gear")
#: At least one of these must be present.
POSITION_COLUMNS: tuple[str, ...] = ("x_to_mm", "x_to_ref_mm")
OPTIONAL: tuple[str, ...] = tuple(c for c in COLUMNS if c not in REQUIRED)

SUFFIXES: dict[str, str] = {".csv": "csv", ".parquet": "parquet"}
SIDECAR_KEYS: tuple[str, ...] = ("params", "manoeuvre", "initial", "known", "tolerance")
INITIAL_KEYS: tuple[str, ...] = ("theta_cm_C", "theta_cs_C", "theta_a_C")
KNOWN_KEYS: tuple[str, ...] = ("road_grade_rad", "mass_kg")
TOLERANCE_KEYS: tuple[str, ...] = ("mass_kg", "road_grade_rad", "theta_cm_C")

# ---- plausibility bounds (unit-slip heuristics) ------------------------------------------
# Speeds: 1200 rad/s is ~11,500 rpm, beyond any road-car engine; a speed column above it is
# almost surely logged in rpm (idle alone is 800 rpm = 84 rad/s, which rad/s never reaches).
MAX_SPEED_RAD_S = 1200.0
# Throwout-bearing travel is ~8 mm. A varying column that never reaches 0.05 mm is the same
# travel in metres (0.008); anything above 100 mm is micrometres or a 0-100 % pedal scale.
# Small negative values are sensor offset around the open position; below -1 mm is not.
MIN_POSITION_SPAN_MM = 0.05
MAX_POSITION_MM = 100.0
MIN_POSITION_MM = -1.0
# Facings flash at 300-400 C and char above ~500 C; 700 C is out of reach, so a higher value
# is Kelvin or Fahrenheit. Ambient air on Earth lies within -60..+60 C (100 leaves margin for
# an under-bonnet sensor); 25 C ambient reads 298 K or 77 F. Nothing in a car is below -60 C.
MAX_TEMPERATURE_C = 700.0
AMBIENT_RANGE_C = (-60.0, 100.0)
MIN_TEMPERATURE_C = -60.0
# The largest road-car engines give ~2000 N m; 5000 N m is a unit slip (N mm, lbf in, ...).
MAX_TORQUE_NM = 5000.0
# Driveline dynamics (shuffle ~2-10 Hz, a launch in ~1 s) need samples well below 1 s. A larger
# median step is also what t_s logged in ms or us looks like.
MAX_MEDIAN_DT_S = 1.0
MAX_GEAR = 10
# Same bounds as the parameter file (params.VehicleParams): a grade beyond 0.3 rad (30 %) is
# degrees or percent.
MAX_GRADE_RAD = 0.3

_FLOAT_COLUMNS: tuple[str, ...] = tuple(c for c in COLUMNS if c != "gear")
_TEMPERATURES: tuple[str, ...] = ("theta_cm_C", "theta_cs_C", "theta_a_C")


class RecordingError(ValueError):
    """A recording or its sidecar is invalid; the message names the file (and column, row)."""


_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")


def _name(s: object) -> str:
    """A column or key name for a message: quoted when it is a plain identifier, else only
    described (it may be the first line of a file that is not a recording)."""
    s = str(s)
    if _IDENTIFIER.fullmatch(s):
        return repr(s)
    return f"<a {len(s)}-character name that is not an identifier>"


def _kind(v: object) -> str:
    """What a value is, without its text: numbers as themselves, anything else by type."""
    if _is_number(v):
        return repr(v)
    if isinstance(v, str):
        return f"text of {len(v)} characters"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "an array"
    return f"a value of type {type(v).__name__}"


def _utf8_problem(exc: UnicodeDecodeError) -> str:
    return f"not UTF-8 text (first undecodable byte at offset {exc.start}); save it as UTF-8"


def _inside(path: Path, roots: Iterable[Path]) -> bool:
    """``path`` (resolved, symlinks followed) lies inside one of ``roots`` (resolved)."""
    real = path.resolve()
    return any(real == r or r in real.parents for r in roots)


# --------------------------------------------------------------------------------------
# Recording
# --------------------------------------------------------------------------------------


# eq=False: the generated __eq__ would compare numpy arrays with ==, which raises.
@dataclass(eq=False)
class Recording:
    """One measured run: the columns as numpy arrays, plus the parsed sidecar.

    Construct in memory and call :meth:`validate`, or read with :func:`read_recording`
    (which validates). ``validate`` also casts the arrays to float64 (``gear``: int64) once
    every check has passed, when the cast is lossless.
    """

    name: str
    path: Path | None
    t_s: np.ndarray
    omega_e_rad_s: np.ndarray
    omega_c_rad_s: np.ndarray
    T_e_Nm: np.ndarray
    gear: np.ndarray
    x_to_mm: np.ndarray | None = None
    x_to_ref_mm: np.ndarray | None = None
    theta_cm_C: np.ndarray | None = None
    theta_cs_C: np.ndarray | None = None
    theta_a_C: np.ndarray | None = None
    T_fc_ref_Nm: np.ndarray | None = None
    T_e_req_Nm: np.ndarray | None = None
    sidecar: dict = field(default_factory=dict)
    params_path: Path | None = None
    # (params_path, ClutchParams) of the last params() call; keyed so a changed path reloads
    _params_cache: tuple[Path | None, ClutchParams] | None = field(
        default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.path is not None:
            self.path = Path(self.path)
        if self.params_path is not None:
            self.params_path = Path(self.params_path)
        # lists and pandas Series in, numpy out; dtypes are checked by validate()
        for col in COLUMNS:
            value = getattr(self, col)
            if value is not None and not isinstance(value, np.ndarray):
                setattr(self, col, np.asarray(value))

    def __repr__(self) -> str:  # the generated one would print every array in full
        n = None if self.t_s is None else len(self.t_s)
        return (f"Recording(name={self.name!r}, path={self.path!r}, n={n}, "
                f"columns={list(self.columns())}, params_path={self.params_path!r})")

    # ---- accessors --------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of samples."""
        return int(len(self.t_s))

    @property
    def duration_s(self) -> float:
        """``t_s[-1] - t_s[0]``, s."""
        return float(self.t_s[-1] - self.t_s[0])

    def params(self) -> ClutchParams:
        """The vehicle's parameters: ``load_params(params_path)`` (cached), or the defaults."""
        if self._params_cache is not None and self._params_cache[0] == self.params_path:
            return self._params_cache[1]
        if self.params_path is None:
            p = ClutchParams()
        else:
            try:
                p = load_params(self.params_path)
            except ParameterError as exc:
                raise RecordingError(
                    f"{self._sidecar_label()}: params file {self.params_path} "
                    f"is invalid: {exc}") from exc
            except UnicodeDecodeError as exc:
                raise RecordingError(f"{self._sidecar_label()}: params file {self.params_path} "
                                     f"is {_utf8_problem(exc)}") from None
            except OSError as exc:
                raise RecordingError(f"{self._sidecar_label()}: params file {self.params_path} "
                                     f"cannot be read: {exc.strerror}") from None
        self._params_cache = (self.params_path, p)
        return p

    def initial(self, key: str, default: float | None = None) -> float | None:
        """``sidecar["initial"][key]`` as a float, or ``default`` when the run does not say."""
        return self._table("initial", INITIAL_KEYS, key, default)

    def known(self, key: str, default: float | None = None) -> float | None:
        """``sidecar["known"][key]`` as a float, or ``default`` when the run does not say."""
        return self._table("known", KNOWN_KEYS, key, default)

    def tolerance(self, key: str, default: float | None = None) -> float | None:
        """``sidecar["tolerance"][key]`` (half-width of the ~95 % interval of a known value,
        in that value's unit) as a float, or ``default`` when the run does not say."""
        return self._table("tolerance", TOLERANCE_KEYS, key, default)

    def _table(self, table: str, allowed: tuple[str, ...], key: str, default):
        # a misspelt key would otherwise always return the default without a word
        if key not in allowed:
            raise KeyError(f"unknown [{table}] key {key!r}; allowed: {', '.join(allowed)}")
        value = self.sidecar.get(table, {}).get(key)
        return default if value is None else float(value)

    def columns(self) -> dict[str, np.ndarray]:
        """The present columns, in :data:`COLUMNS` order."""
        return {c: getattr(self, c) for c in COLUMNS if getattr(self, c) is not None}

    # ---- validation ---------------------------------------------------------------------
    def _label(self) -> str:
        return str(self.path) if self.path is not None else f"<in-memory recording {self.name}>"

    def _sidecar_label(self) -> str:
        return str(_sidecar_path(self.path)) if self.path is not None else self._label()

    def _where(self, i: int) -> str:
        """Position of the 0-based sample ``i``: 1-based data row, plus the CSV line."""
        if self.path is not None and SUFFIXES.get(self.path.suffix.lower()) == "csv":
            return f"row {i + 1} (line {i + 2})"
        return f"row {i + 1}"

    def error(self, column: str | None, message: str, row: int | None = None) -> RecordingError:
        """A :class:`RecordingError` naming this file, ``column`` and the 0-based sample
        ``row`` (for checks made by tools that read the recording, e.g. the diagnosis)."""
        return self._fail(column, message, row)

    def _fail(self, col: str | None, msg: str, i: int | None = None) -> RecordingError:
        """An error naming the file, then the column and row where there is one."""
        where = [f"column {col}"] if col is not None else []
        if i is not None:
            where.append(self._where(i))
        prefix = ": ".join([self._label(), ", ".join(where)] if where else [self._label()])
        return RecordingError(f"{prefix}: {msg}")

    def validate(self) -> None:
        """Check the arrays and the sidecar; raise :class:`RecordingError` on the first problem."""
        _check_sidecar(self.sidecar, self._sidecar_label())

        missing = [c for c in REQUIRED if getattr(self, c) is None]
        if missing:
            raise self._fail(None, f"missing required column(s) {', '.join(missing)}; "
                                   f"present: {', '.join(self.columns())}")
        if all(getattr(self, c) is None for c in POSITION_COLUMNS):
            raise self._fail(None, "needs x_to_mm (measured position) or x_to_ref_mm "
                                   f"(command), found neither; present: "
                                   f"{', '.join(self.columns())}")

        cols = self.columns()
        n = len(self.t_s) if self.t_s.ndim == 1 else -1
        for col, a in cols.items():
            if a.ndim != 1:
                raise self._fail(col, f"must be a 1-D array, got shape {a.shape}")
            if a.dtype.kind not in "iuf":  # bool, complex, object, str, datetime: not numbers
                raise self._fail(col, f"must hold real numbers, got dtype {a.dtype}")
            if len(a) != n:
                raise self._fail(col, f"has {len(a)} values but t_s has {n}")
        if n < 2:
            raise self._fail("t_s", f"needs at least 2 rows, got {n}")

        for col, a in cols.items():
            bad = ~np.isfinite(a) if a.dtype.kind == "f" else np.zeros(n, dtype=bool)
            if bad.any():
                i = int(np.argmax(bad))
                raise self._fail(col, f"{a[i].item()!r}: {int(bad.sum())} value(s) are NaN, empty "
                                      "or inf (first one at this row)", i)

        t = self.t_s.astype(np.float64)
        dt = np.diff(t)
        if (dt <= 0).any():
            i = int(np.argmax(dt <= 0)) + 1
            raise self._fail("t_s", f"not strictly increasing: t_s = {t[i].item()!r} after "
                                    f"{t[i - 1].item()!r} at the previous row", i)
        med = float(np.median(dt))
        if med > MAX_MEDIAN_DT_S:
            raise self._fail("t_s", f"median sample step {med:g} s is too coarse for driveline "
                                    f"dynamics (at most {MAX_MEDIAN_DT_S:g} s; t_s in ms?)")

        g = self.gear
        frac = (g != np.floor(g)) if g.dtype.kind == "f" else np.zeros(n, dtype=bool)
        bad = frac | (g < 0) | (g > MAX_GEAR)
        if bad.any():
            i = int(np.argmax(bad))
            raise self._fail("gear", f"{g[i].item()!r} is not a gear: expected an integer "
                                     f"0..{MAX_GEAR} (0 = neutral); {int(bad.sum())} bad row(s)",
                             i)

        self._check_units(cols)

        # all checks passed: the casts are lossless now (gear is integer-valued)
        for col in _FLOAT_COLUMNS:
            if getattr(self, col) is not None:
                setattr(self, col, getattr(self, col).astype(np.float64, copy=False))
        self.gear = self.gear.astype(np.int64, copy=False)

    def _check_units(self, cols: dict[str, np.ndarray]) -> None:
        """Unit-slip heuristics; the bounds and their reasoning are at the top of the module."""

        def at_max(col: str, a: np.ndarray, limit: float, msg: str) -> None:
            i = int(np.argmax(np.abs(a)))
            if abs(a[i]) > limit:
                raise self._fail(col, msg.format(v=a[i].item()), i)

        for col in ("omega_e_rad_s", "omega_c_rad_s"):
            at_max(col, cols[col], MAX_SPEED_RAD_S, "looks like rpm (max |value| {v!r}); "
                   "expected rad/s (convert with * pi / 30)")
        for col in ("T_e_Nm", "T_fc_ref_Nm", "T_e_req_Nm"):
            if col in cols:
                at_max(col, cols[col], MAX_TORQUE_NM, "{v!r} is implausible for a car; "
                       "unit? expected N m")
        for col in POSITION_COLUMNS:
            if col not in cols:
                continue
            a = cols[col]
            i = int(np.argmax(a))
            if a[i] > MAX_POSITION_MM:
                raise self._fail(col, f"{a[i].item()!r} looks like um or percent; expected mm "
                                      "(~8 mm = closed)", i)
            i = int(np.argmin(a))
            if a[i] < MIN_POSITION_MM:
                raise self._fail(col, f"{a[i].item()!r} is below {MIN_POSITION_MM:g} mm; expected "
                                      "0 = open, ~8 = closed", i)
            if np.abs(a).max() < MIN_POSITION_SPAN_MM and a.min() != a.max():
                i = int(np.argmax(np.abs(a)))
                raise self._fail(col, f"looks like metres (max |value| {a[i].item()!r}); "
                                      "expected mm (convert with * 1000)", i)
        for col in _TEMPERATURES:
            if col in cols:
                a = cols[col]
                for i in (int(np.argmax(a)), int(np.argmin(a))):
                    msg = _temperature_problem(col, float(a[i]))
                    if msg:
                        raise self._fail(col, msg, i)


def _temperature_problem(col: str, v: float) -> str | None:
    if v > MAX_TEMPERATURE_C:
        return f"{v!r} looks like Kelvin or Fahrenheit; expected C"
    lo, hi = AMBIENT_RANGE_C
    if col == "theta_a_C" and not lo <= v <= hi:
        return (f"{v!r} is outside {lo:g}..{hi:g} C for ambient air: looks like "
                "Kelvin/Fahrenheit; expected C")
    if v < MIN_TEMPERATURE_C:
        return f"{v!r} is below {MIN_TEMPERATURE_C:g} C; implausible (unit or sensor fault?)"
    return None


# --------------------------------------------------------------------------------------
# Sidecar
# --------------------------------------------------------------------------------------


def _sidecar_path(data_path: Path) -> Path:
    return data_path.with_suffix(".toml")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_sidecar(data: dict, label: str) -> None:
    """Check a parsed sidecar against the schema of the module docstring."""
    if not isinstance(data, dict):
        raise RecordingError(f"{label}: sidecar must be a table, got {type(data).__name__}")
    for key in data:
        if key not in SIDECAR_KEYS:
            raise RecordingError(f"{label}: unknown sidecar key {_name(key)}; "
                                 f"allowed keys: {', '.join(SIDECAR_KEYS)}")
    for key in ("params", "manoeuvre"):
        if key in data and not isinstance(data[key], str):
            raise RecordingError(f"{label}: {key} must be a string, got {_kind(data[key])}")
    for table, allowed in (("initial", INITIAL_KEYS), ("known", KNOWN_KEYS),
                           ("tolerance", TOLERANCE_KEYS)):
        sec = data.get(table, {})
        if not isinstance(sec, dict):
            raise RecordingError(f"{label}: [{table}] must be a table, got {_kind(sec)}")
        for key, v in sec.items():
            if key not in allowed:
                raise RecordingError(f"{label}: unknown key {_name(key)} in [{table}]; "
                                     f"allowed keys: {', '.join(allowed)}")
            if not _is_number(v) or not math.isfinite(v):
                raise RecordingError(f"{label}: {table}.{key} must be a finite number, "
                                     f"got {_kind(v)}")
            msg = None
            if table == "tolerance":
                msg = f"{v!r} must be >= 0" if v < 0 else None
            elif table == "initial":
                msg = _temperature_problem(key, float(v))
            elif key == "mass_kg" and v <= 0:
                msg = f"{v!r} must be > 0 kg"
            elif key == "road_grade_rad" and abs(v) > MAX_GRADE_RAD:
                msg = f"{v!r} beyond +-{MAX_GRADE_RAD} rad: looks like degrees or percent"
            if msg:
                raise RecordingError(f"{label}: {table}.{key}: {msg}")


def _read_sidecar(data_path: Path, params_root: Path | None = None) -> tuple[dict, Path | None]:
    """Parse and check the sidecar of ``data_path``; return it and the resolved params path.

    ``params`` must resolve inside the recording's folder or inside ``params_root``."""
    side = _sidecar_path(data_path)
    folder = data_path.parent.resolve()
    if not side.is_file():
        raise RecordingError(f"{data_path}: sidecar {side} not found; every recording needs "
                             "one (it may be empty; see clutch_gym.recordings)")
    if not _inside(side, [folder]):
        raise RecordingError(f"{side}: a symlink to a file outside {folder}; refused (copy "
                             "the sidecar into the recordings folder)")
    try:
        with open(side, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise RecordingError(f"{side}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{side}: {_utf8_problem(exc)}") from None
    _check_sidecar(data, str(side))
    params_path = None
    if "params" in data:
        roots = [folder] + ([Path(params_root).resolve()] if params_root is not None else [])
        where = " or ".join(str(r) for r in roots)
        given = Path(data["params"])
        if given.is_absolute() or given.drive:
            raise RecordingError(f"{side}: params must be a path relative to the sidecar, "
                                 f"inside {where}; an absolute path is refused")
        candidate = side.parent / given
        if not _inside(candidate, roots):
            raise RecordingError(f"{side}: params resolves outside {where} (through '..' or a "
                                 "symlink); refused: put the parameter file in the recordings "
                                 "folder or name its folder with --params-root / params_root=")
        params_path = candidate.resolve()
        if not params_path.is_file():
            raise RecordingError(f"{side}: params file {_path_text(data['params'])} not found "
                                 f"(looked for {params_path})")
    return data, params_path


def _path_text(p: str) -> str:
    """A sidecar's params path for a message: quoted when printable and short (it then names
    a file inside the recordings folder), else described."""
    if len(p) <= 200 and p.isprintable():
        return repr(p)
    return _kind(p)


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------


def _unknown_column_hint(name: str, values: np.ndarray | None) -> str:
    """'did you mean ...?' for a misnamed column, with a conversion hint where the unit shows."""
    if name.strip() in COLUMNS:
        return f"did you mean {name.strip()}? (stray whitespace in the name)"
    close = difflib.get_close_matches(name, COLUMNS, n=1, cutoff=0.5)
    if not close:
        return f"known columns: {', '.join(COLUMNS)}"
    hint = f"did you mean {close[0]}?"
    low = name.lower()
    big = values is not None and values.size and np.nanmax(np.abs(values)) > MAX_SPEED_RAD_S
    if "rpm" in low:
        hint += (" (values look like rpm" if big else " (rpm?") + ": convert with * pi / 30)"
    elif close[0].endswith("_mm") and low.endswith("_m"):
        hint += " (metres? convert with * 1000)"
    elif close[0].endswith("_C") and name.endswith("_K"):
        hint += " (Kelvin? convert with - 273.15)"
    elif close[0].endswith("_C") and name.endswith("_F"):
        hint += " (Fahrenheit? convert with (F - 32) * 5 / 9)"
    return hint


def _duplicates(names: list[str]) -> list[str]:
    return sorted(c for c, k in Counter(names).items() if k > 1)


def _check_names(names: list[str], label: str, values: dict[str, np.ndarray | None]) -> None:
    dups = _duplicates(names)
    if dups:
        raise RecordingError(f"{label}: duplicate column name(s) [{', '.join(map(_name, dups))}]")
    unknown = [c for c in names if c not in COLUMNS]
    if unknown:
        raise RecordingError(f"{label}: " + "; ".join(
            f"unknown column {_name(c)}: {_unknown_column_hint(c, values.get(c))}"
            for c in unknown))
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise RecordingError(f"{label}: missing required column(s) {', '.join(missing)}; "
                             f"present: {', '.join(names)}")


def _cells_to_float(cells: np.ndarray, col: str, where) -> np.ndarray:
    """Object cells (str, number, None) to float64; empty/null become NaN (reported later)."""
    # fast path: float() on every cell (str or number) is exact, None becomes NaN; booleans
    # would become 0/1, so they take the slow path and are reported
    if not any(isinstance(c, (bool, np.bool_)) for c in cells):
        try:
            return np.asarray(cells, dtype=np.float64)
        except (TypeError, ValueError):
            pass
    out = np.empty(len(cells), dtype=np.float64)
    for i, c in enumerate(cells):
        if c is None or (isinstance(c, float) and math.isnan(c)):
            out[i] = np.nan
        elif isinstance(c, str):
            s = c.strip()
            try:
                out[i] = float(s) if s else np.nan
            except ValueError:
                raise RecordingError(f"{where(col, i)}: not a number ({_kind(c)})") from None
        elif _is_number(c) or isinstance(c, (np.integer, np.floating)):
            out[i] = float(c)
        else:
            raise RecordingError(f"{where(col, i)}: not a number ({_kind(c)})")
    return out


def _frame_to_arrays(df, label: str, where) -> dict[str, np.ndarray]:
    import pandas as pd

    out: dict[str, np.ndarray] = {}
    for col in df.columns:
        s = df[col]
        if pd.api.types.is_bool_dtype(s.dtype):
            raise RecordingError(f"{where(col, 0)}: booleans, expected numbers")
        if pd.api.types.is_numeric_dtype(s.dtype) and not pd.api.types.is_complex_dtype(s.dtype):
            a = s.to_numpy(dtype=np.float64, na_value=np.nan)
        else:
            a = _cells_to_float(s.to_numpy(dtype=object), col, where)
        out[col] = a
    return out


#: CSV rows parsed per chunk: text cells cost ~60 bytes each, so a 10^6-row log read at once
#: as text took ~1 GB; in chunks only the float columns grow with the file
CSV_CHUNK_ROWS = 100_000


def _read_csv(path: Path, progress=None) -> tuple[list[str], dict[str, np.ndarray]]:
    """Parse a CSV recording chunk by chunk; ``progress(rows)`` is called after each chunk."""
    import pandas as pd

    label = str(path)

    with open(path, "rb") as fh:
        head = fh.readline()
    try:
        header = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{label}: {_utf8_problem(exc)}") from None
    # European exports: ';' separator, decimal comma; the comma split would give nonsense
    if ";" in header and "," not in header:
        raise RecordingError(f"{label}: the header seems to use ';' as separator; expected "
                             "',' (and '.' as decimal point)")
    names: list[str] | None = None
    parts: dict[int, list[np.ndarray]] = {}
    empty_parts: list[np.ndarray] = []
    offset = 0      # data rows before the current chunk
    try:
        # header=None: pandas would rename duplicate names ("a.1"); we read the header row
        # ourselves. All cells as text, so a bad cell is reported, not coerced. Blank lines are
        # kept so row i is line i + 2.
        reader = pd.read_csv(path, header=None, dtype=str, keep_default_na=False,
                             skip_blank_lines=False, engine="c", chunksize=CSV_CHUNK_ROWS)
        for chunk in reader:
            if names is None:
                names = [str(v) for v in chunk.iloc[0].tolist()]
                chunk = chunk.iloc[1:]
                values: dict[str, np.ndarray | None] = {}
                if not _duplicates(names):  # else _check_names reports them
                    for j, c in enumerate(names):
                        if c not in COLUMNS:  # numbers for the rpm hint, if they parse
                            try:
                                values[c] = np.asarray(chunk.iloc[:, j].to_numpy(dtype=object),
                                                       dtype=np.float64)
                            except (TypeError, ValueError):
                                values[c] = None
                _check_names(names, label, values)
            base = offset

            def where(col: str, i: int, base=base) -> str:
                return f"{label}: column {col}, row {base + i + 1} (line {base + i + 2})"

            cells = chunk.to_numpy(dtype=object)
            empty_parts.append((cells == "").all(axis=1) if cells.shape[1]
                               else np.ones(len(cells), bool))
            for j, c in enumerate(names):
                parts.setdefault(j, []).append(_cells_to_float(cells[:, j], c, where))
            offset += len(chunk)
            if progress is not None:
                progress(len(chunk))
    except pd.errors.EmptyDataError:
        raise RecordingError(f"{label}: empty file, expected a header row") from None
    except pd.errors.ParserError as exc:
        raise RecordingError(f"{label}: cannot parse CSV: {exc}") from None
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{label}: {_utf8_problem(exc)}") from None
    if names is None:
        raise RecordingError(f"{label}: empty file, expected a header row")
    # trailing blank lines (an editor's final newlines) carry nothing: drop only those
    empty = np.concatenate(empty_parts) if empty_parts else np.zeros(0, bool)
    keep = len(empty)
    while keep and empty[keep - 1]:
        keep -= 1
    arrays = {c: (np.concatenate(parts[j]) if parts.get(j) else np.zeros(0))[:keep]
              for j, c in enumerate(names)}
    return names, arrays


def _read_parquet(path: Path) -> tuple[list[str], dict[str, np.ndarray]]:
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    label = str(path)

    def where(col: str, i: int) -> str:
        return f"{label}: column {col}, row {i + 1}"

    try:
        schema_names = pq.read_schema(path).names
        # pandas cannot read a file with duplicate names at all: check them first
        dups = _duplicates(schema_names)
        if dups:
            raise RecordingError(f"{label}: duplicate column name(s) "
                                 f"[{', '.join(map(_name, dups))}]")
        df = pd.read_parquet(path, engine="pyarrow")
    except (pa.ArrowException, OSError) as exc:
        raise RecordingError(f"{label}: cannot read Parquet: {exc}") from None
    # a named index (df.set_index("t_s").to_parquet()) is data; an unnamed one is row labels
    if any(n is not None for n in df.index.names):
        df = df.reset_index()
    df = df.reset_index(drop=True)
    names = [str(c) for c in df.columns]
    values: dict[str, np.ndarray | None] = {}
    for c in names:
        if c not in COLUMNS and pd.api.types.is_numeric_dtype(df[c].dtype):
            values[c] = df[c].to_numpy(dtype=np.float64, na_value=np.nan)
    _check_names(names, label, values)
    return names, _frame_to_arrays(df, label, where)


def read_recording(path: str | os.PathLike, params_root: str | os.PathLike | None = None,
                   progress=None) -> Recording:
    """Read a ``.csv`` or ``.parquet`` recording and its ``.toml`` sidecar, and validate both.

    The sidecar's ``params`` must lie inside the recording's folder or inside ``params_root``;
    a data file or sidecar that is a symlink out of its folder is refused (module docstring).
    ``progress(rows)``, if given, is called as CSV chunks are parsed.
    """
    path = Path(path)
    fmt = SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise RecordingError(f"{path}: not a recording: expected suffix "
                             f"{' or '.join(SUFFIXES)}")
    if not path.is_file():
        raise RecordingError(f"{path}: recording not found")
    if not _inside(path, [path.parent.resolve()]):
        raise RecordingError(f"{path}: a symlink to a file outside {path.parent.resolve()}; "
                             "refused (copy the recording into the folder)")
    sidecar, params_path = _read_sidecar(path, None if params_root is None else Path(params_root))
    _, arrays = _read_csv(path, progress) if fmt == "csv" else _read_parquet(path)
    for col in OPTIONAL:
        # all-or-nothing: an optional column with no value at all is an absent column
        if col in arrays and len(arrays[col]) and np.isnan(arrays[col]).all():
            del arrays[col]
    rec = Recording(name=path.stem, path=path, sidecar=sidecar, params_path=params_path,
                    **{c: arrays.get(c) for c in COLUMNS})
    rec.validate()
    rec.params()  # a bad parameter file fails here, naming the sidecar, not later in a fit
    return rec


def list_folder(folder: str | os.PathLike) -> tuple[list[Path], list[Path]]:
    """The recording files directly in ``folder`` (sorted) and its other files, unread.

    Raises :class:`RecordingError` for a missing folder, one without recordings, two
    recordings sharing a stem, or a recording or sidecar that is a symlink out of the folder.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise RecordingError(f"{folder}: folder not found")
    files = sorted(p for p in folder.iterdir() if p.is_file())
    data = [p for p in files if p.suffix.lower() in SUFFIXES]
    if not data:
        raise RecordingError(f"{folder}: holds no recording (*.csv or *.parquet)")
    by_stem: dict[str, Path] = {}
    for p in data:
        if p.stem in by_stem:  # run.csv and run.parquet would share run.toml
            raise RecordingError(f"{folder}: two recordings named {p.stem!r}: "
                                 f"{by_stem[p.stem].name} and {p.name}")
        by_stem[p.stem] = p
    real = folder.resolve()
    for p in data:
        for q in (p, _sidecar_path(p)):
            if q.exists() and not _inside(q, [real]):
                raise RecordingError(f"{q}: a symlink to a file outside {real}; refused (a "
                                     "recordings folder is read only inside itself)")
    sidecars = {_sidecar_path(p) for p in data}
    others = [p for p in files if p not in by_stem.values() and p not in sidecars]
    return sorted(by_stem.values(), key=lambda p: p.stem), others


def read_folder(folder: str | os.PathLike, params_root: str | os.PathLike | None = None
                ) -> tuple[list[Recording], list[Path]]:
    """Every recording directly in ``folder`` (sorted by name), and the folder's other files.

    Other files are those that are neither a recording nor a recording's sidecar (an answer
    key, a parameter file named by ``params``, notes); they are listed, not read. Subfolders
    are not searched. ``params_root``: a second folder the sidecars' ``params`` may point
    into (besides ``folder`` itself).
    """
    data, others = list_folder(folder)
    return [read_recording(p, params_root) for p in data], others


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def _atomic_targets(targets: Iterable[Path]) -> list[tuple[Path, Path]]:
    return [(p, p.with_name(f".{p.name}.{os.getpid()}.tmp")) for p in targets]


def write_recording(rec: Recording, path: str | os.PathLike, fmt: str | None = None) -> None:
    """Validate ``rec`` and write it to ``path`` (CSV or Parquet) with its sidecar.

    The format comes from the suffix; ``fmt`` ("csv" or "parquet") must agree with it, or adds
    it to a path without one. Both files are written to temporary files first and then moved
    into place (sidecar first, so a reader never sees data without its sidecar). CSV floats
    are written with ``repr`` and read back bit for bit. ``params`` is written relative to the
    sidecar when possible.
    """
    import pandas as pd
    import tomli_w

    path = Path(path)
    if fmt is not None:
        if fmt not in SUFFIXES.values():
            raise RecordingError(f"{path}: fmt must be 'csv' or 'parquet', got {fmt!r}")
        if path.suffix == "":
            path = path.with_name(f"{path.name}.{fmt}")
        elif SUFFIXES.get(path.suffix.lower()) != fmt:
            raise RecordingError(f"{path}: suffix {path.suffix!r} does not match fmt {fmt!r}")
    fmt = SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise RecordingError(f"{path}: expected suffix {' or '.join(SUFFIXES)}")
    rec.validate()

    side = _sidecar_path(path)
    sidecar = dict(rec.sidecar)
    if rec.params_path is not None:
        target = Path(rec.params_path).resolve()
        try:
            sidecar["params"] = Path(os.path.relpath(target, side.parent.resolve())).as_posix()
        except ValueError:  # another drive (Windows): no relative path exists
            sidecar["params"] = target.as_posix()
    elif "params" in sidecar:
        # relative to which sidecar? the path it resolved to is params_path
        raise RecordingError(f"{rec._label()}: sidecar names params {sidecar['params']!r} but "
                             "params_path is None; set params_path")
    # scalars before tables, in schema order, so files diff cleanly
    sidecar = {k: sidecar[k] for k in SIDECAR_KEYS if k in sidecar}
    side_text = "# clutch-gym recording sidecar; see clutch_gym.recordings\n"
    side_text += tomli_w.dumps(sidecar)

    cols = rec.columns()
    (data_dst, data_tmp), (side_dst, side_tmp) = _atomic_targets([path, side])
    try:
        if fmt == "csv":
            # repr is the shortest string that reads back to the same double
            text = {c: (list(map(repr, a.tolist())) if c != "gear" else list(map(str, a.tolist())))
                    for c, a in cols.items()}
            pd.DataFrame(text, dtype=object).to_csv(data_tmp, index=False, lineterminator="\n")
        else:
            pd.DataFrame(cols).to_parquet(data_tmp, engine="pyarrow", index=False)
        side_tmp.write_text(side_text)
        os.replace(side_tmp, side_dst)
        os.replace(data_tmp, data_dst)
    finally:
        for tmp in (data_tmp, side_tmp):
            tmp.unlink(missing_ok=True)

"""Robustness matrix (issue 13): every controller, on both plant fidelities, one factor at a
time around the nominal car, times the temperature grid and seeds.

    clutch-gym benchmark --matrix [--matrix-levels quick|full] --out DIR [--controllers ...]
                         [--fidelity both] [--seeds N] [--theta-cm ...] [--resume] [--no-plots]

Factors (``FACTORS``; each level is a plant the env gets, everything else nominal):

* ``mass_kg``: vehicle mass, nominal +- 20 % (``vehicle.mass_kg``);
* ``grade_pct``: uphill road grade 0-8 % (``vehicle.road_grade_rad`` = atan(grade / 100));
* ``friction_scale``: facing friction spread +- 15 % (``friction.scale``);
* ``noise_rad_s``: Gaussian speed-sensor noise 0-1 rad/s (the env's ``sensor_noise``);
* ``dead_time_ms``: actuator dead time 0-40 ms (``actuator.dead_time_s``; vehicle fidelity
  only: the paper plant's actuator is an ideal lag);
* ``torque_lag_ms``: engine torque-rise lag (``engine.torque_lag_rise_s``; vehicle fidelity
  only).

The model-based controllers are built for the *nominal* car (``ClutchParams()``) and meet
the variant: what a controller tuned for one vehicle does on a heavier, steeper, grippier or
slower one. (The plain benchmark's ``run_one`` builds them for each seed's vehicle.) The
seed only seeds the episode (its sensor noise); the nominal rows (factor ``nominal``, no
level) are run once per controller x fidelity x temperature x seed and are the reference
column of every heat map.

Writes ``DIR/robustness.csv`` (``ROBUSTNESS_COLUMNS``: the benchmark's columns plus
``factor`` and ``level``; one row per controller x fidelity x factor x level x temperature x
seed), atomically after every row, resumable (``--resume``), under the benchmark's lock;
``DIR/benchmark.md`` gets a "Robustness matrix" section (a heat-map table per metric and the
worst case per controller) after the benchmark's summary if ``DIR/benchmark.csv`` exists;
``DIR/robustness_<metric>.png`` heat maps unless ``--no-plots``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clutch_gym.eval import benchmark as B
from clutch_gym.files import atomic_savefig, atomic_write_text

ROBUSTNESS_CSV = "robustness.csv"
ROBUSTNESS_COLUMNS = (*B.CSV_COLUMNS, "factor", "level")
ROBUSTNESS_KEY_COLUMNS = (*B.KEY_COLUMNS, "factor", "level")
NOMINAL = "nominal"


class MatrixError(ValueError):
    """A factor or level the matrix cannot run; the message names it."""


@dataclass(frozen=True)
class Factor:
    name: str
    what: str
    vehicle_only: bool = False

    def nominal(self) -> float:
        from clutch_gym.params import ClutchParams

        p = ClutchParams()
        return {"mass_kg": p.vehicle.mass_kg,
                "grade_pct": 100.0 * math.tan(p.vehicle.road_grade_rad),
                "friction_scale": p.friction.scale, "noise_rad_s": 0.0,
                "dead_time_ms": 1000.0 * p.actuator.dead_time_s,
                "torque_lag_ms": 1000.0 * p.engine.torque_lag_rise_s}[self.name]

    def plant(self, level: float):
        """(ClutchParams, sensor noise rad/s) of the nominal car with this factor at
        ``level``; raises :class:`MatrixError` naming the factor and the params' bound."""
        from clutch_gym.params import ClutchParams, ParameterError

        if not (isinstance(level, (int, float)) and math.isfinite(level)):
            raise MatrixError(f"factor {self.name}: level must be a finite number, got "
                              f"{level!r}")
        changes = {"mass_kg": {"vehicle": {"mass_kg": level}},
                   "grade_pct": {"vehicle": {"road_grade_rad": math.atan(level / 100.0)}},
                   "friction_scale": {"friction": {"scale": level}},
                   "noise_rad_s": {},
                   "dead_time_ms": {"actuator": {"dead_time_s": level / 1000.0}},
                   "torque_lag_ms": {"engine": {"torque_lag_rise_s": level / 1000.0}},
                   }[self.name]
        if self.name == "noise_rad_s" and level < 0:
            raise MatrixError(f"factor noise_rad_s={level}: sensor noise must be >= 0 rad/s")
        try:
            params = ClutchParams().replace(**changes)
        except ParameterError as exc:
            raise MatrixError(f"factor {self.name}={level:g}: {exc}") from None
        return params, (float(level) if self.name == "noise_rad_s" else 0.0)


FACTORS = {f.name: f for f in (
    Factor("mass_kg", "vehicle mass [kg]"),
    Factor("grade_pct", "road grade [%], uphill"),
    Factor("friction_scale", "friction scale [-]"),
    Factor("noise_rad_s", "speed-sensor noise std [rad/s]"),
    Factor("dead_time_ms", "actuator dead time [ms]", vehicle_only=True),
    Factor("torque_lag_ms", "engine torque-rise lag [ms]", vehicle_only=True),
)}

#: --matrix-levels: factor -> its off-nominal levels, and the facing temperatures
MATRIX_LEVELS = {
    "quick": {"factors": {"mass_kg": (1040.0, 1560.0), "dead_time_ms": (0.0, 40.0)},
              "theta_cm": (80.0, 350.0)},
    "full": {"factors": {"mass_kg": (1040.0, 1170.0, 1430.0, 1560.0),
                         "grade_pct": (2.0, 4.0, 6.0, 8.0),
                         "friction_scale": (0.85, 0.925, 1.075, 1.15),
                         "noise_rad_s": (0.25, 0.5, 0.75, 1.0),
                         "dead_time_ms": (0.0, 20.0, 30.0, 40.0),
                         "torque_lag_ms": (50.0, 150.0, 200.0, 300.0)},
             "theta_cm": B.THETA_CM_GRID},
}

#: heat-map metrics: (title, how a cell aggregates, worse is "min" or "max")
HEAT_METRICS = {
    "engaged": ("engaged fraction", "min"),
    "stalled": ("stalled fraction", "max"),
    "launch_time_s": ("launch time [s], engaged runs", "max"),
    "jerk_rms_m_s3": ("jerk RMS [m/s^3]", "max"),
    "shuffle_m_s2": ("shuffle [m/s^2]", "max"),
}


def check_levels(levels: dict) -> dict:
    """``{factor: (level, ...)}`` with every plant built once; :class:`MatrixError` names
    the first unknown factor or out-of-bounds level."""
    out = {}
    for name, values in levels.items():
        if name not in FACTORS:
            raise MatrixError(f"unknown factor {name!r}; known: {', '.join(FACTORS)}")
        values = tuple(values)
        if not values:
            raise MatrixError(f"factor {name}: no levels")
        for v in values:
            FACTORS[name].plant(v)
        out[name] = tuple(float(v) for v in values)
    return out


def _level_key(level) -> float:
    return -math.inf if level is None else float(level)


def key(row: dict) -> tuple:
    return (*B._key(row), str(row["factor"]), _level_key(row["level"]))


def run_variant(spec, theta_cm: float, seed: int, fidelity: str, factor: str, level,
                manoeuvre: str = "launch_upshift", trust_pickle: bool = False,
                model_options: dict | None = None) -> dict:
    """One matrix row: the plant with ``factor`` at ``level`` (``nominal``: None), the
    controller built for the nominal car."""
    from clutch_gym.params import ClutchParams

    if factor == NOMINAL:
        params, noise = ClutchParams(), 0.0
    else:
        params, noise = FACTORS[factor].plant(level)
    row = B.run_row(spec, theta_cm, seed, params, ClutchParams(), noise, False, fidelity,
                    trust_pickle, manoeuvre, model_options)
    return {**row, "factor": factor, "level": level}


def matrix_jobs(specs, seeds, theta_cm, fidelities, levels, manoeuvre, trust_pickle,
                model_options) -> list[tuple]:
    variants = [(NOMINAL, None)] + [(f, v) for f, vs in levels.items() for v in vs]
    return [(spec, float(t), int(s), fid, f, v, manoeuvre, trust_pickle, model_options)
            for fid in fidelities for spec in specs for f, v in variants
            if not (fid == "paper" and f != NOMINAL and FACTORS[f].vehicle_only)
            for t in theta_cm for s in seeds]


def read_matrix(path: Path) -> list[dict]:
    return B.read_csv(path, ROBUSTNESS_COLUMNS, (*B.TEXT_COLUMNS, "factor"))


def robustness(out, specs, seeds=(0,), levels="full", theta_cm=None, fidelities=B.FIDELITIES,
               workers=2, backend="process", resume=False, progress=True, plots=True,
               manoeuvre="launch_upshift", trust_pickle=False, observe_temperature=None,
               action_mode=None) -> list[dict]:
    """Run the matrix into ``out`` (see the module doc). ``levels``: a preset of
    ``MATRIX_LEVELS`` or ``{factor: levels}``; ``theta_cm``: None for the preset's (the full
    grid for a dict)."""
    if isinstance(levels, str):
        if levels not in MATRIX_LEVELS:
            raise MatrixError(f"--matrix-levels must be one of {', '.join(MATRIX_LEVELS)}, "
                              f"got {levels!r}")
        preset = MATRIX_LEVELS[levels]
        levels, default_theta = preset["factors"], preset["theta_cm"]
    else:
        default_theta = B.THETA_CM_GRID
    levels = check_levels(levels)
    theta_cm = tuple(float(t) for t in (default_theta if theta_cm is None else theta_cm))
    for f in fidelities:
        if f not in B.FIDELITIES:
            raise ValueError(f"fidelity must be one of {B.FIDELITIES}, got {f!r}")
    model_options = {"observe_temperature": observe_temperature, "action_mode": action_mode}
    specs = B.validate_specs(specs, trust_pickle, manoeuvre, **model_options)
    out = Path(out)
    with B.output_lock(out):
        backend = B.pool_backend(specs, backend, workers)
        csv_path = out / ROBUSTNESS_CSV
        rows = (B.drop_duplicates(read_matrix(csv_path), str(csv_path), key,
                                  ROBUSTNESS_KEY_COLUMNS)
                if resume and csv_path.exists() else [])
        done = {key(r) for r in rows}
        jobs = [job for job in matrix_jobs(specs, seeds, theta_cm, tuple(fidelities), levels,
                                           manoeuvre, trust_pickle, model_options)
                if (B.controller_name(job[0]), job[3], manoeuvre, job[1],
                    B.paired_theta_cs(job[1]), job[2], job[4], _level_key(job[5]))
                not in done]

        def write(done_rows):
            B.write_csv(csv_path, done_rows, ROBUSTNESS_COLUMNS, key)

        B.execute(run_variant, jobs, rows, write, backend, workers, progress, "robustness")
        write(rows)
        rows = read_matrix(csv_path)
        write_markdown(out)
        if plots:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                plot_heatmaps(rows, out)
    return rows


def write_markdown(out: Path) -> None:
    """``benchmark.md``: the benchmark's summary (if ``benchmark.csv`` is there) and the
    robustness section (if ``robustness.csv`` is)."""
    out = Path(out)
    parts = []
    if (out / "benchmark.csv").exists():
        parts.append(B.summary_markdown(B.read_csv(out / "benchmark.csv")))
    if (out / ROBUSTNESS_CSV).exists():
        parts.append(matrix_markdown(read_matrix(out / ROBUSTNESS_CSV)))
    atomic_write_text(out / "benchmark.md", "\n".join(parts))


# ---- aggregation ---------------------------------------------------------------------


def _engaged(row: dict) -> bool:
    m = row.get("manoeuvre") or "launch_upshift"
    if m == "launch":
        return bool(row["launch_engaged"])
    if m == "upshift":
        return bool(row["upshift_engaged"])
    return bool(row["launch_engaged"]) and bool(row["upshift_engaged"])


def cell_value(rows: list[dict], metric: str) -> float | None:
    """A metric over rows: a fraction for engaged/stalled, else the mean of the values
    present (times: engaged runs only, as the CSV leaves them empty otherwise)."""
    if not rows:
        return None
    if metric == "engaged":
        return float(np.mean([_engaged(r) for r in rows]))
    if metric == "stalled":
        return float(np.mean([bool(r["stalled"]) for r in rows]))
    v = [r[metric] for r in rows if r[metric] is not None]
    return float(np.mean(v)) if v else None


def _column(row: dict) -> tuple:
    return (row["factor"], row["level"])


def _columns(rows) -> list[tuple]:
    order = [NOMINAL, *FACTORS]
    cols = {_column(r) for r in rows}
    return sorted(cols, key=lambda c: (order.index(c[0]) if c[0] in order else len(order),
                                       c[0], _level_key(c[1])))


def column_label(col: tuple) -> str:
    return NOMINAL if col[0] == NOMINAL else f"{col[0]}={col[1]:g}"


def _row_labels(rows) -> list[tuple]:
    return sorted({(r["controller"], r["fidelity"]) for r in rows})


def heatmap(rows: list[dict], metric: str):
    """(row labels (controller, fidelity), column labels, values array with NaN for cells
    without rows) of one metric over temperatures and seeds."""
    labels, cols = _row_labels(rows), _columns(rows)
    values = np.full((len(labels), len(cols)), np.nan)
    groups: dict = {}
    for r in rows:
        groups.setdefault(((r["controller"], r["fidelity"]), _column(r)), []).append(r)
    for i, lab in enumerate(labels):
        for j, col in enumerate(cols):
            v = cell_value(groups.get((lab, col), []), metric)
            if v is not None:
                values[i, j] = v
    return labels, cols, values


def worst_cases(rows: list[dict]) -> list[dict]:
    """Per controller x fidelity and metric: the (factor, level, temperature) cell (mean
    over seeds) where the metric is worst, with the nominal value at that temperature."""
    groups: dict = {}
    for r in rows:
        groups.setdefault(((r["controller"], r["fidelity"]), _column(r), r["theta_cm"]),
                          []).append(r)
    order = {c: k for k, c in enumerate(_columns(rows))}  # ties: the first (nominal) wins
    ordered = sorted(groups.items(), key=lambda g: (order[g[0][1]], g[0][2]))
    out = []
    for lab in _row_labels(rows):
        for metric, (_, worse) in HEAT_METRICS.items():
            best = None
            for (g_lab, col, t), rs in ordered:
                if g_lab != lab:
                    continue
                v = cell_value(rs, metric)
                if v is None:
                    continue
                if best is None or (v < best[0] if worse == "min" else v > best[0]):
                    best = (v, col, t)
            if best is None:
                continue
            nominal = cell_value(groups.get((lab, (NOMINAL, None), best[2]), []), metric)
            out.append({"controller": lab[0], "fidelity": lab[1], "metric": metric,
                        "value": best[0], "factor": best[1][0], "level": best[1][1],
                        "theta_cm": best[2], "nominal": nominal})
    return out


def _fmt(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3g}"


def matrix_markdown(rows: list[dict]) -> str:
    temps = sorted({r["theta_cm"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    factors = [f for f in FACTORS if any(r["factor"] == f for r in rows)]
    lines = ["# Robustness matrix", "",
             f"{len(rows)} runs: {len({r['controller'] for r in rows})} controllers on the "
             f"{' and '.join(sorted({r['fidelity'] for r in rows}))} plant, one factor at a "
             f"time around the nominal car ({', '.join(factors)}), each at "
             f"{len(temps)} facing temperatures ({', '.join(f'{t:g}' for t in temps)} C, "
             f"paired cushion temperatures) x {len(seeds)} seeds. The model-based "
             "controllers are built for the nominal car and meet the variant. Cells: mean "
             "over temperatures and seeds (times over engaged runs); '-': not run (actuator "
             "dead time and engine lag exist on the vehicle plant only) or no engaged run.",
             ""]
    for metric, (title, worse) in HEAT_METRICS.items():
        labs, cols, values = heatmap(rows, metric)
        lines += [f"## {title} ({'lower' if worse == 'min' else 'higher'} is worse)", "",
                  "| controller | " + " | ".join(column_label(c) for c in cols) + " |",
                  "|---|" + "---|" * len(cols)]
        for (c, fid), vals in zip(labs, values, strict=True):
            lines.append(f"| {c} ({fid}) | " + " | ".join(_fmt(v) for v in vals) + " |")
        lines.append("")
    lines += ["## Worst case per controller", "",
              "| controller | metric | worst | where | theta_cm C | nominal there |",
              "|---|---|---|---|---|---|"]
    for w in worst_cases(rows):
        lines.append(f"| {w['controller']} ({w['fidelity']}) | {w['metric']} | "
                     f"{_fmt(w['value'])} | {column_label((w['factor'], w['level']))} | "
                     f"{w['theta_cm']:g} | {_fmt(w['nominal'])} |")
    return "\n".join(lines) + "\n"


def plot_heatmaps(rows: list[dict], out: Path) -> list[Path]:
    """``out/robustness_<metric>.png``: imshow of each heat map with the values written in."""
    from matplotlib.figure import Figure

    written = []
    for metric, (title, worse) in HEAT_METRICS.items():
        labs, cols, values = heatmap(rows, metric)
        fig = Figure(figsize=(max(6.0, 0.55 * len(cols) + 3), 0.45 * len(labs) + 2.2))
        ax = fig.subplots()
        masked = np.ma.masked_invalid(values)
        im = ax.imshow(masked, aspect="auto", cmap="RdYlGn" if worse == "min" else "RdYlGn_r")
        for i in range(values.shape[0]):
            for j in range(values.shape[1]):
                if not np.isnan(values[i, j]):
                    ax.text(j, i, f"{values[i, j]:.3g}", ha="center", va="center", fontsize=6)
        ax.set_xticks(range(len(cols)), [column_label(c) for c in cols], rotation=60,
                      ha="right", fontsize=7)
        ax.set_yticks(range(len(labs)), [f"{c} ({f})" for c, f in labs], fontsize=7)
        ax.set_title(f"{title}: mean over temperatures and seeds", fontsize=9)
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        path = out / f"robustness_{metric}.png"
        atomic_savefig(fig, path, dpi=100)
        written.append(path)
    return written

"""Benchmark controllers on the launch + upshift over temperatures x seeds.

    clutch-gym benchmark --out DIR [--controllers mpc_paper,mpc_thermal,pi,ppo=PATH]
                         [--seeds 5] [--workers 2] [--backend process|serial|ray] [--resume]
                         [--fidelity paper|vehicle|both] [--manoeuvre launch|upshift|launch_upshift]
                         [--trust-pickle] [--observe-temperature auto|true|false]
                         [--action-mode auto|torque|position]

Controllers: the registry's names, ``NAME=PPO_POLICY_FOLDER``, ``NAME=ALGO:PATH`` (any SB3 /
sb3-contrib model, rl_zoo3's logs layout found, its VecNormalize used; pickles, so only with
``--trust-pickle``), ``NAME=module:factory``, and from Python Controller objects or factories
(:func:`make_controller`, :func:`benchmark`). Every spec is built before the first row.

Every controller (paper MPC, temperature-aware MPC, the PI baseline, PPO policies by path)
runs ``ClutchGym/LaunchUpshift-v0`` at each facing temperature of the grid with its paired
cushion temperature, times seeds; each seed draws the vehicle's mass and road grade and the
sensor noise. Writes, atomically (a crash never leaves a half-written file):

* ``DIR/benchmark.csv``: one row per controller x scenario x seed (columns ``CSV_COLUMNS``);
  ``--resume`` keeps the finished rows and runs only the missing ones;
* ``DIR/benchmark.md``: mean +- std per controller and failure counts, overall and per
  temperature;
* ``DIR/metric_<name>.png``: each metric against temperature, one line per controller;
* ``DIR/trajectories.png``: MPC vs PPO (or the first two controllers) at (80, 80) and
  (350, 250).

``--no-plots`` skips the figures; the CSV and ``benchmark.md`` are always written.

One benchmark at a time per ``DIR``: the run holds an OS lock on ``DIR/.benchmark.lock``
(released by the kernel however the holder ends); a second one exits with code 2 naming the
folder and the holder's pid. ``--resume`` keeps one row per key (``KEY_COLUMNS``) and says
how many duplicates it dropped. Benchmark workers end when the benchmark process ends.

Paired cushion temperatures: the paper's pairs where it gives them, linear interpolation
between them elsewhere (``paired_theta_cs``).
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import multiprocessing
import os
import re
import sys
import threading
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from clutch_gym.files import atomic_savefig, atomic_write_text

THETA_CM_GRID = (80.0, 144.0, 200.0, 250.0, 275.0, 300.0, 325.0, 350.0)
_PAIRS_CM = np.array([80.0, 144.0, 275.0, 350.0])
_PAIRS_CS = np.array([80.0, 110.0, 213.0, 250.0])

CSV_COLUMNS = (
    "controller", "theta_cm", "theta_cs", "seed", "launch_engaged", "launch_time_s",
    "upshift_engaged", "upshift_time_s", "jerk_rms_m_s3", "jerk_peak_m_s3", "lurch_rad_s2",
    "min_omega_e_rad_s", "stalled", "violations", "friction_energy_J", "max_theta_cm_C",
    "compute_us_per_step", "violation_magnitude", "compute_p99_us", "success",
    "mass_kg", "road_grade_rad", "sensor_noise_rad_s", "fidelity", "shuffle_m_s2",
    "vdv_m_s1_75", "manoeuvre",
)
#: Columns a CSV of an earlier version lacks, with the value they had implicitly there
OPTIONAL_COLUMNS = {"fidelity": "paper", "shuffle_m_s2": None, "vdv_m_s1_75": None,
                    "manoeuvre": "launch_upshift"}
FIDELITIES = ("paper", "vehicle")
#: --manoeuvre -> the environment the rows run
MANOEUVRES = {"launch": "ClutchGym/Launch-v0", "upshift": "ClutchGym/Upshift-v0",
              "launch_upshift": "ClutchGym/LaunchUpshift-v0"}
#: Columns read back as text
TEXT_COLUMNS = ("controller", "fidelity", "manoeuvre")
#: Columns that measure time on this machine (excluded when comparing runs for identity).
TIMING_COLUMNS = ("compute_us_per_step", "compute_p99_us")
KEY_COLUMNS = ("controller", "fidelity", "manoeuvre", "theta_cm", "theta_cs", "seed")

#: Per-seed randomisation of the vehicle and the sensors.
MASS_RANGE_KG = (1150.0, 1500.0)
GRADE_RANGE_RAD = (-0.03, 0.03)
NOISE_RANGE_RAD_S = (0.0, 0.5)


def paired_theta_cs(theta_cm: float) -> float:
    """Cushion temperature paired with a facing temperature: the paper's pairs, linearly
    interpolated between them and extrapolated with the end segments' slopes."""
    k = int(np.clip(np.searchsorted(_PAIRS_CM, theta_cm) - 1, 0, len(_PAIRS_CM) - 2))
    slope = (_PAIRS_CS[k + 1] - _PAIRS_CS[k]) / (_PAIRS_CM[k + 1] - _PAIRS_CM[k])
    return float(_PAIRS_CS[k] + slope * (theta_cm - _PAIRS_CM[k]))


def seed_conditions(seed: int) -> dict:
    """Vehicle mass, grade and sensor noise of a seed (the same for every controller)."""
    rng = np.random.default_rng([20261213, seed])
    return {"mass_kg": float(rng.uniform(*MASS_RANGE_KG)),
            "road_grade_rad": float(rng.uniform(*GRADE_RANGE_RAD)),
            "sensor_noise_rad_s": float(rng.uniform(*NOISE_RANGE_RAD_S))}


class SpecError(ValueError):
    """A controller spec that cannot be built; the message names the spec."""


class ObjectSpec:
    """A controller given from Python: an object on the controller protocol (used as is,
    reset at each episode) or a factory ``factory(params) -> controller`` (called per row
    with the row's vehicle). The row's controller name is ``name``."""

    def __init__(self, name: str, obj, factory: bool):
        self.name, self.obj, self.factory = name, obj, factory

    def __repr__(self):
        return f"<controller {self.name}: {'factory ' if self.factory else ''}{self.obj!r}>"


_PROTOCOL = ("reset", "act", "action_mode", "observe_temperature", "compute_times")


def _check_protocol(ctl, what: str):
    missing = [a for a in _PROTOCOL if not hasattr(ctl, a)]
    if missing:
        raise SpecError(f"{what}: not a controller (clutch_gym.baselines.protocol.Controller): "
                        f"no {', '.join(missing)}")
    return ctl


def as_spec(spec):
    """A spec string as is; a Controller object or a factory as an :class:`ObjectSpec`."""
    if isinstance(spec, (str, ObjectSpec)):
        return spec
    if all(hasattr(spec, a) for a in ("reset", "act")):
        name = getattr(spec, "name", None)
        if not isinstance(name, str) or not name:
            raise SpecError(f"controller object {spec!r} has no name (its .name is used as the "
                            "benchmark's controller column)")
        _check_protocol(spec, f"controller object {name}")
        return ObjectSpec(name, spec, factory=False)
    if callable(spec):
        try:
            built = spec(None)
        except Exception as exc:
            raise SpecError(f"controller factory {spec!r}: factory(None) failed: "
                            f"{exc.__class__.__name__}: {exc}") from None
        name = getattr(built, "name", None) or getattr(spec, "__name__", None)
        _check_protocol(built, f"controller factory {name}")
        return ObjectSpec(str(name), spec, factory=True)
    raise SpecError(f"controller spec {spec!r}: expected a string, a Controller or a factory")


def parse_spec(spec: str) -> tuple[str, str, object]:
    """(kind, name, payload) of a spec string: ``("builtin", name, None)``, ``("model", name,
    (algo, path))``, ``("factory", name, (module, attribute))`` or ``("path", name, path)``."""
    from clutch_gym.baselines.registry import CONTROLLERS
    from clutch_gym.training.models import algo_name

    if spec in CONTROLLERS:
        return "builtin", spec, None
    if "=" not in spec:
        raise SpecError(f"unknown controller {spec!r}: use {', '.join(CONTROLLERS)}, "
                        "NAME=PPO_POLICY_FOLDER, NAME=ALGO:PATH or NAME=module:factory")
    name, rest = spec.split("=", 1)
    if not name or not rest:
        raise SpecError(f"{spec!r}: NAME=... needs a name and a value")
    head, sep, tail = rest.partition(":")
    if sep and algo_name(head):
        return "model", name, (algo_name(head), tail)
    if sep and head != "shipped" and not Path(rest).exists() and \
            re.fullmatch(r"[A-Za-z_][\w.]*", head) and re.fullmatch(r"[A-Za-z_][\w.]*", tail):
        return "factory", name, (head, tail)
    return "path", name, rest


def make_controller(spec, params=None, trust_pickle: bool = False,
                    observe_temperature: bool | None = None, action_mode: str | None = None,
                    manoeuvre: str = "launch_upshift"):
    """The controller of one spec:

    * a name of :data:`~clutch_gym.baselines.registry.CONTROLLERS` (``mpc_paper``,
      ``mpc_thermal`` -- an oracle that reads the true temperatures --, ``mpc_offset_free``,
      ``mpc_adaptive``, ``pi``);
    * ``NAME=PATH``: a PPO policy folder (verified against its manifest); anything else at
      PATH as in ``NAME=ALGO:PATH`` with the algorithm read from the zip;
    * ``NAME=ALGO:PATH``: an SB3 / sb3-contrib model (``ppo``, ``a2c``, ``sac``, ``td3``,
      ``tqc``, ``trpo``, ``recurrentppo`` / ``ppo_lstm``) in any layout of
      :func:`clutch_gym.training.models.locate` (a zip, clutch-gym's, rl_zoo3's logs);
      these are pickles, read only with ``trust_pickle`` (``--trust-pickle``);
    * ``NAME=module:factory``: ``factory(params)`` of an importable module, a Controller;
    * from Python, a Controller object or a factory (:func:`as_spec`).

    ``params``: the vehicle the model-based controllers (and factories) are built for.
    ``observe_temperature`` / ``action_mode``: for models whose training metadata does not
    say (None: from the metadata, ``observe_temperature`` else from the observation length).
    ``manoeuvre`` picks the run in an rl_zoo3 log folder.
    """
    from clutch_gym.baselines.registry import CONTROLLERS

    spec = as_spec(spec)
    if isinstance(spec, ObjectSpec):
        if not spec.factory:
            return spec.obj
        return _check_protocol(spec.obj(params), f"controller factory {spec.name}")
    kind, name, payload = parse_spec(spec)
    if kind == "builtin":
        return CONTROLLERS[spec](params)
    if kind == "factory":
        import importlib

        module, attr = payload
        try:
            factory = getattr(importlib.import_module(module), attr)
        except ImportError as exc:
            raise SpecError(f"{spec}: cannot import module {module!r} ({exc}); NAME=ALGO:PATH "
                            "takes an algorithm of clutch_gym.training.models.ALGOS") from None
        except AttributeError:
            raise SpecError(f"{spec}: module {module!r} has no {attr!r}") from None
        if not callable(factory):
            raise SpecError(f"{spec}: {module}:{attr} is not callable")
        ctl = _check_protocol(factory(params), spec)
        with contextlib.suppress(AttributeError):
            ctl.name = name
        return ctl
    from clutch_gym.training import policy_io
    from clutch_gym.training.models import load_model_agent

    options = {"observe_temperature": observe_temperature, "action_mode": action_mode,
               "env_id": MANOEUVRES[manoeuvre], "trust_pickle": trust_pickle, "name": name}
    if kind == "model":
        algo, path = payload
        return load_model_agent(policy_io.resolve(path), algo, **options)
    from clutch_gym.training.agent import PPOAgent

    path = policy_io.resolve(payload)
    if (policy_io.policy_folder(path) / policy_io.MANIFEST).is_file():
        return PPOAgent.load(path, name=name, trust_pickle=trust_pickle)
    return load_model_agent(path, None, **options)


def controller_name(spec) -> str:
    if isinstance(spec, ObjectSpec):
        return spec.name
    if not isinstance(spec, str):
        return as_spec(spec).name
    return spec.split("=", 1)[0]


def validate_specs(specs, trust_pickle: bool = False, manoeuvre: str = "launch_upshift",
                   observe_temperature: bool | None = None,
                   action_mode: str | None = None) -> list:
    """Build every controller once, before the first row runs; the specs (objects and
    factories as :class:`ObjectSpec`). Raises :class:`SpecError` naming the first bad one
    (``PolicyFileError`` messages included) and on two controllers of one name."""
    from clutch_gym.training.policy_io import PolicyFileError

    if manoeuvre not in MANOEUVRES:
        raise SpecError(f"manoeuvre must be one of {', '.join(MANOEUVRES)}, got {manoeuvre!r}")
    out, names = [], {}
    for spec in specs:
        label = spec if isinstance(spec, str) else repr(spec)
        try:
            spec = as_spec(spec)
            make_controller(spec, None, trust_pickle, observe_temperature, action_mode,
                            manoeuvre)
        except SpecError as exc:
            raise SpecError(str(exc) if label in str(exc) else f"{label}: {exc}") from None
        except (PolicyFileError, ValueError, TypeError) as exc:
            raise SpecError(f"{label}: {exc}") from None
        name = controller_name(spec)
        if name in names:
            raise SpecError(f"{label}: controller name {name!r} is also {names[name]!r}; the "
                            "rows would share one key")
        names[name] = label
        out.append(spec)
    return out


def _picklable(specs) -> str | None:
    """None if every spec pickles (for the process pool), else why not."""
    import pickle

    for spec in specs:
        if isinstance(spec, ObjectSpec):
            try:
                pickle.dumps(spec)
            except Exception as exc:
                return f"controller {spec.name} cannot be pickled ({exc.__class__.__name__})"
    return None


def run_one(spec, theta_cm: float, seed: int, trajectory: bool = False,
            fidelity: str = "paper", trust_pickle: bool = False,
            manoeuvre: str = "launch_upshift", model_options: dict | None = None):
    """One benchmark row (and optionally the trajectory) on the plant of ``fidelity``, of
    the ``manoeuvre`` (``MANOEUVRES``); ``model_options``: ``observe_temperature`` /
    ``action_mode`` for models (:func:`make_controller`).

    The model-based controllers keep their paper (rigid 2-state) model at either fidelity:
    what they meet on the vehicle plant is what they were not designed for."""
    from clutch_gym.params import ClutchParams

    cond = seed_conditions(seed)
    params = ClutchParams().replace(vehicle={"mass_kg": cond["mass_kg"],
                                             "road_grade_rad": cond["road_grade_rad"]})
    # model-based controllers know the vehicle they drive
    return run_row(spec, theta_cm, seed, params, params, cond["sensor_noise_rad_s"],
                   trajectory, fidelity, trust_pickle, manoeuvre, model_options)


def run_row(spec, theta_cm: float, seed: int, params, controller_params, sensor_noise: float,
            trajectory: bool = False, fidelity: str = "paper", trust_pickle: bool = False,
            manoeuvre: str = "launch_upshift", model_options: dict | None = None):
    """One row on the plant ``params`` (a ClutchParams) with ``sensor_noise`` [rad/s], the
    controller built for ``controller_params`` (:func:`run_one` gives both the seed's
    vehicle; the robustness matrix gives the controller the nominal one)."""
    import gymnasium as gym

    import clutch_gym  # noqa: F401
    from clutch_gym.baselines.protocol import compute_time_stats_us
    from clutch_gym.eval.rollout import TRAJECTORY_COLUMNS, metrics_with_none, run_episode

    theta_cs = paired_theta_cs(theta_cm)
    cond = {"mass_kg": params.vehicle.mass_kg, "road_grade_rad": params.vehicle.road_grade_rad,
            "sensor_noise_rad_s": sensor_noise}
    extra = {k: v for k, v in (model_options or {}).items() if v is not None}
    if manoeuvre != "launch_upshift":
        extra["manoeuvre"] = manoeuvre
    ctl = make_controller(spec, controller_params, trust_pickle, **extra)
    env = gym.make(MANOEUVRES[manoeuvre], temperatures=(theta_cm, theta_cs),
                   params=params, action_mode=ctl.action_mode,
                   observe_temperature=ctl.observe_temperature,
                   sensor_noise=cond["sensor_noise_rad_s"], fidelity=fidelity)
    traj, info, _ = run_episode(env, ctl, seed=seed, record=trajectory)
    magnitude = info["violation_magnitude"]
    # the rows keep None for "not reached" (an empty CSV cell): the env's metrics give NaN
    m = metrics_with_none(info["metrics"])
    timing = compute_time_stats_us(ctl)
    row = {
        "controller": controller_name(spec), "theta_cm": theta_cm, "theta_cs": theta_cs,
        "seed": seed,
        "launch_engaged": m["engagement_time_s"] is not None,
        "launch_time_s": m["engagement_time_s"],
        "upshift_engaged": m["upshift_time_s"] is not None,
        "upshift_time_s": m["upshift_time_s"],
        "jerk_rms_m_s3": m["jerk_rms_m_s3"], "jerk_peak_m_s3": m["jerk_peak_m_s3"],
        "lurch_rad_s2": m["lurch_rad_s2"], "min_omega_e_rad_s": m["min_omega_e_rad_s"],
        "stalled": m["stalled"], "violations": m["constraint_violation_steps"],
        "friction_energy_J": m["friction_energy_J"], "max_theta_cm_C": m["max_theta_cm_C"],
        "compute_us_per_step": timing["median_us"], "violation_magnitude": magnitude,
        "compute_p99_us": timing["p99_us"], "success": m["success"], **cond,
        "fidelity": fidelity, "shuffle_m_s2": m["shuffle_m_s2"],
        "vdv_m_s1_75": m["vdv_m_s1_75"],
    }
    row["manoeuvre"] = manoeuvre
    if trajectory:
        return row, (TRAJECTORY_COLUMNS, traj)
    return row


#: How often a worker checks that the benchmark process is still its parent, s
PARENT_POLL_S = 0.5


def _exit_with_parent(parent_pid: int) -> None:
    """End this worker when ``parent_pid`` (the benchmark) ends, even by SIGKILL.

    Linux: the kernel sends SIGKILL at the parent's death (``PR_SET_PDEATHSIG``); everywhere,
    a daemon thread also polls ``os.getppid()`` (a pool worker blocked on its task queue
    would otherwise wait forever: it holds the queue's write end itself, so it never sees
    end-of-file).
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)

    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            threading.Event().wait(PARENT_POLL_S)

    threading.Thread(target=watch, name="benchmark-parent-watch", daemon=True).start()


def _worker_init(parent_pid: int | None = None) -> None:
    """One thread per worker (the pool already uses the cores); end with the parent."""
    if parent_pid is not None:
        _exit_with_parent(parent_pid)
    # the pickle and missing-normalisation warnings were shown once, at validation
    warnings.simplefilter("ignore", UserWarning)
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _key(row: dict) -> tuple:
    return (str(row["controller"]), str(row.get("fidelity") or "paper"),
            str(row.get("manoeuvre") or "launch_upshift"),
            float(row["theta_cm"]), float(row["theta_cs"]), int(row["seed"]))


def _format(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


LOCK_NAME = ".benchmark.lock"


class OutputFolderBusy(RuntimeError):
    """Another benchmark holds the output folder's lock."""


@contextlib.contextmanager
def output_lock(out: Path):
    """Hold an exclusive OS lock on ``out/.benchmark.lock`` (fcntl.flock; the kernel
    releases it when the holder exits, however it exits). The holder's pid is in the file.
    Raises :class:`OutputFolderBusy` naming the folder and that pid if it is taken."""
    import fcntl

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise OutputFolderBusy(
                f"output folder {out} is in use by another benchmark (pid {holder}, lock "
                f"{path}); wait for it to finish or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        os.close(fd)  # releases the lock


def write_csv(path: Path, rows: list[dict], columns=CSV_COLUMNS, key=None) -> None:
    """All rows, sorted (by ``key``, default the benchmark's), written atomically
    (:func:`atomic_write_text`)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in sorted(rows, key=key or _key):
        writer.writerow({k: _format(row.get(k)) for k in columns})
    atomic_write_text(path, buf.getvalue())


def drop_duplicates(rows: list[dict], where: str = "benchmark.csv", key=None,
                    key_columns=KEY_COLUMNS) -> list[dict]:
    """One row per key (``KEY_COLUMNS``, or ``key`` / ``key_columns``), the first of each;
    says on stderr how many were dropped and which keys."""
    seen, kept, dropped = set(), [], []
    for row in rows:
        key_ = (key or _key)(row)
        if key_ in seen:
            dropped.append(key_)
            continue
        seen.add(key_)
        kept.append(row)
    if dropped:
        shown = "; ".join(", ".join(f"{c}={v}" for c, v in zip(key_columns, k, strict=True))
                          for k in dropped[:3])
        more = f" and {len(dropped) - 3} more" if len(dropped) > 3 else ""
        print(f"{where}: dropped {len(dropped)} duplicate row(s) with the same "
              f"{', '.join(key_columns)} (kept the first of each): {shown}{more}",
              file=sys.stderr)
    return kept


def read_csv(path: Path, columns=CSV_COLUMNS, text_columns=TEXT_COLUMNS) -> list[dict]:
    """Rows of a benchmark CSV (or one of ``columns``) with types restored (empty cells ->
    None)."""
    rows = []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        present = set(reader.fieldnames or [])
        missing = set(columns) - present - set(OPTIONAL_COLUMNS)
        if missing:
            raise ValueError(f"{path}: missing column(s) {sorted(missing)}")
        for line, raw in enumerate(reader, start=2):
            row = {}
            for k in columns:
                if k not in present:
                    row[k] = OPTIONAL_COLUMNS[k]
                    continue
                v = raw[k]
                if k in text_columns:
                    row[k] = v
                elif v == "":
                    row[k] = None
                elif v in ("true", "false"):
                    row[k] = v == "true"
                else:
                    try:
                        row[k] = int(v) if k in ("seed", "violations") else float(v)
                    except ValueError:
                        raise ValueError(f"{path}: row {line}, column {k}: not a number: "
                                         f"{v!r}") from None
            rows.append(row)
    return rows


def run_grid(out: Path, specs: list, seeds: list[int], theta_cm=THETA_CM_GRID,
             workers: int = 2, backend: str = "process", resume: bool = False,
             progress: bool = True, fidelities=("paper",), trust_pickle: bool = False,
             manoeuvre: str = "launch_upshift", model_options: dict | None = None
             ) -> list[dict]:
    """Run the missing rows of the grid, writing the CSV after each finished row (holding
    the output folder's lock, :func:`output_lock`); every spec is validated first
    (:func:`validate_specs`)."""
    specs = validate_specs(specs, trust_pickle, manoeuvre, **(model_options or {}))
    with output_lock(out):
        return _run_grid(Path(out), specs, seeds, theta_cm, workers, backend, resume,
                         progress, fidelities, trust_pickle, manoeuvre, model_options)


def pool_backend(specs, backend: str, workers: int) -> str:
    """``backend``, or serial (saying so on stderr) where a pool cannot pickle a spec."""
    if backend in ("process", "ray") and workers > 1:
        why = _picklable(specs)
        if why is not None:  # a pool needs to send each controller to its workers
            print(f"clutch-gym benchmark: {why}; running serially instead of --backend "
                  f"{backend}", file=sys.stderr)
            return "serial"
    return backend


def _run_grid(out: Path, specs, seeds, theta_cm, workers, backend, resume, progress,
              fidelities, trust_pickle=False, manoeuvre="launch_upshift",
              model_options=None) -> list[dict]:
    backend = pool_backend(specs, backend, workers)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "benchmark.csv"
    rows = (drop_duplicates(read_csv(csv_path), str(csv_path))
            if resume and csv_path.exists() else [])
    done = {_key(r) for r in rows}
    jobs = [(spec, float(t), int(s), False, f, trust_pickle, manoeuvre, model_options)
            for f in fidelities for spec in specs for t in theta_cm for s in seeds
            if (controller_name(spec), f, manoeuvre, float(t), paired_theta_cs(t), int(s))
            not in done]
    execute(run_one, jobs, rows, lambda done_rows: write_csv(csv_path, done_rows), backend,
            workers, progress)
    if not jobs:
        write_csv(csv_path, rows)
    return read_csv(csv_path)


def execute(func, jobs: list[tuple], rows: list[dict], write, backend: str = "process",
            workers: int = 2, progress: bool = True, desc: str = "benchmark") -> list[dict]:
    """Run ``func(*job)`` for every job (serially, on a spawn process pool or on Ray),
    appending each row to ``rows`` and calling ``write(rows)`` after each finished one."""
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc=desc, unit="run", disable=not progress)
    if backend == "serial" or workers <= 1:
        with warnings.catch_warnings():  # shown once, at validation
            warnings.simplefilter("ignore", UserWarning)
            for job in jobs:
                rows.append(func(*job))
                write(rows)
                bar.update()
    elif backend == "process":
        # spawn, not fork: a forked child of a process that already started torch's or
        # OpenMP's threads can deadlock (seen: the pool hung with PPO controllers)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                 initializer=_worker_init, initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(func, *job) for job in jobs]
            for fut in as_completed(futures):
                rows.append(fut.result())
                write(rows)
                bar.update()
    elif backend == "ray":
        try:
            import ray
        except ImportError:
            raise RuntimeError("--backend ray needs Ray: pip install 'clutch-gym[ray]'") \
                from None
        if not ray.is_initialized():
            ray.init(ignore_reinit_error=True, include_dashboard=False)
        remote = ray.remote(func)
        pending = [remote.remote(*job) for job in jobs]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            rows.append(ray.get(ready[0]))
            write(rows)
            bar.update()
    else:
        raise ValueError(f"backend must be serial, process or ray, got {backend!r}")
    bar.close()
    return rows


SUMMARY_METRICS = ("launch_time_s", "upshift_time_s", "jerk_rms_m_s3", "jerk_peak_m_s3",
                   "shuffle_m_s2", "vdv_m_s1_75", "lurch_rad_s2", "min_omega_e_rad_s",
                   "friction_energy_J", "violations", "compute_us_per_step")


def _label(row: dict, several: bool) -> str:
    """Controller name, with the plant's fidelity when the rows hold more than one."""
    return f"{row['controller']} ({row['fidelity']})" if several else row["controller"]


def _mean_std(values) -> str:
    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return "-"
    return f"{v.mean():.3g} ± {v.std():.2g}"


def summary_markdown(rows: list[dict]) -> str:
    several = len({r["fidelity"] for r in rows}) > 1
    rows = [{**r, "controller": _label(r, several)} for r in rows]
    controllers = sorted({r["controller"] for r in rows})
    temps = sorted({r["theta_cm"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    lines = ["# Benchmark: launch + 1st-2nd upshift", "",
             f"{len(rows)} runs: {len(controllers)} controllers x {len(temps)} temperatures x "
             f"{len(seeds)} seeds (vehicle mass, grade and sensor noise drawn per seed) on "
             f"the {' and '.join(sorted({r['fidelity'] for r in rows}))} plant. "
             "Times over engaged runs only; failures counted separately. Shuffle: "
             "peak-to-peak 2-10 Hz acceleration after a lock-up; VDV: ISO 2631-1 W_d "
             "vibration dose (clutch_gym.comfort).", "",
             "| controller | runs | launch not engaged | upshift not engaged | stalled | "
             + " | ".join(SUMMARY_METRICS) + " |",
             "|---|---|---|---|---|" + "---|" * len(SUMMARY_METRICS)]
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        lines.append(
            f"| {c} | {len(rs)} | {sum(not r['launch_engaged'] for r in rs)} | "
            f"{sum(not r['upshift_engaged'] for r in rs)} | {sum(bool(r['stalled']) for r in rs)}"
            " | " + " | ".join(_mean_std(r[k] for r in rs) for k in SUMMARY_METRICS) + " |")
    lines += ["", "## Per facing temperature (mean over seeds)", "",
              "| controller | theta_cm C | theta_cs C | launch engaged | launch s | upshift s | "
              "jerk rms m/s^3 | jerk peak m/s^3 | shuffle m/s^2 | min w_e rad/s | stalled |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in controllers:
        for t in temps:
            rs = [r for r in rows if r["controller"] == c and r["theta_cm"] == t]
            if not rs:
                continue
            lines.append(
                f"| {c} | {t:.0f} | {rs[0]['theta_cs']:.0f} | "
                f"{sum(r['launch_engaged'] for r in rs)}/{len(rs)} | "
                f"{_mean_std(r['launch_time_s'] for r in rs)} | "
                f"{_mean_std(r['upshift_time_s'] for r in rs)} | "
                f"{_mean_std(r['jerk_rms_m_s3'] for r in rs)} | "
                f"{_mean_std(r['jerk_peak_m_s3'] for r in rs)} | "
                f"{_mean_std(r['shuffle_m_s2'] for r in rs)} | "
                f"{_mean_std(r['min_omega_e_rad_s'] for r in rs)} | "
                f"{sum(bool(r['stalled']) for r in rs)} |")
    return "\n".join(lines) + "\n"


def plot_metrics(rows: list[dict], out: Path) -> list[Path]:
    from matplotlib.figure import Figure

    written = []
    several = len({r["fidelity"] for r in rows}) > 1
    rows = [{**r, "controller": _label(r, several)} for r in rows]
    controllers = sorted({r["controller"] for r in rows})
    temps = sorted({r["theta_cm"] for r in rows})
    for metric in SUMMARY_METRICS:
        fig = Figure(figsize=(6.4, 4.2))
        ax = fig.subplots()
        for c in controllers:
            mean, std = [], []
            for t in temps:
                v = np.array([r[metric] for r in rows if r["controller"] == c
                              and r["theta_cm"] == t and r[metric] is not None], dtype=float)
                mean.append(v.mean() if v.size else np.nan)
                std.append(v.std() if v.size else np.nan)
            ax.errorbar(temps, mean, yerr=std, marker="o", capsize=3, label=c)
        ax.set_xlabel("facing temperature theta_cm [C] (paired theta_cs)")
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{metric} (mean +- std over seeds; engaged runs only for times)",
                     fontsize=9)
        fig.tight_layout()
        path = out / f"metric_{metric}.png"
        atomic_savefig(fig, path, dpi=100)
        written.append(path)
    return written


def plot_trajectories(specs: list, out: Path, trust_pickle: bool = False,
                      manoeuvre: str = "launch_upshift", model_options: dict | None = None
                      ) -> Path | None:
    """Side by side: the paper MPC and the first PPO policy (else the first two controllers)
    at (80, 80) and (350, 250), seed 0."""
    from matplotlib.figure import Figure

    mpc = [s for s in specs if s == "mpc_paper"]
    ppo = [s for s in specs if isinstance(s, str) and "=" in s]
    chosen = (mpc + ppo)[:2] if mpc and ppo else specs[:2]
    if not chosen:
        return None
    fig = Figure(figsize=(11, 7))
    axes = fig.subplots(2, 2, sharex=True, squeeze=False)
    for j, theta_cm in enumerate((80.0, 350.0)):
        for spec, style in zip(chosen, ("-", "--"), strict=False):
            _, (cols, traj) = run_one(spec, theta_cm, 0, trajectory=True,
                                      trust_pickle=trust_pickle, manoeuvre=manoeuvre,
                                      model_options=model_options)
            col = {n: k for k, n in enumerate(cols)}
            t = traj[:, col["time"]]
            name = controller_name(spec)
            axes[0, j].plot(t, traj[:, col["omega_e"]], "b" + style, label=f"{name} omega_e")
            axes[0, j].plot(t, traj[:, col["omega_c"]], "r" + style, label=f"{name} omega_c")
            axes[1, j].plot(t, traj[:, col["x_to"]], "k" + style, label=f"{name} x_to")
        axes[0, j].set_title(f"theta_cm {theta_cm:.0f} C, theta_cs "
                             f"{paired_theta_cs(theta_cm):.0f} C", fontsize=10)
        axes[0, j].set_ylabel("speed [rad/s]")
        axes[1, j].set_ylabel("x_to [mm]")
        axes[1, j].set_xlabel("time [s]")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "trajectories.png"
    atomic_savefig(fig, path, dpi=100)
    return path


def benchmark(out, specs, seeds, theta_cm=THETA_CM_GRID, workers=2, backend="process",
              resume=False, progress=True, plots=True, fidelities=("paper",),
              trust_pickle=False, manoeuvre="launch_upshift", observe_temperature=None,
              action_mode=None) -> list[dict]:
    """Run the grid and write the CSV, the summary and the figures.

    ``specs``: spec strings (:func:`make_controller`), Controller objects or factories
    ``factory(params) -> controller``. All are built once before the first row
    (:class:`SpecError` naming the bad one). The process and Ray backends send each
    controller to their workers by pickling: an object or factory that does not pickle
    (a lambda, a local class) makes the run serial, with a message on stderr.
    ``manoeuvre``: launch, upshift or launch_upshift (``MANOEUVRES``).
    ``observe_temperature`` / ``action_mode``: for models whose metadata does not say."""
    for f in fidelities:
        if f not in FIDELITIES:
            raise ValueError(f"fidelity must be one of {FIDELITIES}, got {f!r}")
    model_options = {"observe_temperature": observe_temperature, "action_mode": action_mode}
    specs = validate_specs(specs, trust_pickle, manoeuvre, **model_options)
    out = Path(out)
    with output_lock(out):  # the CSV, the summary and the figures of one run
        rows = _run_grid(out, specs, seeds, theta_cm, workers, backend, resume, progress,
                         tuple(fidelities), trust_pickle, manoeuvre, model_options)
        text = summary_markdown(rows)
        if (out / "robustness.csv").exists():  # a robustness matrix ran in this folder
            from clutch_gym.eval.robustness import ROBUSTNESS_CSV, matrix_markdown, read_matrix

            text += "\n" + matrix_markdown(read_matrix(out / ROBUSTNESS_CSV))
        atomic_write_text(out / "benchmark.md", text)
        if plots:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                plot_metrics(rows, out)
                plot_trajectories(specs, out, trust_pickle, manoeuvre, model_options)
    return rows


def main(argv=None) -> int:
    from clutch_gym.cli import Parser  # one-line usage errors, exit 2

    parser = Parser(prog="clutch-gym benchmark",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/benchmark"), metavar="DIR",
                        help="output folder for benchmark.csv, benchmark.md and the figures "
                             "(created if missing, locked while running; default "
                             "out/benchmark)")
    parser.add_argument("--controllers", default=None,
                        help="comma-separated (default mpc_paper,mpc_thermal,pi; with "
                             "--matrix every registry controller): mpc_paper, mpc_thermal "
                             "(oracle: true temperatures), mpc_offset_free, mpc_adaptive, pi, "
                             "NAME=PPO_POLICY_FOLDER, NAME=ALGO:PATH (an SB3/sb3-contrib "
                             "model: ppo, a2c, sac, td3, tqc, trpo, recurrentppo; a zip, a "
                             "clutch-gym run or an rl_zoo3 logs folder; needs --trust-pickle), "
                             "NAME=module:factory (factory(params) -> Controller)")
    parser.add_argument("--seeds", type=int, default=5,
                        help="episodes per controller and temperature, seeds 0..N-1 "
                             "(default 5)")
    parser.add_argument("--theta-cm", default=None,
                        help="comma-separated facing temperatures [C]; each gets its paired "
                             "cushion-spring temperature (default: "
                             + ",".join(f"{t:g}" for t in THETA_CM_GRID)
                             + "; with --matrix the preset's)")
    parser.add_argument("--workers", type=int, default=2,
                        help="parallel worker processes (default 2)")
    parser.add_argument("--backend", choices=("process", "serial", "ray"), default="process",
                        help="how rows run: a process pool (default), in this process, or "
                             "on ray")
    parser.add_argument("--resume", action="store_true",
                        help="keep the rows already in --out/benchmark.csv and run only the "
                             "missing ones")
    parser.add_argument("--no-plots", action="store_true",
                        help="write the CSV and the table, no figures")
    parser.add_argument("--trust-pickle", action="store_true",
                        help="allow NAME=PATH to be an SB3 model.zip (+ vecnormalize.pkl): "
                             "reading those runs any code they carry; policy folders need "
                             "no trust")
    parser.add_argument("--fidelity", choices=("paper", "vehicle", "both"), default=None,
                        help="plant the controllers drive: the paper's rigid 2-DOF model, the "
                             "vehicle-fidelity one (compliance, engine and actuator dynamics), "
                             "or both (default paper; with --matrix both)")
    parser.add_argument("--matrix", action="store_true",
                        help="run the robustness matrix instead of the grid: each factor "
                             "(mass, grade, friction scale, sensor noise, actuator dead time, "
                             "engine torque lag) at a few levels around the nominal car, the "
                             "others nominal, times temperatures, fidelities and seeds; writes "
                             "DIR/robustness.csv, a 'Robustness matrix' section in "
                             "DIR/benchmark.md and DIR/robustness_<metric>.png "
                             "(clutch_gym.eval.robustness)")
    parser.add_argument("--matrix-levels", choices=("quick", "full"), default="full",
                        help="with --matrix: full (4 off-nominal levels of each of the 6 "
                             "factors, the 8-temperature grid) or quick (mass and dead time "
                             "at 2 levels, 80 and 350 C); --theta-cm overrides the "
                             "temperatures (default full)")
    parser.add_argument("--manoeuvre", choices=tuple(MANOEUVRES), default="launch_upshift",
                        help="the environment every row runs (recorded in the manoeuvre "
                             "column)")
    parser.add_argument("--observe-temperature", choices=("auto", "true", "false"),
                        default="auto",
                        help="for NAME=ALGO:PATH models: whether they observe the two "
                             "temperatures (auto: from their env_kwargs, else from their "
                             "observation length, 14 or 16)")
    parser.add_argument("--action-mode", choices=("auto", "torque", "position"),
                        default="auto",
                        help="for NAME=ALGO:PATH models: the env action mode (auto: from their "
                             "env_kwargs, else torque)")
    args = parser.parse_args(argv)
    if args.controllers is None:
        from clutch_gym.baselines.registry import CONTROLLERS

        args.controllers = ",".join(CONTROLLERS) if args.matrix else "mpc_paper,mpc_thermal,pi"
    if args.fidelity is None:
        args.fidelity = "both" if args.matrix else "paper"
    specs = [s.strip() for s in args.controllers.split(",") if s.strip()]
    theta = (None if args.theta_cm is None and args.matrix else
             [float(t) for t in (args.theta_cm or ",".join(map(str, THETA_CM_GRID))).split(",")])
    fidelities = FIDELITIES if args.fidelity == "both" else (args.fidelity,)
    observe = None if args.observe_temperature == "auto" else args.observe_temperature == "true"
    if args.matrix:
        return _main_matrix(args, specs, theta, fidelities, observe)
    try:  # every spec is built before the first row runs
        benchmark(args.out, specs, list(range(args.seeds)), theta, args.workers,
                  args.backend, args.resume, plots=not args.no_plots, fidelities=fidelities,
                  trust_pickle=args.trust_pickle, manoeuvre=args.manoeuvre,
                  observe_temperature=observe,
                  action_mode=None if args.action_mode == "auto" else args.action_mode)
    except SpecError as exc:
        print(f"clutch-gym benchmark: --controllers: {exc}", file=sys.stderr)
        return 2
    except OutputFolderBusy as exc:
        print(f"clutch-gym benchmark: {exc}", file=sys.stderr)
        return 2
    print((args.out / "benchmark.md").read_text())
    figures = "no figures (--no-plots)" if args.no_plots else "metric_*.png, trajectories.png"
    print(f"wrote {args.out}/benchmark.csv, benchmark.md; {figures}")
    return 0


def _main_matrix(args, specs, theta, fidelities, observe) -> int:
    from clutch_gym.eval.robustness import MatrixError, robustness

    try:
        robustness(args.out, specs, list(range(args.seeds)), args.matrix_levels, theta,
                   fidelities, args.workers, args.backend, args.resume,
                   plots=not args.no_plots, manoeuvre=args.manoeuvre,
                   trust_pickle=args.trust_pickle, observe_temperature=observe,
                   action_mode=None if args.action_mode == "auto" else args.action_mode)
    except SpecError as exc:
        print(f"clutch-gym benchmark: --controllers: {exc}", file=sys.stderr)
        return 2
    except (MatrixError, OutputFolderBusy) as exc:
        print(f"clutch-gym benchmark: --matrix: {exc}", file=sys.stderr)
        return 2
    print((args.out / "benchmark.md").read_text())
    figures = "no figures (--no-plots)" if args.no_plots else "robustness_*.png"
    print(f"wrote {args.out}/robustness.csv, benchmark.md; {figures}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

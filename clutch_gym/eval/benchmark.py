"""Benchmark controllers on the launch + upshift over temperatures x seeds.

    clutch-gym benchmark --out DIR [--controllers mpc_paper,mpc_thermal,pi,ppo=PATH]
                         [--seeds 5] [--workers 2] [--backend process|serial|ray] [--resume]
                         [--fidelity paper|vehicle|both]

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

import argparse
import contextlib
import csv
import io
import math
import multiprocessing
import os
import sys
import threading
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
    "vdv_m_s1_75",
)
#: Columns a CSV of an earlier version lacks, with the value they had implicitly there
OPTIONAL_COLUMNS = {"fidelity": "paper", "shuffle_m_s2": None, "vdv_m_s1_75": None}
FIDELITIES = ("paper", "vehicle")
#: Columns that measure time on this machine (excluded when comparing runs for identity).
TIMING_COLUMNS = ("compute_us_per_step", "compute_p99_us")
KEY_COLUMNS = ("controller", "fidelity", "theta_cm", "theta_cs", "seed")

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


def make_controller(spec: str, params=None, trust_pickle: bool = False):
    """A name of :data:`~clutch_gym.baselines.registry.CONTROLLERS` (``mpc_paper``,
    ``mpc_thermal`` -- an oracle that reads the true temperatures --, ``mpc_offset_free``,
    ``mpc_adaptive``, ``pi``), or ``NAME=PATH`` (a PPO policy).

    ``params``: the vehicle the model-based controllers are built for (a policy knows none).
    ``PATH`` is a policy folder (verified against its manifest); an SB3 ``model.zip`` is read
    only with ``trust_pickle`` (``--trust-pickle``), because reading it executes its code.
    """
    from clutch_gym.baselines.registry import CONTROLLERS

    if spec in CONTROLLERS:
        return CONTROLLERS[spec](params)
    if "=" in spec:
        from clutch_gym.training.agent import PPOAgent

        name, path = spec.split("=", 1)
        return PPOAgent.load(path, name=name, trust_pickle=trust_pickle)
    raise ValueError(f"unknown controller {spec!r}: use {', '.join(CONTROLLERS)} or "
                     f"NAME=PATH_TO_PPO_POLICY")


def controller_name(spec: str) -> str:
    return spec.split("=", 1)[0]


def run_one(spec: str, theta_cm: float, seed: int, trajectory: bool = False,
            fidelity: str = "paper", trust_pickle: bool = False):
    """One benchmark row (and optionally the trajectory) on the plant of ``fidelity``.

    The model-based controllers keep their paper (rigid 2-state) model at either fidelity:
    what they meet on the vehicle plant is what they were not designed for."""
    import gymnasium as gym

    import clutch_gym  # noqa: F401
    from clutch_gym.baselines.protocol import compute_time_stats_us
    from clutch_gym.eval.rollout import TRAJECTORY_COLUMNS, run_episode
    from clutch_gym.params import ClutchParams

    theta_cs = paired_theta_cs(theta_cm)
    cond = seed_conditions(seed)
    params = ClutchParams().replace(vehicle={"mass_kg": cond["mass_kg"],
                                             "road_grade_rad": cond["road_grade_rad"]})
    # model-based controllers know the vehicle they drive
    ctl = make_controller(spec, params, trust_pickle)
    env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=(theta_cm, theta_cs),
                   params=params, action_mode=ctl.action_mode,
                   observe_temperature=ctl.observe_temperature,
                   sensor_noise=cond["sensor_noise_rad_s"], fidelity=fidelity)
    traj, info, _ = run_episode(env, ctl, seed=seed, record=trajectory)
    magnitude = info["violation_magnitude"]
    # the rows keep None for "not reached" (an empty CSV cell): the env's metrics give NaN
    m = {k: None if isinstance(v, float) and math.isnan(v) else v
         for k, v in info["metrics"].items()}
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
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _key(row: dict) -> tuple:
    return (str(row["controller"]), str(row.get("fidelity") or "paper"),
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


def write_csv(path: Path, rows: list[dict]) -> None:
    """All rows, sorted, written atomically (:func:`atomic_write_text`)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in sorted(rows, key=_key):
        writer.writerow({k: _format(row.get(k)) for k in CSV_COLUMNS})
    atomic_write_text(path, buf.getvalue())


def drop_duplicates(rows: list[dict], where: str = "benchmark.csv") -> list[dict]:
    """One row per key (``KEY_COLUMNS``), the first of each; says on stderr how many
    were dropped and which keys."""
    seen, kept, dropped = set(), [], []
    for row in rows:
        key = _key(row)
        if key in seen:
            dropped.append(key)
            continue
        seen.add(key)
        kept.append(row)
    if dropped:
        shown = "; ".join(", ".join(f"{c}={v}" for c, v in zip(KEY_COLUMNS, k, strict=True))
                          for k in dropped[:3])
        more = f" and {len(dropped) - 3} more" if len(dropped) > 3 else ""
        print(f"{where}: dropped {len(dropped)} duplicate row(s) with the same "
              f"{', '.join(KEY_COLUMNS)} (kept the first of each): {shown}{more}",
              file=sys.stderr)
    return kept


def read_csv(path: Path) -> list[dict]:
    """Rows of a benchmark CSV with types restored (empty cells -> None)."""
    rows = []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        present = set(reader.fieldnames or [])
        missing = set(CSV_COLUMNS) - present - set(OPTIONAL_COLUMNS)
        if missing:
            raise ValueError(f"{path}: missing column(s) {sorted(missing)}")
        for line, raw in enumerate(reader, start=2):
            row = {}
            for k in CSV_COLUMNS:
                if k not in present:
                    row[k] = OPTIONAL_COLUMNS[k]
                    continue
                v = raw[k]
                if k in ("controller", "fidelity"):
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


def run_grid(out: Path, specs: list[str], seeds: list[int], theta_cm=THETA_CM_GRID,
             workers: int = 2, backend: str = "process", resume: bool = False,
             progress: bool = True, fidelities=("paper",)) -> list[dict]:
    """Run the missing rows of the grid, writing the CSV after each finished row (holding
    the output folder's lock, :func:`output_lock`)."""
    with output_lock(out):
        return _run_grid(Path(out), specs, seeds, theta_cm, workers, backend, resume,
                         progress, fidelities)


def _run_grid(out: Path, specs, seeds, theta_cm, workers, backend, resume, progress,
              fidelities, trust_pickle=False) -> list[dict]:
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "benchmark.csv"
    rows = (drop_duplicates(read_csv(csv_path), str(csv_path))
            if resume and csv_path.exists() else [])
    done = {_key(r) for r in rows}
    jobs = [(spec, float(t), int(s), False, f, trust_pickle) for f in fidelities for spec in specs
            for t in theta_cm for s in seeds
            if (controller_name(spec), f, float(t), paired_theta_cs(t), int(s)) not in done]
    bar = tqdm(total=len(jobs), desc="benchmark", unit="run", disable=not progress)
    if backend == "serial" or workers <= 1:
        for job in jobs:
            rows.append(run_one(*job))
            write_csv(csv_path, rows)
            bar.update()
    elif backend == "process":
        # spawn, not fork: a forked child of a process that already started torch's or
        # OpenMP's threads can deadlock (seen: the pool hung with PPO controllers)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                 initializer=_worker_init, initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(run_one, *job) for job in jobs]
            for fut in as_completed(futures):
                rows.append(fut.result())
                write_csv(csv_path, rows)
                bar.update()
    elif backend == "ray":
        try:
            import ray
        except ImportError:
            raise RuntimeError("--backend ray needs Ray: pip install 'clutch-gym[ray]'") \
                from None
        if not ray.is_initialized():
            ray.init(ignore_reinit_error=True, include_dashboard=False)
        remote = ray.remote(run_one)
        pending = [remote.remote(*job) for job in jobs]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            rows.append(ray.get(ready[0]))
            write_csv(csv_path, rows)
            bar.update()
    else:
        raise ValueError(f"backend must be serial, process or ray, got {backend!r}")
    bar.close()
    if not jobs:
        write_csv(csv_path, rows)
    return read_csv(csv_path)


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


def plot_trajectories(specs: list[str], out: Path, trust_pickle: bool = False) -> Path | None:
    """Side by side: the paper MPC and the first PPO policy (else the first two controllers)
    at (80, 80) and (350, 250), seed 0."""
    from matplotlib.figure import Figure

    mpc = [s for s in specs if s == "mpc_paper"]
    ppo = [s for s in specs if "=" in s]
    chosen = (mpc + ppo)[:2] if mpc and ppo else specs[:2]
    if not chosen:
        return None
    fig = Figure(figsize=(11, 7))
    axes = fig.subplots(2, 2, sharex=True, squeeze=False)
    for j, theta_cm in enumerate((80.0, 350.0)):
        for spec, style in zip(chosen, ("-", "--"), strict=False):
            _, (cols, traj) = run_one(spec, theta_cm, 0, trajectory=True,
                                      trust_pickle=trust_pickle)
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
              trust_pickle=False) -> list[dict]:
    for f in fidelities:
        if f not in FIDELITIES:
            raise ValueError(f"fidelity must be one of {FIDELITIES}, got {f!r}")
    out = Path(out)
    with output_lock(out):  # the CSV, the summary and the figures of one run
        rows = _run_grid(out, specs, seeds, theta_cm, workers, backend, resume, progress,
                         tuple(fidelities), trust_pickle)
        atomic_write_text(out / "benchmark.md", summary_markdown(rows))
        if plots:
            plot_metrics(rows, out)
            plot_trajectories(specs, out, trust_pickle)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="clutch-gym benchmark",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/benchmark"))
    parser.add_argument("--controllers", default="mpc_paper,mpc_thermal,pi",
                        help="comma-separated: mpc_paper, mpc_thermal (oracle: true "
                             "temperatures), mpc_offset_free, mpc_adaptive, pi, "
                             "NAME=PPO_POLICY_FOLDER")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--theta-cm", default=",".join(f"{t:g}" for t in THETA_CM_GRID))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backend", choices=("process", "serial", "ray"), default="process")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--trust-pickle", action="store_true",
                        help="allow NAME=PATH to be an SB3 model.zip (+ vecnormalize.pkl): "
                             "reading those runs any code they carry; policy folders need "
                             "no trust")
    parser.add_argument("--fidelity", choices=("paper", "vehicle", "both"), default="paper",
                        help="plant the controllers drive: the paper's rigid 2-DOF model, the "
                             "vehicle-fidelity one (compliance, engine and actuator dynamics), "
                             "or both")
    args = parser.parse_args(argv)
    specs = [s.strip() for s in args.controllers.split(",") if s.strip()]
    from clutch_gym.training.policy_io import PolicyFileError

    for spec in specs:  # fail before running anything
        try:
            make_controller(spec, trust_pickle=args.trust_pickle)
        except (PolicyFileError, ValueError) as exc:
            print(f"clutch-gym benchmark: --controllers {spec}: {exc}", file=sys.stderr)
            return 2
    theta = [float(t) for t in args.theta_cm.split(",")]
    fidelities = FIDELITIES if args.fidelity == "both" else (args.fidelity,)
    try:
        benchmark(args.out, specs, list(range(args.seeds)), theta, args.workers,
                  args.backend, args.resume, plots=not args.no_plots, fidelities=fidelities,
                  trust_pickle=args.trust_pickle)
    except OutputFolderBusy as exc:
        print(f"clutch-gym benchmark: {exc}", file=sys.stderr)
        return 2
    print((args.out / "benchmark.md").read_text())
    figures = "no figures (--no-plots)" if args.no_plots else "metric_*.png, trajectories.png"
    print(f"wrote {args.out}/benchmark.csv, benchmark.md; {figures}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

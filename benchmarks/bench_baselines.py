"""The issue-13 baselines against the paper MPC: engagement, stall, noise, cost, fidelity.

Controllers: ``mpc_paper`` (clutch_gym.baselines.mpc.SwitchedMPC), ``mpc_offset_free`` and
``mpc_adaptive`` (clutch_gym.baselines.mpc_offset_free), built through
``clutch_gym.baselines.registry``. Every episode is ``ClutchGym/LaunchUpshift-v0`` through
``clutch_gym.eval.benchmark.run_one`` (the benchmark's own construction: paired theta_cs, per-seed
mass / grade / sensor noise of ``seed_conditions``, the controller built for that vehicle); this
script wraps ``make_controller`` in its own process only, to keep the controllers it builds and read
their ``compute_times``. Sections:

1. **(350, 250) C, blind TCU, no noise**: launch and upshift engaged?
2. **stall over the grid**: THETA_CM_GRID x ``--seeds`` seeds (benchmark conditions), counts of
   stalled / launch not engaged / upshift not engaged per controller; plus a 1600 kg car at
   80 C on grades -0.03, 0, +0.03 rad with noise 0 and 0.5 rad/s, once with the controller
   built for that car and once for the default 1300 kg one (a mass it does not know).
3. **noise**: every grid temperature x seed again with the speed noise forced to 0.5 rad/s;
   jerk RMS per controller and the ratio to the paper MPC's in the same scenario (median,
   max over scenarios).
4. **compute cost per act()**: median and p99 us (``compute_time_stats_us``) pooled over the
   noisy grid episodes of section 3.
5. **vehicle fidelity**: section 2's grid on ``fidelity="vehicle"``, with the shuffle metric.
6. **an untuned plant variant**: section 5 on a vehicle plant with a softer half-shaft and a
   longer actuator dead time (``UNTUNED_VARIANT``), the controllers built for the nominal
   car; a check after the design was frozen, not a design target.

    python benchmarks/bench_baselines.py [--seeds 5] [--sections 1,2,3,4,5,6]

The host is shared: p99 picks up scheduler preemptions; the medians much less.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import clutch_gym.eval.benchmark as bench  # noqa: E402
from clutch_gym.baselines.registry import make  # noqa: E402
from clutch_gym.params import ClutchParams  # noqa: E402

CONTROLLERS = ("mpc_paper", "mpc_offset_free", "mpc_adaptive")
_built: list = []  # controllers made by run_one in this process (for their compute_times)


def _make_controller(spec, params=None, trust_pickle=False):
    ctl = make(spec, params)
    _built.append(ctl)
    return ctl


bench.make_controller = _make_controller  # to read compute_times (module docstring)


def run(spec, theta_cm, seed, fidelity="paper", noise=None):
    """One benchmark row; ``noise`` overrides the seed's sensor noise (rad/s)."""
    if noise is None:
        row = bench.run_one(spec, theta_cm, seed, fidelity=fidelity)
    else:
        original = bench.seed_conditions

        def forced(s):
            return {**original(s), "sensor_noise_rad_s": float(noise)}

        bench.seed_conditions = forced
        try:
            row = bench.run_one(spec, theta_cm, seed, fidelity=fidelity)
        finally:
            bench.seed_conditions = original
    return row, _built[-1]


def episode(spec, temps, mass_kg=None, grade=0.0, noise=0.0, ctl_mass_kg=None, seed=0):
    """A single episode outside the benchmark grid (section 2's heavy car)."""
    import gymnasium as gym

    import clutch_gym  # noqa: F401
    from clutch_gym.eval.rollout import run_episode
    from clutch_gym.params import ClutchParams

    plant = ClutchParams().replace(vehicle={"mass_kg": mass_kg, "road_grade_rad": grade})
    known = plant if ctl_mass_kg is None else ClutchParams().replace(
        vehicle={"mass_kg": ctl_mass_kg, "road_grade_rad": grade})
    ctl = make(spec, known)
    env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=temps, params=plant,
                   action_mode=ctl.action_mode, observe_temperature=ctl.observe_temperature,
                   sensor_noise=noise)
    _, info, _ = run_episode(env, ctl, seed=seed, record=False)
    env.close()
    return info["metrics"]


#: Section 6's plant variant, not tuned on: a 40 % softer half-shaft (first mode ~2.8 Hz
#: in 1st instead of 3.5) and a three-period actuator dead time (0.03 s instead of 0.01)
UNTUNED_VARIANT = {
    "compliance": {"halfshaft_stiffness_Nm_rad":
                   0.6 * ClutchParams().compliance.halfshaft_stiffness_Nm_rad},
    "actuator": {"dead_time_s": 3 * ClutchParams().scenario.control_period_s}}


def variant_row(spec, theta_cm, seed, changes, fidelity="vehicle"):
    """run_one's scenario (paired theta_cs, the seed's mass, grade and noise) on a plant
    changed by ``changes`` (a ``ClutchParams.replace`` mapping); the controller is built
    for the nominal vehicle of the seed, as a production TCU meets a car it was not
    calibrated on. Returns the episode metrics."""
    import gymnasium as gym

    import clutch_gym  # noqa: F401
    from clutch_gym.eval.rollout import run_episode

    cond = bench.seed_conditions(seed)
    known = ClutchParams().replace(vehicle={"mass_kg": cond["mass_kg"],
                                            "road_grade_rad": cond["road_grade_rad"]})
    ctl = make(spec, known)
    env = gym.make("ClutchGym/LaunchUpshift-v0",
                   temperatures=(theta_cm, bench.paired_theta_cs(theta_cm)),
                   params=known.replace(**changes), action_mode=ctl.action_mode,
                   observe_temperature=ctl.observe_temperature,
                   sensor_noise=cond["sensor_noise_rad_s"], fidelity=fidelity)
    _, info, _ = run_episode(env, ctl, seed=seed, record=False)
    env.close()
    return info["metrics"]


def _reached(time_s) -> bool:
    """A metric time reached: run_episode gives NaN (run_one None) for one not reached."""
    return time_s is not None and not np.isnan(time_s)


def section_1():
    print("\n## 1. (350, 250) C, blind TCU, no sensor noise, 1300 kg, level road")
    print("| controller | launch s | upshift s | stalled | success |\n|---|---|---|---|---|")
    for spec in CONTROLLERS:
        m = episode(spec, (350.0, 250.0), mass_kg=1300.0)
        print(f"| {spec} | {m['engagement_time_s']} | {m['upshift_time_s']} | {m['stalled']} | "
              f"{m['success']} |")


def grid(seeds, fidelity):
    rows = {spec: [] for spec in CONTROLLERS}
    for spec in CONTROLLERS:
        for t in bench.THETA_CM_GRID:
            for s in seeds:
                rows[spec].append(run(spec, t, s, fidelity=fidelity)[0])
    print(f"\n{len(bench.THETA_CM_GRID)} temperatures x {len(seeds)} seeds, fidelity "
          f"{fidelity!r}")
    print("| controller | runs | stalled | launch not engaged | upshift not engaged | "
          "min omega_e rad/s | jerk rms m/s^3 (mean) | shuffle m/s^2 (mean) |\n"
          "|---|---|---|---|---|---|---|---|")
    for spec, rs in rows.items():
        _summary_row(spec, rs)
    return rows


def _summary_row(spec, rs):
    """One table row of :func:`grid` from rows with run_one's keys."""
    fails = [(r["theta_cm"], r["seed"]) for r in rs if not r["launch_engaged"]]
    print(f"| {spec} | {len(rs)} | {sum(bool(r['stalled']) for r in rs)} | {len(fails)} "
          f"{fails if fails else ''} | {sum(not r['upshift_engaged'] for r in rs)} | "
          f"{min(r['min_omega_e_rad_s'] for r in rs):.1f} | "
          f"{np.mean([r['jerk_rms_m_s3'] for r in rs]):.1f} | "
          f"{np.mean([r['shuffle_m_s2'] for r in rs]):.2f} |")


def section_2(seeds):
    print("\n## 2. stall over the benchmark grid (run_one conditions)")
    grid(seeds, "paper")
    print("\n1600 kg car at (80, 80) C")
    print("| controller | built for | grade rad | noise rad/s | launch s | upshift s | stalled |"
          " min omega_e |\n|---|---|---|---|---|---|---|---|")
    for spec in CONTROLLERS:
        for ctl_mass in (None, 1300.0):
            for grade in (-0.03, 0.0, 0.03):
                for noise in (0.0, 0.5):
                    m = episode(spec, (80.0, 80.0), 1600.0, grade, noise, ctl_mass)
                    print(f"| {spec} | {'1600 kg' if ctl_mass is None else '1300 kg'} | "
                          f"{grade} | {noise} | {m['engagement_time_s']} | "
                          f"{m['upshift_time_s']} | {m['stalled']} | "
                          f"{m['min_omega_e_rad_s']:.1f} |")


def section_3_4(seeds):
    print("\n## 3. speed noise 0.5 rad/s on every grid scenario (run_one, noise forced)")
    jerk = {spec: [] for spec in CONTROLLERS}
    times = {spec: [] for spec in CONTROLLERS}
    fails = {spec: 0 for spec in CONTROLLERS}
    for spec in CONTROLLERS:
        for t in bench.THETA_CM_GRID:
            for s in seeds:
                row, ctl = run(spec, t, s, noise=0.5)
                jerk[spec].append(row["jerk_rms_m_s3"])
                times[spec].extend(ctl.compute_times)
                fails[spec] += bool(row["stalled"]) + (not row["launch_engaged"]) + (
                    not row["upshift_engaged"])
    ref = np.array(jerk["mpc_paper"])
    print("| controller | jerk rms mean m/s^3 | ratio to mpc_paper: median | max | "
          "failures (stall + not engaged) |\n|---|---|---|---|---|")
    for spec in CONTROLLERS:
        ratio = np.array(jerk[spec]) / ref
        print(f"| {spec} | {np.mean(jerk[spec]):.1f} | {np.median(ratio):.3f} | "
              f"{ratio.max():.3f} | {fails[spec]} |")
    print("\n## 4. compute cost per act() (pooled over section 3's episodes)")
    print("| controller | steps | median us | p99 us |\n|---|---|---|---|")
    for spec in CONTROLLERS:
        t = np.asarray(times[spec]) * 1e6
        print(f"| {spec} | {t.size} | {np.median(t):.0f} | {np.percentile(t, 99):.0f} |")


def section_5(seeds):
    print("\n## 5. vehicle fidelity (compliance, engine and actuator dynamics; not tuned on "
          "it)")
    grid(seeds, "vehicle")


def section_6(seeds):
    print("\n## 6. vehicle fidelity, plant variant not tuned on (controllers built for the "
          f"nominal car): {UNTUNED_VARIANT}")
    print("| controller | runs | stalled | launch not engaged | upshift not engaged | "
          "min omega_e rad/s | jerk rms m/s^3 (mean) | shuffle m/s^2 (mean) |\n"
          "|---|---|---|---|---|---|---|---|")
    for spec in CONTROLLERS:
        rs = []
        for t in bench.THETA_CM_GRID:
            for s in seeds:
                m = variant_row(spec, t, s, UNTUNED_VARIANT)
                rs.append({"theta_cm": t, "seed": s,
                           "launch_engaged": _reached(m["engagement_time_s"]),
                           "upshift_engaged": _reached(m["upshift_time_s"]), **m})
        _summary_row(spec, rs)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--sections", default="1,2,3,4,5,6")
    args = parser.parse_args(argv)
    seeds = list(range(args.seeds))
    chosen = {s.strip() for s in args.sections.split(",")}
    start = time.perf_counter()
    if "1" in chosen:
        section_1()
    if "2" in chosen:
        section_2(seeds)
    if "3" in chosen or "4" in chosen:
        section_3_4(seeds)
    if "5" in chosen:
        section_5(seeds)
    if "6" in chosen:
        section_6(seeds)
    print(f"\n({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

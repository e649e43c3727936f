"""Reproduction of the paper's results (§IX): launch + upshift at its temperature pairs.

Runs the paper MPC and the temperature-aware variant
(``clutch_gym.baselines.mpc.SwitchedMPC``) through
``ClutchGym/LaunchUpshift-v0`` (upshift requested at 6 s) at (80, 80), (144, 110), (275, 213)
and (350, 250) C, and writes into ``DIR``:

* ``paper_results.json``: ``{"runs": [{"controller", "theta_cm", "theta_cs", "launch_engaged",
  "launch_time_s", "upshift_engaged", "upshift_time_s", "min_omega_e_rad_s", "jerk_peak_m_s3",
  "constraint_violations", ...}]}``; times as the paper measures them (launch from t = 0,
  upshift from the end of the opening phase, i.e. the gear-out, to |slip| < 1 rad/s in 2nd),
  null where not engaged;
* ``paper_results.md``: the table beside the paper's numbers, with the targets checked;
* ``paper_results.json`` also holds ``calibrated`` (what was fitted to the paper's numbers)
  and ``sensitivity``: per assumed quantity and paper conclusion, ``{"parameter", "nominal",
  "range_tested": [lo, hi], "conclusion", "holds_from", "holds_to", ...}``
  (:func:`sensitivity`);
* figures in the style of the paper: Fig. 4 (clutch torque vs x_to), Figs. 6/8/11 (engine
  and clutch speeds, dashed: the references the MPC tracked), Figs. 7/9 (x_to vs time),
  Fig. 10 (vehicle speed and acceleration), and the temperature-aware variant against the
  paper MPC at (350, 250).

    clutch-gym paper --out DIR
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from clutch_gym.files import atomic_write_text

#: The paper's numbers (§IX): launch and upshift times in s; None where it reports no
#: engagement; (144, 110) appears only in Fig. 4.
PAPER_NUMBERS = {
    "80_80": {"launch_time_s": 2.46, "upshift_time_s": 1.16},
    "144_110": {"launch_time_s": "not reported", "upshift_time_s": "not reported"},
    "275_213": {"launch_time_s": 2.32, "upshift_time_s": 1.11},
    "350_250": {"launch_time_s": "no engagement", "upshift_time_s": "not reported"},
}


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)


def with_tracked_references(traj: np.ndarray, ctl) -> np.ndarray:
    """The trajectory with its set-point columns replaced by what the MPC tracked.

    The env's set-points have no overshoot; the slipping MPCs aim 15 rad/s past the meeting
    point (``SwitchedMPC.overshoot``), so the figures draw the latter. Row k + 1 of the
    trajectory is the sample the MPC's first reference at step k refers to.
    """
    from clutch_gym.eval.rollout import TRAJECTORY_COLUMNS

    refs = np.asarray(ctl.tracked_references, dtype=float)
    out = traj.copy()
    col = {n: k for k, n in enumerate(TRAJECTORY_COLUMNS)}
    n = min(len(refs), len(out) - 1)
    out[1:n + 1, col["omega_e_sp"]] = refs[:n, 0]
    out[1:n + 1, col["omega_c_sp"]] = refs[:n, 1]
    return out


def run_paper(params=None, progress: bool = True) -> tuple[list[dict], dict]:
    """Run both MPC variants at the four pairs; returns (JSON rows, trajectories by key)."""
    import gymnasium as gym
    from tqdm import tqdm

    import clutch_gym  # noqa: F401
    from clutch_gym.baselines.mpc import SwitchedMPC
    from clutch_gym.baselines.protocol import compute_time_stats_us
    from clutch_gym.eval.rollout import metrics_with_none, run_episode
    from clutch_gym.scenarios import PAPER_TEMPERATURES

    controllers = [SwitchedMPC(params), SwitchedMPC(params, thermal_tcu=True)]
    jobs = [(c, name) for c in controllers for name in PAPER_TEMPERATURES]
    rows, trajectories = [], {}
    for ctl, name in tqdm(jobs, desc="paper reproduction", unit="run", disable=not progress):
        env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=name, params=params,
                       action_mode=ctl.action_mode, observe_temperature=ctl.observe_temperature)
        traj, info, _ = run_episode(env, ctl, seed=0)
        traj = with_tracked_references(traj, ctl)
        m = metrics_with_none(info["metrics"])
        theta_cm, theta_cs = PAPER_TEMPERATURES[name]
        timing = compute_time_stats_us(ctl)
        rows.append({
            "controller": ctl.name,
            "theta_cm": theta_cm,
            "theta_cs": theta_cs,
            "launch_engaged": m["engagement_time_s"] is not None,
            "launch_time_s": m["engagement_time_s"],
            "upshift_engaged": m["upshift_time_s"] is not None,
            "upshift_time_s": m["upshift_time_s"],
            "min_omega_e_rad_s": m["min_omega_e_rad_s"],
            "jerk_peak_m_s3": m["jerk_peak_m_s3"],
            "constraint_violations": m["constraint_violation_steps"],
            "jerk_rms_m_s3": m["jerk_rms_m_s3"],
            "lurch_rad_s2": m["lurch_rad_s2"],
            "friction_energy_J": m["friction_energy_J"],
            "stalled": m["stalled"],
            "compute_median_us": timing["median_us"],
            "compute_p99_us": timing["p99_us"],
        })
        trajectories[(ctl.name, name)] = traj
    return rows, trajectories


def check_targets(rows: list[dict]) -> list[tuple[str, bool, str]]:
    """The issue's reproduction targets: (description, met, measured)."""
    by = {(r["controller"], f"{r['theta_cm']:.0f}_{r['theta_cs']:.0f}"): r for r in rows}
    cold, warm, hot = (by[("mpc_paper", k)] for k in ("80_80", "275_213", "350_250"))
    out = []

    def within(value, ref, tol):
        return value is not None and abs(value - ref) <= tol * ref

    lt, ut = cold["launch_time_s"], cold["upshift_time_s"]
    def s(v):
        return "not engaged" if v is None else f"{v:.3f} s"

    out.append(("(80,80) launch 2.46 s +-10 %", within(lt, 2.46, 0.10), s(lt)))
    out.append(("(80,80) upshift 1.16 s +-10 %", within(ut, 1.16, 0.10), s(ut)))
    out.append(("(275,213) launch faster than (80,80)",
                warm["launch_time_s"] is not None and lt is not None
                and warm["launch_time_s"] < lt, f"{s(warm['launch_time_s'])} vs {s(lt)}"))
    out.append(("(275,213) upshift within +-5 % of (80,80)",
                ut is not None and within(warm["upshift_time_s"], ut, 0.05),
                f"{s(warm['upshift_time_s'])} vs {s(ut)}"))
    out.append(("(350,250) no launch engagement with the paper MPC",
                not hot["launch_engaged"], f"launch_engaged = {hot['launch_engaged']}"))
    return out


#: What was fitted to the paper's numbers, so that it is read as calibration, not prediction
CALIBRATED = {
    "scenario.launch_lock_time_s": "fitted so the paper MPC launches in 2.46 s at (80, 80)",
    "scenario.upshift_duration_s": "fitted so the paper MPC upshifts in ~1.16 s at (80, 80) "
                                   "and within 5 % at (275, 213)",
    "cushion.expansion_mm_per_K and friction.fade_factor": "chosen with the paper's "
                                                           "outcomes in view (see the "
                                                           "sensitivity table)",
}


def markdown(rows: list[dict]) -> str:
    def fmt(v, digits=2):
        if v is None:
            return "not engaged"
        if isinstance(v, str):
            return v
        return f"{v:.{digits}f}"

    lines = ["# Paper reproduction: launch + 1st-2nd upshift (request at 6 s)", "",
             "Times as the paper measures them: launch from t = 0, upshift from the end of the "
             "opening phase (gear-out) to |slip| < 1 rad/s in 2nd.", "",
             "| controller | theta_cm C | theta_cs C | launch s | paper launch s | upshift s | "
             "paper upshift s | min w_e rad/s | jerk peak m/s^3 | violation steps | "
             "compute median us |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        key = f"{r['theta_cm']:.0f}_{r['theta_cs']:.0f}"
        paper = PAPER_NUMBERS[key] if r["controller"] == "mpc_paper" else {}
        lines.append(
            f"| {r['controller']} | {r['theta_cm']:.0f} | {r['theta_cs']:.0f} | "
            f"{fmt(r['launch_time_s'])} | {fmt(paper.get('launch_time_s')) if paper else '-'}"
            f" | {fmt(r['upshift_time_s'])} | "
            f"{fmt(paper.get('upshift_time_s')) if paper else '-'} | "
            f"{r['min_omega_e_rad_s']:.1f} | {r['jerk_peak_m_s3']:.1f} | "
            f"{r['constraint_violations']} | {r['compute_median_us']:.0f} |")
    lines += ["", "Paper columns: '-' for the temperature-aware variant (beyond the paper); "
              "(144, 110) appears in the paper only in Fig. 4.", "",
              "**The (80, 80) times of the paper MPC are calibrated, not predicted**: "
              + "; ".join(f"{k}: {v}" for k, v in CALIBRATED.items())
              + ". What the model predicts is how the other pairs differ from (80, 80); the "
              "sensitivity table below says how far that holds. Dashed lines in the speed "
              "figures are the references the MPC tracked (15 rad/s overshoot while "
              "slipping), not the env's set-points.", "",
              "## Targets", "", "| target | met | measured |", "|---|---|---|"]
    for desc, met, measured in check_targets(rows):
        lines.append(f"| {desc} | {'yes' if met else 'NO'} | {measured} |")
    return "\n".join(lines) + "\n"


def figures(trajectories: dict, out: Path, params=None) -> list[Path]:
    """The paper-style figures; returns the written paths."""
    from matplotlib.figure import Figure

    from clutch_gym.envs.render import plot_speeds, plot_throwout
    from clutch_gym.eval.rollout import TRAJECTORY_COLUMNS
    from clutch_gym.params import load_params, pack
    from clutch_gym.physics.clutch import clutch_torque
    from clutch_gym.scenarios import PAPER_TEMPERATURES
    from clutch_gym.tcu import nominal_torque

    col = {n: k for k, n in enumerate(TRAJECTORY_COLUMNS)}
    pv = pack(load_params(params))
    written = []

    # Fig. 4: clutch torque characteristic at the temperature pairs
    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.subplots()
    x = np.linspace(4.0, 8.0, 400)
    slip = 50.0
    labels = {"80_80": "Torque 1", "144_110": "Torque 2", "275_213": "Torque 3",
              "350_250": "(350, 250)"}
    for name, (theta_cm, theta_cs) in PAPER_TEMPERATURES.items():
        ax.plot(x, clutch_torque(x, theta_cs, theta_cm, slip, pv),
                label=f"{labels[name]}: theta_cm {theta_cm:.0f} C, theta_cs {theta_cs:.0f} C")
    ax.plot(x, nominal_torque(x, pv), "k--", lw=1, label="TCU model (mu_0, 80 C curve)")
    ax.set_xlabel("throwout bearing position x_to [mm]")
    ax.set_ylabel("clutch torque T_fc [N m]")
    ax.set_title(f"Fig. 4 style: clutch torque (eq. 4) at slip {slip:.0f} rad/s", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    written.append(out / "fig4_clutch_torque.png")
    _save(fig, written[-1])

    for fig_no, name in ((6, "80_80"), (8, "275_213"), (11, "350_250")):
        theta_cm, theta_cs = PAPER_TEMPERATURES[name]
        fig = Figure(figsize=(6.4, 4.4))
        ax = fig.subplots()
        plot_speeds(ax, trajectories[("mpc_paper", name)],
                    f"Fig. {fig_no} style: paper MPC, theta_cm {theta_cm:.0f} C, "
                    f"theta_cs {theta_cs:.0f} C")
        ax.set_xlabel("time [s]")
        fig.tight_layout()
        written.append(out / f"fig{fig_no}_speeds_{name}.png")
        _save(fig, written[-1])

    for fig_no, name in ((7, "80_80"), (9, "275_213")):
        theta_cm, theta_cs = PAPER_TEMPERATURES[name]
        traj = trajectories[("mpc_paper", name)]
        fig = Figure(figsize=(6.4, 4.0))
        plot_throwout(fig.subplots(), traj, f"Fig. {fig_no} style: paper MPC, theta_cm "
                      f"{theta_cm:.0f} C, theta_cs {theta_cs:.0f} C")
        fig.tight_layout()
        written.append(out / f"fig{fig_no}_xto_{name}.png")
        _save(fig, written[-1])

    traj = trajectories[("mpc_paper", "275_213")]
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    t = traj[:, col["time"]]
    ax.plot(t, traj[:, col["vehicle_speed"]] * 3.6, "b-", label="vehicle speed")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("vehicle speed [km/h]", color="b")
    ax2 = ax.twinx()
    ax2.plot(t, traj[:, col["accel"]], "r-", lw=0.9, label="acceleration")
    ax2.set_ylabel("vehicle acceleration [m/s^2]", color="r")
    ax.set_title("Fig. 10 style: paper MPC, theta_cm 275 C, theta_cs 213 C", fontsize=10)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(out / "fig10_vehicle_275_213.png")
    _save(fig, written[-1])

    fig = Figure(figsize=(10, 4.2))
    axes = fig.subplots(1, 2, sharey=True)
    plot_speeds(axes[0], trajectories[("mpc_paper", "350_250")],
                "paper MPC (TCU blind), (350, 250)")
    plot_speeds(axes[1], trajectories[("mpc_thermal", "350_250")],
                "temperature-aware TCU, (350, 250)")
    for ax in axes:
        ax.set_xlabel("time [s]")
    fig.tight_layout()
    written.append(out / "thermal_vs_paper_350_250.png")
    _save(fig, written[-1])
    return written


# ---- sensitivity of the paper's conclusions ------------------------------------------------
def _fade_at_350(params, value):
    fr = params.friction
    temps = list(fr.fade_temperature_C)
    factors = list(fr.fade_factor)
    factors[temps.index(350.0)] = value
    # keep the table monotone: the knots above 350 C cannot fade less than 350 C does
    for k, t in enumerate(temps):
        if t > 350.0:
            factors[k] = min(factors[k], value)
    return params.replace(friction={"fade_factor": tuple(factors)})


#: (parameter, unit, nominal, tested values, how a value enters). "plant": the vehicle the
#: MPC drives (the MPC and its TCU keep the nominal model: the paper's assumptions about the
#: car, not the controller's); "mpc": the controller's own tuning.
SENSITIVITY_PARAMETERS = (
    ("cushion.expansion_mm_per_K", "mm/K", 3.0e-4,
     (0.0, 0.75e-4, 1.5e-4, 2.25e-4, 3.0e-4, 4.5e-4, 6.0e-4, 9.0e-4),
     lambda p, v: p.replace(cushion={"expansion_mm_per_K": v})),
    ("friction.fade_factor at 350 C", "-", 0.35, (0.1, 0.2, 0.35, 0.5, 0.6, 0.7, 0.8, 0.9),
     _fade_at_350),
    ("MPC reference overshoot", "rad/s", 15.0, (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 45.0), None),
    ("vehicle.mass_kg", "kg", 1300.0, (1000.0, 1150.0, 1300.0, 1450.0, 1600.0, 1800.0),
     lambda p, v: p.replace(vehicle={"mass_kg": v})),
    ("vehicle.road_grade_rad", "rad", 0.0, (-0.04, -0.02, 0.0, 0.02, 0.04, 0.06, 0.08),
     lambda p, v: p.replace(vehicle={"road_grade_rad": v})),
    ("mu mismatch: friction.scale (plant mu / TCU mu_0 model)", "-", 1.0,
     (0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3), lambda p, v: p.replace(friction={"scale": v})),
)

CONCLUSIONS = {
    "hot_launch_faster": "the launch at (275, 213) is faster than at (80, 80)",
    "no_engagement_350_250": "the paper MPC does not engage the launch at (350, 250)",
    "upshift_insensitive": "the upshift at (275, 213) is within +-5 % of (80, 80)",
}


def _conclusions(times: dict) -> dict:
    """Which of the paper's conclusions hold for one set of runs {pair: (launch, upshift)}."""
    l80, u80 = times["80_80"]
    l275, u275 = times["275_213"]
    l350, _ = times["350_250"]
    return {
        "hot_launch_faster": l80 is not None and l275 is not None and l275 < l80,
        "no_engagement_350_250": l350 is None,
        "upshift_insensitive": (u80 is not None and u275 is not None
                                and abs(u275 / u80 - 1.0) <= 0.05),
    }


def _holding_interval(values, holds, nominal):
    """(holds_from, holds_to): the run of tested values around the nominal where it holds."""
    order = np.argsort(values)
    v = np.asarray(values, float)[order]
    h = np.asarray(holds, bool)[order]
    k = int(np.argmin(np.abs(v - nominal)))
    if not h[k]:
        return None, None
    lo = hi = k
    while lo > 0 and h[lo - 1]:
        lo -= 1
    while hi < len(v) - 1 and h[hi + 1]:
        hi += 1
    return float(v[lo]), float(v[hi])


def sensitivity(params=None, progress: bool = True) -> list[dict]:
    """The range of each assumed quantity over which each paper conclusion holds.

    For every parameter of :data:`SENSITIVITY_PARAMETERS` the paper MPC runs the launch +
    upshift at (80, 80), (275, 213) and (350, 250) C for every tested value (the others
    nominal); rows ``{"parameter", "unit", "nominal", "range_tested": [lo, hi],
    "conclusion", "statement", "holds_at_nominal", "holds_from", "holds_to", "values",
    "holds"}``: holds_from / holds_to bound the contiguous run of tested values around the
    nominal where the conclusion holds (null if it does not hold there). The outcome between
    two tested values is not known; the grid is in ``values``.
    """
    import gymnasium as gym
    from tqdm import tqdm

    import clutch_gym  # noqa: F401
    from clutch_gym.baselines.mpc import SwitchedMPC
    from clutch_gym.eval.rollout import metrics_with_none, run_episode
    from clutch_gym.params import load_params

    base = load_params(params)
    jobs = [(spec, v) for spec in SENSITIVITY_PARAMETERS for v in spec[3]]
    outcome = {}
    for spec, value in tqdm(jobs, desc="paper sensitivity", unit="value", disable=not progress):
        name, _, _, _, apply = spec
        plant = apply(base, value) if apply else base
        times = {}
        for pair in ("80_80", "275_213", "350_250"):
            ctl = SwitchedMPC(base, overshoot=value) if apply is None else SwitchedMPC(base)
            env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=pair, params=plant)
            _, info, _ = run_episode(env, ctl, seed=0, record=False)
            m = metrics_with_none(info["metrics"])
            times[pair] = (m["engagement_time_s"], m["upshift_time_s"])
        outcome[(name, value)] = _conclusions(times)
    rows = []
    for name, unit, nominal, values, _ in SENSITIVITY_PARAMETERS:
        for key, statement in CONCLUSIONS.items():
            holds = [bool(outcome[(name, v)][key]) for v in values]
            lo, hi = _holding_interval(values, holds, nominal)
            rows.append({"parameter": name, "unit": unit, "nominal": nominal,
                         "range_tested": [float(min(values)), float(max(values))],
                         "conclusion": key, "statement": statement,
                         "holds_at_nominal": bool(holds[list(values).index(nominal)]),
                         "holds_from": lo, "holds_to": hi,
                         "values": [float(v) for v in values], "holds": holds})
    return rows


def sensitivity_markdown(rows: list[dict]) -> str:
    def g(v):
        return "-" if v is None else f"{v:g}"

    lines = ["## Sensitivity of the conclusions", "",
             "Each assumed quantity varied alone (the paper MPC and its TCU keep the nominal "
             "model; the overshoot is the MPC's own). 'holds' is the run of tested values "
             "around the nominal where the conclusion holds; outside it, it fails at the next "
             "tested value (or the range ends).", "",
             "| parameter | nominal | tested | conclusion | holds from | holds to | "
             "holds at (tested values) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        at = ", ".join(f"{v:g}{'' if h else ' (no)'}" for v, h in zip(r["values"], r["holds"],
                                                                      strict=True))
        lines.append(f"| {r['parameter']} [{r['unit']}] | {g(r['nominal'])} | "
                     f"{g(r['range_tested'][0])} .. {g(r['range_tested'][1])} | "
                     f"{r['conclusion']} | {g(r['holds_from'])} | {g(r['holds_to'])} | {at} |")
    return "\n".join(lines) + "\n"


def reproduce(out: str | os.PathLike, params=None, progress: bool = True,
              with_sensitivity: bool = True) -> list[dict]:
    """Run everything and write the JSON, the markdown table and the figures into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows, trajectories = run_paper(params, progress)
    data = {"runs": rows, "calibrated": CALIBRATED}
    md = markdown(rows)
    if with_sensitivity:
        sens = sensitivity(params, progress)
        data["sensitivity"] = sens
        md += "\n" + sensitivity_markdown(sens)
    atomic_write_text(out / "paper_results.json", json.dumps(data, indent=2))
    atomic_write_text(out / "paper_results.md", md)
    figures(trajectories, out, params)
    return rows

"""The sim-to-real loop (issue 13): controllers designed on the nominal simulator drive a
"real car" they do not know, the diagnosis corrects the simulator from those drives, the
controllers are re-designed on the corrected simulator and drive the car again.

    clutch-gym sim2real --out DIR            # the full loop (~11 min on 2 cores)
    clutch-gym sim2real --out DIR --quick    # a small loop for the tests (~2 min)

=============  ===============================================================================
step           what it does
=============  ===============================================================================
real car       :class:`clutch_gym.eval.real_car.RealCar`: the proving ground's truth plant
               (the diagnosis tool's independent generator) with a concealed campaign
               (``real_car.DEFAULT_EFFECTS``: fade 30 C earlier, 25 ms actuator dead time,
               +2 % ECU torque, softer half-shafts), its sensor chain and
               a per-run mass (+-2 %) and grade (+-0.003 rad) a real campaign has
nominal        PPO (``shipped:ppo_launch_upshift_vehicle``), the offset-free MPC and the PI
               controller (in the full run also ``mpc_thermal``), built for the nominal
               parameters (``ClutchParams()``; the PI's gains and the MPCs' weights and
               reference overshoot chosen on the nominal simulator by
               :func:`design_tuning`), drive the
               launch + upshift (the env's ``launch_upshift`` set-points) at each facing /
               cushion temperature pair; each drive is also run in the nominal simulator
               (vehicle fidelity) for comparison; the drives are written as recordings
               (the documented format, the proving ground's logger, with the TCU's torque
               request beside the ECU's torque): ``recordings/nominal``,
               or ``recordings/nominal_outside_range`` for a drive whose logged facing
               temperature left the range the vehicle file's fade table describes (the file
               says nothing about friction there; with the default table, to 600 C, none)
diagnosis      ``clutch_gym.diagnose.pipeline.diagnose`` on ``recordings/nominal``
               (``diagnosis/``: diagnosis.json, report.md, figures, fitted_params.toml;
               the engine's delay and lags from the logged request, ``engine_response``)
re-design      the MPCs and the PI rebuilt from ``fitted_params.toml`` (their models and the
               TCU's torque map, i.e. the TCU recalibrated), their tunings chosen again by
               :func:`design_tuning` on the corrected simulator; PPO fine-tuned from the shipped
               weights on the corrected simulator (vehicle fidelity, the shipped config's
               temperature and vehicle randomisation; ``ppo_finetune/``), then the shipped,
               the fine-tune's best-evaluated and its final policy compared there by
               :func:`design_ppo` (the same rule, :func:`choose_design`): a fine-tune that
               does not beat the shipped policy on its own simulator is not used
corrected      the re-designed controllers drive the same runs (same mass, grade, noise
               seed); recordings in ``recordings/corrected``
oracle         the same re-design on the car's true parameters, as far as the parameter file
               can state them (``real_car.CarEffects.oracle_params``: ``oracle/vehicle.toml``;
               PPO fine-tuned on it the same way, ``oracle/ppo_finetune/``), driving the same
               runs (``recordings/oracle``): the most a perfect diagnosis could give each
               design, so that a corrected design that does not help can be told from a design
               that no diagnosis could help (``--no-oracle`` skips it)
design check   every candidate of each tuning search drives the car
               (:func:`design_agreement`): how well the nominal, the corrected and the
               oracle simulator rank the designs as the car does (Pearson, Spearman), and
               where each simulator's choice ranks on the car; a check of the simulators,
               read by no design
effect costs   the nominal designs on the car with each concealed effect taken out in turn,
               and with none (``effect_costs``): what each effect's physics costs each design
               on the car, which no re-design removes (the car keeps it); beside the oracle's
               gain it tells an effect that hurts from a model error that hurts (skipped with
               the oracle)
report         ``sim2real.json`` (the oracle stage under ``oracle``, apart from ``runs``,
               whose stages stay "nominal" and "corrected"; each tuned controller's design
               search and its check under ``tuning_design[<controller>]``, the PPO choice
               under ``ppo_design``),
               ``sim2real.md`` (tables,
               diagnosis vs truth, discussion),
               ``speeds_<controller>.png`` (real car, nominal vs corrected design),
               ``summary.png``; the diagnosis' own fit figures in ``diagnosis/``
=============  ===============================================================================

Metrics are measured on the real car's truth with the env's definitions
(``real_car.RealCar.drive``): ``launch_engaged`` (|slip| < 1 rad/s in 1st before the
upshift request), ``launch_time_s``, ``upshift_time_s`` (gear-out to engaged in 2nd),
``jerk_rms_m_s3`` (vehicle jerk per control period), ``stalled`` and ``tracking_rmse_rad_s``
(RMS over the drive and both speeds of the error to the env's set-points); beside it
``tracking_rmse_outside_gear_change_rad_s``, the same without the gear change (upshift request
to 2nd gear in, ``real_car.outside_gear_change``), where the gearbox, not the clutch
controller, sets the speeds and which dominates the whole-drive figure.

``--quick`` drives two temperature pairs, fine-tunes PPO for one short rollout (2048 steps:
the plumbing, not a useful fine-tune; ``sim2real.json`` says so under ``finetune``) and skips
nothing else. Results are written to a temporary folder beside DIR that replaces it as a
whole when everything is done; DIR must be new, empty or an earlier sim2real folder.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from clutch_gym.eval import real_car as RC

#: the issue's three (the quick run's) and, in the full run, the paper MPC with the
#: temperature-aware TCU inverse: the one design that reads the fade and cushion model
CONTROLLER_NAMES = ("ppo", "mpc_offset_free", "pi", "mpc_thermal")
QUICK_CONTROLLERS = CONTROLLER_NAMES[:3]
SHIPPED_PPO = "shipped:ppo_launch_upshift_vehicle"
FIDELITY = "vehicle"
FULL_TEMPERATURES = ((80.0, 80.0), (144.0, 110.0), (200.0, 154.3), (275.0, 213.0),
                     (350.0, 250.0))
QUICK_TEMPERATURES = ((80.0, 80.0), (275.0, 213.0))
FULL_FINETUNE_STEPS = 3_000_000
#: evaluations of the fine-tuned policy over its run (the best is a design candidate)
FINETUNE_EVALUATIONS = 6
QUICK_FINETUNE_STEPS = 2048
MASS_TOL = 0.02
#: The design rule's comfort resolution: a candidate may jerk this share more than the
#: reference and still count as jerking no more. Each candidate is judged on one simulated
#: drive per temperature at the nominal mass, while the car's runs differ in mass by
#: MASS_TOL, and the vehicle's jerk (the change of its acceleration, T / (m R)) scales with
#: 1 / m: a difference of jerk RMS inside that spread is not a comfort difference the design
#: can stand on
JERK_RESOLUTION = MASS_TOL
GRADE_TOL = 0.003
STAGES = ("nominal", "corrected", "oracle")
RUN_KEYS = ("controller", "stage", "theta_cm", "launch_engaged", "launch_time_s",
            "upshift_time_s", "jerk_rms_m_s3", "stalled", "tracking_rmse_rad_s")


class Sim2RealError(ValueError):
    """A user error (bad --out, bad arguments): one line, exit status 2."""


# --------------------------------------------------------------------------------------
# Controllers
# --------------------------------------------------------------------------------------


def build_controller(name: str, params, ppo_policy: str = SHIPPED_PPO,
                     tuning: dict | None = None):
    """The controller ``name`` for the parameter set ``params`` (PPO: the policy folder; a
    tuned controller of :data:`TUNED_CONTROLLERS`: its ``tuning``, from
    :func:`design_tuning`, None for the hand-set one)."""
    if name == "ppo":
        from clutch_gym.training.agent import PPOAgent

        agent = PPOAgent.load(ppo_policy, name="ppo")
        return agent
    if tuning is not None:
        return build_tuned(name, params, tuning)
    from clutch_gym.baselines.registry import make

    return make(name, params)


#: the controllers whose design is a few tuning numbers, chosen on each stage's simulator by
#: :func:`design_tuning` (PPO's design is its weights: :func:`design_ppo`)
TUNED_CONTROLLERS = ("pi", "mpc_offset_free", "mpc_thermal")
#: the tuned MPCs (their search: MPC1's and MPC3's weights and the overshoot)
TUNED_MPCS = TUNED_CONTROLLERS[1:]

#: each design search's numbers at these multiples of the hand-set ones, 27 candidates:
#: the PI's (engine loop, slip loop, integral over proportional), the MPCs' (MPC1's and
#: MPC3's input and input-rate weights, the slipping references' overshoot)
DESIGN_FACTORS = (0.5, 1.0, 2.0)
#: sim2real.json / sim2real.md: what each design search varies
SEARCH_SPACE = {
    "pi": "27 gain sets (engine loop, slip loop, integral/proportional at 0.5, 1, 2 x the "
          "hand-set gains)",
    "mpc": "27 tunings (the input and input-rate weights of MPC1, 1st gear slipping, and of "
           "MPC3, 2nd gear slipping, and the slipping references' overshoot, each at 0.5, 1, "
           "2 x the hand-set ones: Tables I and III, {overshoot:g} rad/s)",
}


def tuning_candidates(name: str) -> list[dict]:
    """The tunings :func:`design_tuning` chooses from for controller ``name``; the middle one
    (index 13) is the hand-set one."""
    if name == "pi":
        from clutch_gym.baselines.pi import DEFAULT_GAINS as G

        return [{"engine_gain": G["engine_gain"] * fe,
                 "engine_integral": G["engine_integral"] * fe * fi,
                 "slip_gain": G["slip_gain"] * fs, "slip_integral": G["slip_integral"] * fs * fi}
                for fe in DESIGN_FACTORS for fs in DESIGN_FACTORS for fi in DESIGN_FACTORS]
    if name in TUNED_MPCS:
        from clutch_gym.baselines.mpc import REFERENCE_OVERSHOOT_RAD_S

        return [{"mpc1_weight_factor": f1, "mpc3_weight_factor": f3,
                 "overshoot_rad_s": REFERENCE_OVERSHOOT_RAD_S * fo}
                for f1 in DESIGN_FACTORS for f3 in DESIGN_FACTORS for fo in DESIGN_FACTORS]
    raise _not_tuned(name)


def _not_tuned(name: str) -> ValueError:
    return ValueError(f"{name!r} has no design search; tuned: {', '.join(TUNED_CONTROLLERS)}")


def build_tuned(name: str, params, tuning: dict):
    """Controller ``name`` of :data:`TUNED_CONTROLLERS` for ``params`` with one of
    :func:`tuning_candidates` (the MPCs keep their own hand-set tuning, MPC2 included, and
    scale MPC1's and MPC3's input and input-rate weights)."""
    if name == "pi":
        from clutch_gym.baselines.pi import PISlipController

        return PISlipController(params, **tuning)
    import dataclasses

    from clutch_gym.baselines.mpc import PAPER_TUNING, SwitchedMPC
    from clutch_gym.baselines.mpc_offset_free import OFFSET_FREE_TUNING, OffsetFreeMPC

    if name not in TUNED_MPCS:
        raise _not_tuned(name)
    base = OFFSET_FREE_TUNING if name == "mpc_offset_free" else PAPER_TUNING
    mpcs = {}
    for key, f in (("MPC1", tuning["mpc1_weight_factor"]),
                   ("MPC3", tuning["mpc3_weight_factor"])):
        mpcs[key] = dataclasses.replace(
            base[key], input_weight=tuple(f * w for w in base[key].input_weight),
            input_rate_weight=tuple(f * w for w in base[key].input_rate_weight))
    if name == "mpc_offset_free":
        return OffsetFreeMPC(params, overshoot=tuning["overshoot_rad_s"], tuning=mpcs)
    return SwitchedMPC(params, thermal_tcu=True, overshoot=tuning["overshoot_rad_s"],
                       tuning=mpcs)


def _sim_scores(sims: list[dict]) -> dict:
    """A candidate design's figures over its simulated drives (:func:`sim_drive`)."""
    return {"mean_tracking_rmse_rad_s": float(np.mean([m["tracking_rmse_rad_s"]
                                                       for m in sims])),
            "mean_jerk_rms_m_s3": float(np.mean([m["jerk_rms_m_s3"] for m in sims])),
            "launches_engaged": sum(bool(m["launch_engaged"]) for m in sims),
            "stalls": sum(bool(m["stalled"]) for m in sims)}


def choose_design(rows: list[dict], reference: int, distance=None) -> int:
    """The design rule every re-design here follows: among the candidates (``rows``, each
    :func:`_sim_scores` on one simulator) that stall no more often, engage as many launches
    and jerk no more (mean jerk RMS, to :data:`JERK_RESOLUTION`) than the ``reference``
    design -- tracking is not bought with a stall, an engagement or comfort --, the fewest
    stalls win, then the lowest mean tracking RMSE; ties go to the smallest ``distance(i)``
    (default: the earlier candidate).
    Stalls come first both ways because the tracking figure cannot see them: a stalled drive
    ends at the stall, so a reference that stalls would otherwise keep its place by the
    tracking error of the drives its stall cut short. A launch that does not engage needs no
    such rank: its drive runs on, slipping, and its tracking error counts that."""
    ref = rows[reference]
    for r in rows:
        r["feasible"] = bool(r["stalls"] <= ref["stalls"]
                             and r["launches_engaged"] >= ref["launches_engaged"]
                             and r["mean_jerk_rms_m_s3"]
                             <= ref["mean_jerk_rms_m_s3"] * (1.0 + JERK_RESOLUTION))
    feasible = [i for i, r in enumerate(rows) if r["feasible"]]
    key = distance or (lambda i: i)
    return min(feasible, key=lambda i: (rows[i]["stalls"],
                                        rows[i]["mean_tracking_rmse_rad_s"], key(i)))


def design_tuning(name: str, params, temperatures, progress: bool = False,
                  stage: str = "") -> dict:
    """Controller ``name``'s tuning designed on the simulator with ``params``: what a
    calibration engineer does with a PI or an MPC, whose design is its gains or weights.
    Every candidate of :func:`tuning_candidates` drives the launch + upshift at each
    temperature pair in the simulator (:func:`sim_drive`); the hand-set tuning is the
    reference of :func:`choose_design` (ties: the candidate nearest it). Returns
    ``{"tuning", "chosen", "candidates": [{"tuning", "mean_tracking_rmse_rad_s",
    "mean_jerk_rms_m_s3", "launches_engaged", "stalls", "feasible"}]}``. Nothing of the car
    enters: the simulator, its nominal mass and grade and the env's temperature pairs."""
    from tqdm import tqdm

    rows = []
    cands = tuning_candidates(name)
    for tuning in tqdm(cands, desc=f"sim2real: {name} design {stage}".rstrip(),
                       unit="candidate", disable=not progress, leave=False):
        sims = [sim_drive(build_tuned(name, params, tuning), params, cm, cs)
                for cm, cs in temperatures]
        rows.append({"tuning": tuning, **_sim_scores(sims)})
    hand = len(cands) // 2  # factors (1, 1, 1)

    def distance(i):  # log-factor distance from the hand-set tuning
        return sum(abs(math.log(rows[i]["tuning"][k] / rows[hand]["tuning"][k]))
                   for k in rows[i]["tuning"])

    chosen = choose_design(rows, hand, distance)
    return {"tuning": dict(rows[chosen]["tuning"]), "chosen": chosen, "candidates": rows}


def design_ppo(params, candidates: dict, temperatures, progress: bool = False,
               stage: str = "") -> dict:
    """The PPO policy chosen on the simulator with ``params`` from ``candidates`` (label ->
    policy folder; the first is the reference of :func:`choose_design`, the shipped policy):
    a fine-tune is a candidate design like a PI's gains, kept only if the simulator it was
    tuned on says it stalls less, or as often and tracks better, without engaging fewer
    launches or jerking more. Returns ``{"policy", "label", "chosen", "candidates": [{"label",
    "policy", "mean_tracking_rmse_rad_s", "mean_jerk_rms_m_s3", "launches_engaged",
    "stalls", "feasible"}]}``."""
    from tqdm import tqdm

    from clutch_gym.training.agent import PPOAgent

    rows = []
    for label, policy in tqdm(list(candidates.items()),
                              desc=f"sim2real: PPO choice {stage}".rstrip(),
                              unit="policy", disable=not progress, leave=False):
        agent = PPOAgent.load(policy, name="ppo")
        sims = [sim_drive(agent, params, cm, cs) for cm, cs in temperatures]
        rows.append({"label": label, "policy": str(policy), **_sim_scores(sims)})
    chosen = choose_design(rows, 0)
    return {"policy": rows[chosen]["policy"], "label": rows[chosen]["label"],
            "chosen": chosen, "candidates": rows}


def _design_summary(design: dict) -> dict:
    """sim2real.json's line for one :func:`design_tuning` result: the tuning chosen, its
    simulated error, and how many candidates tracked better than the hand-set tuning and how
    many of those the design could take."""
    rows = design["candidates"]
    hand = rows[len(rows) // 2]["mean_tracking_rmse_rad_s"]
    better = [r for r in rows if r["mean_tracking_rmse_rad_s"] < hand]
    return {"tuning": design["tuning"], "chosen": design["chosen"],
            "sim_mean_tracking_rmse_rad_s": rows[design["chosen"]]["mean_tracking_rmse_rad_s"],
            "better_than_hand_set": len(better),
            "better_and_feasible": sum(r["feasible"] for r in better)}


def design_agreement(name: str, car, plan, designs: dict, tcu_params,
                     progress: bool = False) -> dict:
    """How well each simulator ranks controller ``name``'s candidate designs as the car
    does: every candidate drives the car over ``plan``; Pearson and Spearman correlation
    between the car's mean tracking RMSE and each design simulator's (``designs``: stage ->
    :func:`design_tuning`'s result). A check of the simulators, after the designs were made;
    no design reads it."""
    import scipy.stats
    from tqdm import tqdm

    stages = list(designs)
    cands = designs[stages[0]]["candidates"]
    car_rmse = []
    for row in tqdm(cands, desc=f"sim2real: {name} candidates on the car", unit="candidate",
                    disable=not progress, leave=False):
        ctl = build_tuned(name, tcu_params, row["tuning"])
        car_rmse.append(car_scores(car, plan, ctl, tcu_params)["mean_tracking_rmse_rad_s"])
    out = {"car_mean_tracking_rmse_rad_s": car_rmse, "pearson": {}, "spearman": {},
           "car_rank_of_chosen": {}}
    order = np.argsort(np.argsort(car_rmse))  # 0: the best candidate on the car
    for st in stages:
        sim = [c["mean_tracking_rmse_rad_s"] for c in designs[st]["candidates"]]
        out["pearson"][st] = float(scipy.stats.pearsonr(sim, car_rmse)[0])
        out["spearman"][st] = float(scipy.stats.spearmanr(sim, car_rmse)[0])
        out["car_rank_of_chosen"][st] = int(order[designs[st]["chosen"]]) + 1
    return out


def tuning_block(name: str, designs: dict, car, plan, tcu_params,
                 progress: bool = False) -> dict:
    """sim2real.json's ``tuning_design[name]``: the search, each stage's choice
    (:func:`_design_summary`), every candidate's figures on each simulator and on the car,
    and the simulators' agreement with the car (:func:`design_agreement`)."""
    from clutch_gym.baselines.mpc import REFERENCE_OVERSHOOT_RAD_S

    space = SEARCH_SPACE["pi" if name == "pi" else "mpc"].format(
        overshoot=REFERENCE_OVERSHOOT_RAD_S)
    block = {"procedure": f"design_tuning: {space}; among those that stall no more often, "
                          f"engage as many launches and jerk no more (to "
                          f"{100 * JERK_RESOLUTION:.0f} %) than the hand-set tuning, the "
                          f"fewest stalls, then the lowest mean simulated tracking RMSE",
             "stages": {st: _design_summary(d) for st, d in designs.items()},
             "candidates": [{"tuning": c["tuning"], **{
                 key: {st: d["candidates"][i][field] for st, d in designs.items()}
                 for key, field in (("simulator", "mean_tracking_rmse_rad_s"),
                                    ("simulator_jerk_rms_m_s3", "mean_jerk_rms_m_s3"),
                                    ("feasible", "feasible"))}}
                 for i, c in enumerate(next(iter(designs.values()))["candidates"])]}
    agree = design_agreement(name, car, plan, designs, tcu_params, progress)
    for c, v in zip(block["candidates"], agree.pop("car_mean_tracking_rmse_rad_s"),
                    strict=True):
        c["car_mean_tracking_rmse_rad_s"] = v
    block["agreement"] = agree
    return block


def car_scores(car, plan, controller, tcu_params, name: str = "design_check") -> dict:
    """One design's figures on the car over ``plan`` (the design checks and the effect
    costs: no design reads them): engagements (launches + upshifts), mean tracking RMSE
    (whole drive and outside the gear change), mean jerk RMS, stalls."""
    ms = [car.drive(controller, r["theta_cm"], r["theta_cs"], r["mass_kg"],
                    r["road_grade_rad"], tcu_params=tcu_params, seed=r["seed"],
                    name=name).metrics for r in plan]
    return {"engagements": sum(bool(m["launch_engaged"]) + (m["upshift_time_s"] is not None)
                               for m in ms),
            "drives": len(ms),
            "mean_tracking_rmse_rad_s": float(np.mean([m["tracking_rmse_rad_s"] for m in ms])),
            "mean_tracking_rmse_outside_gear_change_rad_s": float(np.mean(
                [m["tracking_rmse_outside_gear_change_rad_s"] for m in ms])),
            "mean_jerk_rms_m_s3": float(np.mean([m["jerk_rms_m_s3"] for m in ms])),
            "stalls": sum(bool(m["stalled"]) for m in ms)}


def finetune_ppo(fitted_toml: Path, out: Path, steps: int, seed: int, progress: bool) -> Path:
    """Fine-tune the shipped vehicle PPO on the corrected simulator; returns the run folder
    (its ``policy/`` is the fine-tuned policy)."""
    import yaml

    from clutch_gym.training import policy_io
    from clutch_gym.training.train import train

    shipped = policy_io.policy_folder(SHIPPED_PPO)
    meta = json.loads((shipped / "metadata.json").read_text())
    cfg = dict(meta["config"])
    cfg.pop("init_from", None)
    env_kwargs = dict(cfg["env_kwargs"])
    env_kwargs["params"] = str(Path(fitted_toml).resolve())
    env_kwargs["fidelity"] = FIDELITY
    n_envs = 16
    hyper = dict(cfg["hyperparams"])
    hyper["learning_rate"] = "lin_1e-4"     # a fine-tune: a smaller step than from scratch
    hyper["batch_size"] = min(int(hyper["batch_size"]), n_envs * int(hyper["n_steps"]))
    config = {
        "env_id": cfg["env_id"], "seed": seed, "n_envs": n_envs,
        "n_timesteps": int(steps), "init_from": str(shipped), "policy": cfg["policy"],
        "normalize": cfg["normalize"], "env_kwargs": env_kwargs, "hyperparams": hyper,
        # evaluated (on the corrected simulator, the env's two eval pairs) six times over
        # the run; the best by mean return is kept in best/, a candidate of design_ppo
        "eval": {"freq": max(int(steps) // FINETUNE_EVALUATIONS, 1)},
        "checkpoint_freq": 10 ** 12, "torch_threads": 1,
    }
    out.mkdir(parents=True, exist_ok=True)
    path = out / "finetune.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    train(path, out, n_timesteps=int(steps), progress=progress, seed=seed)
    return out


# --------------------------------------------------------------------------------------
# The nominal simulator's drive (for the sim-vs-real comparison)
# --------------------------------------------------------------------------------------


def ppo_candidates(run_dir: Path) -> dict:
    """design_ppo's candidates: the shipped policy (the reference), then a fine-tune run's
    best evaluation (``best/``, where it is not the final policy) and its final policy."""
    cands = {"shipped": SHIPPED_PPO}
    run_dir = Path(run_dir)
    best = run_dir / "best"
    final_steps = json.loads((run_dir / "metadata.json").read_text())["timesteps"]
    if (best / "evaluation.json").is_file() and json.loads(
            (best / "evaluation.json").read_text())["timesteps"] != final_steps:
        cands["fine-tuned, best evaluation"] = str(best)
    cands["fine-tuned, final"] = str(run_dir / "policy")
    return cands


def _tuning(designs: dict, name: str, stage: str) -> dict | None:
    """The tuning ``name`` drives with in ``stage`` (None: not a tuned controller)."""
    return designs[name][stage]["tuning"] if stage in designs.get(name, {}) else None


def sim_drive(controller, params, theta_cm: float, theta_cs: float, seed: int = 0) -> dict:
    """The same launch + upshift in the simulator with ``params`` (vehicle fidelity, its
    nominal mass and grade, no sensor noise): metrics with the real car's definitions."""
    import gymnasium as gym

    import clutch_gym  # noqa: F401
    from clutch_gym.eval.rollout import TRAJECTORY_COLUMNS, run_episode
    from clutch_gym.scenarios import upshift_request_time

    env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=(theta_cm, theta_cs),
                   params=params, fidelity=FIDELITY, action_mode=controller.action_mode,
                   observe_temperature=controller.observe_temperature)
    traj, info, _ = run_episode(env, controller, seed=seed)
    m = info["metrics"]
    request = upshift_request_time(RC.MANOEUVRE, env.unwrapped.params.scenario)
    env.close()

    def none(v):
        return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)

    return {
        "launch_engaged": not math.isnan(m["engagement_time_s"]),
        "launch_time_s": none(m["engagement_time_s"]),
        "upshift_time_s": none(m["upshift_time_s"]),
        "jerk_rms_m_s3": float(m["jerk_rms_m_s3"]),
        "stalled": bool(m["stalled"]),
        "success": bool(m["success"]),
        # the env's trajectory starts with the same five columns as the real car's
        **RC.tracking_metrics(*traj[1:, :5].T, traj[1:, TRAJECTORY_COLUMNS.index("gear")],
                              request),
        "episode_time_s": float(m["episode_time_s"]),
        "trajectory": traj,
    }


# --------------------------------------------------------------------------------------
# Output folder
# --------------------------------------------------------------------------------------


def check_out(out: Path) -> None:
    """DIR must be new, an empty folder or an earlier sim2real folder (replaced whole)."""
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise Sim2RealError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / "sim2real.json").is_file():
        raise Sim2RealError(f"--out {out}: a non-empty folder that is not an earlier sim2real "
                            f"output (no sim2real.json); refusing to replace it")
    parent = out.resolve().parent
    if parent.exists() and not parent.is_dir():
        raise Sim2RealError(f"--out {out}: its parent {parent} is not a folder")


# --------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------


def _runs_plan(temperatures, seed: int):
    """Per temperature pair: a run seed, the car's true mass and grade (tolerances)."""
    from clutch_gym.params import ClutchParams

    m0 = ClutchParams().vehicle.mass_kg
    plan = []
    for i, (cm, cs) in enumerate(temperatures):
        rng = np.random.default_rng([seed, 5, i])
        plan.append({"theta_cm": float(cm), "theta_cs": float(cs), "seed": 1000 * seed + i,
                     "mass_kg": float(m0 * (1.0 + rng.uniform(-MASS_TOL, MASS_TOL))),
                     "road_grade_rad": float(rng.uniform(-GRADE_TOL, GRADE_TOL))})
    return plan


def _run_row(controller: str, stage: str, run: dict, metrics: dict) -> dict:
    row = {"controller": controller, "stage": stage, "theta_cm": run["theta_cm"]}
    for k in RUN_KEYS[3:]:
        row[k] = metrics[k]
    row["tracking_rmse_outside_gear_change_rad_s"] = metrics[
        "tracking_rmse_outside_gear_change_rad_s"]
    row.update(theta_cs=run["theta_cs"], mass_kg=run["mass_kg"],
               road_grade_rad=run["road_grade_rad"], success=metrics["success"],
               episode_time_s=metrics["episode_time_s"])
    return row


def in_described_range(drive, params) -> bool:
    """True when the drive's logged facing temperature stays inside the range the vehicle's
    parameter file describes (``friction.fade_temperature_C``): beyond it the file's fade
    table is extrapolated flat, which no measurement supports, so a drive that heated its
    facings past it cannot be compared with the simulator there."""
    top = params.friction.fade_temperature_C[-1]
    return bool(np.nanmax(drive.columns["theta_cm_C"]) <= top)


def _drive_stage(car, stage, controllers, tcu_params, plan, rec_dir, vehicle_toml, sim_params,
                 progress, excluded_dir=None):
    from tqdm import tqdm

    rows, drives = [], {}
    items = [(c, r) for c in controllers for r in plan]
    for name, run in tqdm(items, desc=f"sim2real: {stage} drives", unit="drive",
                          disable=not progress, leave=False):
        ctl = controllers[name]
        rec_name = f"{stage}_{name}_{int(round(run['theta_cm'])):03d}C"
        drive = car.drive(ctl, run["theta_cm"], run["theta_cs"], run["mass_kg"],
                          run["road_grade_rad"], tcu_params=tcu_params, seed=run["seed"],
                          name=rec_name)
        folder = rec_dir
        if excluded_dir is not None and not in_described_range(drive, sim_params):
            folder = excluded_dir
        RC.write_drive(drive, folder, folder / "vehicle.toml")
        row = _run_row(name, stage, run, drive.metrics)
        sim = sim_drive(ctl, sim_params, run["theta_cm"], run["theta_cs"], seed=run["seed"])
        row["simulator"] = {k: v for k, v in sim.items() if k != "trajectory"}
        row["recording"] = f"recordings/{folder.name}/{rec_name}.csv"
        row["diagnosed"] = folder == rec_dir and stage == "nominal"
        rows.append(row)
        drives[(name, run["theta_cm"])] = (drive, sim["trajectory"])
    return rows, drives


def effect_costs(controllers: dict, effects, plan, params, seed: int,
                 progress: bool) -> dict:
    """What each concealed effect costs each design on the car: the drives of ``plan`` on
    the car with that effect taken out (``"without <name>"``) and with none (``"none"``:
    the proving ground's truth plant as the parameter file describes it), same runs and
    noise seeds. ``{controller: {variant: {"removed", "engagements", "drives",
    "mean_tracking_rmse_rad_s", "mean_tracking_rmse_outside_gear_change_rad_s"}}}``."""
    from tqdm import tqdm

    effects = list(effects)
    variants = {"none": ([], [e["name"] for e in effects])}
    for e in effects:
        variants[f"without {e['name']}"] = ([x for x in effects if x is not e], [e["name"]])
    out: dict = {}
    bar = tqdm(total=len(variants) * len(controllers) * len(plan), unit="drive",
               desc="sim2real: effect costs", disable=not progress, leave=False)
    keys = ("engagements", "drives", "mean_tracking_rmse_rad_s",
            "mean_tracking_rmse_outside_gear_change_rad_s")
    for label, (kept, removed) in variants.items():
        car = RC.RealCar(kept, seed=seed)
        for name, ctl in controllers.items():
            scores = car_scores(car, plan, ctl, params, name="effect_cost")
            bar.update(len(plan))
            out.setdefault(name, {})[label] = {"removed": removed,
                                               **{k: scores[k] for k in keys}}
    bar.close()
    return out


def run_loop(out, quick: bool = False, seed: int = 0, controllers=None,
             finetune_steps: int | None = None, progress: bool = True, plots: bool = True,
             temperatures=None, effects=None, oracle: bool = True) -> dict:
    """The whole loop into ``out`` (see the module docstring); returns sim2real.json's data."""
    from clutch_gym.diagnose.pipeline import diagnose
    from clutch_gym.files import atomic_write_json, atomic_write_text, replace_dir, temporary_dir
    from clutch_gym.params import ClutchParams

    t_start = time.perf_counter()
    out = Path(out)
    check_out(out)
    if controllers is None:
        controllers = QUICK_CONTROLLERS if quick else CONTROLLER_NAMES
    unknown = [c for c in controllers if c not in CONTROLLER_NAMES]
    if unknown or not controllers:
        raise Sim2RealError(f"--controllers: unknown {', '.join(unknown) or '(none given)'}; "
                            f"known: {', '.join(CONTROLLER_NAMES)}")
    temperatures = tuple(temperatures or (QUICK_TEMPERATURES if quick else FULL_TEMPERATURES))
    steps = int(finetune_steps if finetune_steps is not None else (
        QUICK_FINETUNE_STEPS if quick else FULL_FINETUNE_STEPS))
    if steps < 0:
        raise Sim2RealError(f"--finetune-steps must be >= 0, got {steps}")
    tmp = temporary_dir(out)
    try:
        timings = {}
        nominal = ClutchParams()
        effects = RC.DEFAULT_EFFECTS if effects is None else effects
        car = RC.RealCar(effects, seed=seed)
        plan = _runs_plan(temperatures, seed)
        rec_nom = tmp / "recordings" / "nominal"
        rec_out = tmp / "recordings" / "nominal_outside_range"
        rec_cor = tmp / "recordings" / "corrected"
        rec_ora = tmp / "recordings" / "oracle"
        for folder in (rec_nom, rec_out, rec_cor) + ((rec_ora,) if oracle else ()):
            folder.mkdir(parents=True)
            nominal.to_toml(folder / "vehicle.toml")    # the car's data sheet, per set

        # ---- 1. nominal designs on the real car
        t0 = time.perf_counter()
        tuned = {c: {} for c in controllers if c in TUNED_CONTROLLERS}

        def design_stage(stage, params):  # each tuned controller's design on this simulator
            for c in tuned:
                tuned[c][stage] = design_tuning(c, params, temperatures, progress, stage)

        design_stage("nominal", nominal)
        ctl_nom = {c: build_controller(c, nominal, tuning=_tuning(tuned, c, "nominal"))
                   for c in controllers}
        rows_nom, drives_nom = _drive_stage(car, "nominal", ctl_nom, nominal, plan, rec_nom,
                                            rec_nom / "vehicle.toml", nominal, progress,
                                            excluded_dir=rec_out)
        excluded = [r["recording"] for r in rows_nom if not r["diagnosed"]]
        if not any(r["diagnosed"] for r in rows_nom):
            raise Sim2RealError("every nominal drive heated its facings past the parameter "
                                "file's fade table: nothing left to diagnose")
        timings["nominal_drives_s"] = time.perf_counter() - t0

        # ---- 2. diagnosis of the nominal drives
        t0 = time.perf_counter()
        diag_dir = tmp / "diagnosis"
        result = diagnose(rec_nom, diag_dir, progress=progress, plots=plots)
        timings["diagnosis_s"] = time.perf_counter() - t0
        fitted_toml = diag_dir / "fitted_params.toml"
        corrected = ClutchParams.from_toml(fitted_toml)

        # ---- 3. re-design
        t0 = time.perf_counter()
        finetune = {"steps": steps, "from": SHIPPED_PPO, "env": f"ClutchGym/LaunchUpshift-v0, "
                    f"fidelity={FIDELITY}, params=diagnosis/fitted_params.toml, the shipped "
                    f"config's temperature and vehicle randomisation"}
        ppo_policy = SHIPPED_PPO
        ppo_designs = {}
        if "ppo" in controllers and steps > 0:
            run_dir = finetune_ppo(fitted_toml, tmp / "ppo_finetune", steps, seed, progress)
            shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
            ppo_designs["corrected"] = design_ppo(corrected, ppo_candidates(run_dir),
                                                  temperatures, progress, "corrected")
            ppo_policy = ppo_designs["corrected"]["policy"]
            finetune["policy"] = "ppo_finetune/policy"
            finetune["chosen"] = _relative(ppo_policy, tmp)
        finetune["note"] = ("quick mode: one short rollout, the plumbing only, not a useful "
                            "fine-tune" if quick else "full fine-tune")
        if steps == 0:
            finetune["note"] = "skipped (--finetune-steps 0): the corrected PPO is the shipped one"
        design_stage("corrected", corrected)
        ctl_cor = {c: build_controller(c, corrected, ppo_policy,
                                       _tuning(tuned, c, "corrected")) for c in controllers}
        timings["redesign_s"] = time.perf_counter() - t0

        # ---- 4. re-designed controllers on the real car
        t0 = time.perf_counter()
        rows_cor, drives_cor = _drive_stage(car, "corrected", ctl_cor, corrected, plan, rec_cor,
                                            rec_cor / "vehicle.toml", corrected, progress)
        timings["corrected_drives_s"] = time.perf_counter() - t0

        # ---- 5. the same re-design on the car's true parameters (oracle)
        oracle_block, drives_ora, costs = None, {}, None
        if oracle:
            t0 = time.perf_counter()
            oracle_params, not_stated = car.effects.oracle_params(nominal)
            oracle_toml = tmp / "oracle" / "vehicle.toml"
            oracle_toml.parent.mkdir()
            oracle_params.to_toml(oracle_toml)
            ppo_oracle = SHIPPED_PPO
            if "ppo" in controllers and steps > 0:
                run_dir = finetune_ppo(oracle_toml, tmp / "oracle" / "ppo_finetune", steps,
                                       seed, progress)
                shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
                ppo_designs["oracle"] = design_ppo(oracle_params, ppo_candidates(run_dir),
                                                   temperatures, progress, "oracle")
                ppo_oracle = ppo_designs["oracle"]["policy"]
            design_stage("oracle", oracle_params)
            ctl_ora = {c: build_controller(c, oracle_params, ppo_oracle,
                                           _tuning(tuned, c, "oracle")) for c in controllers}
            rows_ora, drives_ora = _drive_stage(car, "oracle", ctl_ora, oracle_params, plan,
                                                rec_ora, rec_ora / "vehicle.toml",
                                                oracle_params, progress)
            oracle_block = {"params": "oracle/vehicle.toml", "not_stated": not_stated,
                            "finetune": "oracle/ppo_finetune/policy"
                            if "oracle" in ppo_designs else None,
                            "ppo_policy": _relative(ppo_oracle, tmp),
                            "runs": rows_ora}
            timings["oracle_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            costs = effect_costs(ctl_nom, effects, plan, nominal, seed, progress)
            timings["effect_costs_s"] = time.perf_counter() - t0
        if ppo_designs:  # every PPO candidate on the car too: was the choice right there?
            t0 = time.perf_counter()
            stage_params = {"corrected": corrected, "oracle": oracle_params if oracle
                            else None}
            for st, d in ppo_designs.items():
                for c in d["candidates"]:
                    c["car"] = car_scores(car, plan, build_controller("ppo", stage_params[st],
                                                                      c["policy"]),
                                          stage_params[st])
            timings["ppo_design_check_s"] = time.perf_counter() - t0
        tuning_design = {}
        if tuned:  # every candidate of each design search on the car too
            t0 = time.perf_counter()
            tuning_design = {c: tuning_block(c, d, car, plan, corrected, progress)
                             for c, d in tuned.items()}
            timings["tuning_design_check_s"] = time.perf_counter() - t0

        data = {
            "truth_effects": car.effects.details(),
            "undiagnosable": list(RC.UNDIAGNOSABLE),
            "diagnosis": {
                "verdict": result["verdict"],
                "accepted": [{"module": a["module"], "family": a["family"],
                              "statement": a.get("statement"),
                              "params": a.get("params")} for a in result["accepted"]],
                "groups": result.get("groups", []),
                "nrmse": result.get("nrmse"),
                "folder": "diagnosis",
                "fitted_params": "diagnosis/fitted_params.toml",
                "recordings": "recordings/nominal",
                "excluded": excluded,
                "excluded_why": "the logged facing temperature left the range the vehicle "
                                "file's fade table describes (friction.fade_temperature_C)",
            },
            "runs": rows_nom + rows_cor,
            "oracle": oracle_block,
            "effect_costs": costs,
            "tuning_design": tuning_design,
            "ppo_design": {
                "procedure": "design_ppo: the shipped policy, the fine-tune's best "
                             "evaluation and its final policy, each driving the launch + "
                             "upshift at every temperature pair on the stage's simulator; "
                             "the rule of design_tuning (choose_design) with the shipped "
                             "policy as the reference",
                "stages": {st: {"chosen": d["label"],
                                "policy": _relative(d["policy"], tmp),
                                "candidates": [{**{k: v for k, v in c.items()
                                                   if k != "policy"},
                                                "policy": _relative(c["policy"], tmp)}
                                               for c in d["candidates"]]}
                           for st, d in ppo_designs.items()},
            } if ppo_designs else None,
            "finetune": finetune,
            "quick": bool(quick),
            "seed": int(seed),
            "fidelity_of_the_simulator": FIDELITY,
            "campaign": {k: v for k, v in car.camp.items()},
            "timings_s": timings,
        }
        data["diagnosis"]["figures"] = sorted(f"diagnosis/{f.name}"
                                              for f in diag_dir.glob("*.png"))
        data["comparison"] = compare(data["runs"], oracle_block["runs"] if oracle_block
                                     else ())
        data["diagnosis"]["input_alignment"] = result.get("input_alignment") or {}
        data["diagnosis"]["engine_response"] = result.get("engine_response") or {}
        data["diagnosis"]["fitted_params_notes"] = result.get("fitted_params_notes") or []
        data["families"] = family_match(data["truth_effects"], data["diagnosis"]["accepted"],
                                        result.get("ranked") or (),
                                        result.get("stand_ins") or (),
                                        data["diagnosis"]["input_alignment"])
        data["diagnosis"]["stand_ins"] = result.get("stand_ins") or []
        timings["total_s"] = time.perf_counter() - t_start
        if plots:
            write_plots(tmp, controllers, plan, drives_nom, drives_cor, data, drives_ora)
        atomic_write_json(tmp / "sim2real.json", _jsonable(data), indent=2)
        atomic_write_text(tmp / "sim2real.md", report_md(data, result, plots))
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return data


def _relative(policy: str, tmp: Path) -> str:
    """A policy as sim2real.json names it: relative to the output folder, or shipped:NAME."""
    try:
        return Path(policy).resolve().relative_to(Path(tmp).resolve()).as_posix()
    except ValueError:
        return str(policy)


# --------------------------------------------------------------------------------------
# Summaries
# --------------------------------------------------------------------------------------


def compare(runs: list[dict], oracle_runs=()) -> dict:
    """Per controller: engagements and mean tracking RMSE, nominal vs corrected design (and,
    given ``oracle_runs``, the design on the car's true parameters)."""
    out = {}
    runs = list(runs) + list(oracle_runs)
    for c in dict.fromkeys(r["controller"] for r in runs):
        per = {}
        for stage in STAGES:
            rs = [r for r in runs if r["controller"] == c and r["stage"] == stage]
            if not rs:
                continue
            per[stage] = {
                "launches_engaged": sum(bool(r["launch_engaged"]) for r in rs),
                "upshifts_engaged": sum(r["upshift_time_s"] is not None for r in rs),
                "stalls": sum(bool(r["stalled"]) for r in rs),
                "drives": len(rs),
                "mean_tracking_rmse_rad_s": float(np.mean([r["tracking_rmse_rad_s"]
                                                           for r in rs])),
                "mean_tracking_rmse_outside_gear_change_rad_s": float(np.mean(
                    [r["tracking_rmse_outside_gear_change_rad_s"] for r in rs])),
                "mean_jerk_rms_m_s3": float(np.mean([r["jerk_rms_m_s3"] for r in rs])),
                "mean_sim_tracking_rmse_rad_s": float(np.mean(
                    [r["simulator"]["tracking_rmse_rad_s"] for r in rs])),
            }
        n, k = per["nominal"], per["corrected"]
        per["engages_at_least_as_often"] = (k["launches_engaged"] + k["upshifts_engaged"]
                                            >= n["launches_engaged"] + n["upshifts_engaged"])
        per["lower_tracking_error"] = (k["mean_tracking_rmse_rad_s"]
                                       < n["mean_tracking_rmse_rad_s"])
        per["lower_tracking_error_outside_gear_change"] = (
            k["mean_tracking_rmse_outside_gear_change_rad_s"]
            < n["mean_tracking_rmse_outside_gear_change_rad_s"])
        if "oracle" in per:
            o = per["oracle"]
            per["oracle_engages_at_least_as_often"] = (
                o["launches_engaged"] + o["upshifts_engaged"]
                >= n["launches_engaged"] + n["upshifts_engaged"])
            per["oracle_lower_tracking_error"] = (o["mean_tracking_rmse_rad_s"]
                                                  < n["mean_tracking_rmse_rad_s"])
        out[c] = per
    return out


def family_match(truth: list[dict], accepted: list[dict], ranked=(), stand_ins=(),
                 alignment=None) -> list[dict]:
    """Each concealed effect: named by the diagnosis (an accepted module of its family, or,
    for the actuator, the input alignment's finding that the bearing follows its logged
    command late, which the diagnosis writes into ``actuator.dead_time_s``)?
    If not, why not: the diagnosis' own reasons for refusing that family's modules (a module
    that passed every test but was withheld as a stand-in for unexplained structure says so
    under ``stand_ins``)."""
    fams = {}
    for a in accepted:
        fams.setdefault(a["family"], []).append(a["module"])
    # the diagnosis' own decision (pipeline._command_delay_to_params), not restated here
    dead = ((alignment or {}).get("x_to_ref_mm") or {}).get("actuator_dead_time_s")
    if dead:
        fams.setdefault("actuator_dynamics", []).append(
            f"input_alignment (actuator dead time {dead * 1e3:.0f} ms in the file)")
    stood = {s["module"]: s for s in stand_ins}
    out = []
    for e in truth:
        row = {"effect": e["name"], "family": e["family"], "named": e["family"] in fams,
               "modules": fams.get(e["family"], [])}
        if not row["named"]:
            why = {}
            for r in ranked:
                if r.get("family") != e["family"]:
                    continue
                m = r["module"]
                if m in stood:
                    why[m] = [f"withheld as a stand-in ({stood[m].get('statement', '')}): "
                              f"{stood[m].get('why', '')}"]
                else:
                    why[m] = list(r.get("reasons") or [
                        "passed its tests but was not selected (a nested or stronger module "
                        "of the family was preferred, or it lost in the greedy selection)"])[:2]
            row["why_not"] = why
        out.append(row)
    return out


def _fmt(v, digits=2):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def report_md(data: dict, result: dict, plots: bool) -> str:
    """sim2real.md: tables, diagnosis vs truth, an honest discussion."""
    lines = ["# Sim-to-real loop", ""]
    quick = "QUICK run (two temperatures, a token PPO fine-tune)." if data["quick"] else ""
    lines += [f"Real car: the proving ground's truth plant with {len(data['truth_effects'])} "
              f"concealed effects; controllers designed on the nominal simulator "
              f"(fidelity={data['fidelity_of_the_simulator']}), re-designed on the simulator "
              f"the diagnosis corrected. {quick}", ""]
    lines += ["## Truth effects (concealed) and what the diagnosis named", "",
              "| effect | family | parameters | named by the diagnosis |", "|---|---|---|---|"]
    for e, f in zip(data["truth_effects"], data["families"], strict=True):
        prm = ", ".join(f"{k} = {_fmt(v, 4)}" for k, v in e["params"].items())
        lines.append(f"| {e['name']} | {e['family']} | {prm} | "
                     f"{', '.join(f['modules']) if f['named'] else 'no'} |")
    why = [f for f in data["families"] if not f["named"]]
    if why:
        lines += ["", "Why the diagnosis did not name an effect (its own reasons for refusing "
                  "the family's modules, from diagnosis.json):", ""]
        for f in why:
            reasons = "; ".join(f"`{m}`: {' / '.join(r)}" for m, r in f["why_not"].items())
            lines.append(f"- {f['effect']} ({f['family']}): {reasons or 'no module fitted'}")
    d = data["diagnosis"]
    lines += ["", f"Diagnosis verdict: **{d['verdict']}**; accepted modules:", ""]
    for a in d["accepted"]:
        lines.append(f"- `{a['module']}` ({a['family']}): {a['statement']}")
    if not d["accepted"]:
        lines.append("- none")
    for g in d.get("groups") or []:
        lines.append(f"- cannot tell apart {', '.join(g['modules'])}: {g.get('experiment', '')}")
    if d.get("excluded"):
        lines += ["", f"Not diagnosed ({d['excluded_why']}): "
                  f"{', '.join(Path(e).stem for e in d['excluded'])}."]
    n = d.get("nrmse") or {}
    if n.get("heldout_before") is not None:
        lines += ["", f"Held-out NRMSE {n['heldout_before']:.4g} -> {n['heldout_after']:.4g} "
                  f"(training {n['train_before']:.4g} -> {n['train_after']:.4g}). Full "
                  f"report: [diagnosis/report.md](diagnosis/report.md)."]
    ora = data.get("oracle")
    lines += ["", "## Real car: nominal vs corrected design"
              + (" (and the oracle: the design on the car's true parameters)" if ora else ""),
              "",
              "| controller | theta_cm C | stage | launch engaged | launch s | upshift s | "
              "jerk rms m/s^3 | stalled | tracking rmse rad/s | outside the gear change | "
              "(simulator: rmse) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    runs = sorted(data["runs"] + (ora["runs"] if ora else []),
                  key=lambda r: (r["controller"], r["theta_cm"], STAGES.index(r["stage"])))
    for r in runs:
        lines.append(f"| {r['controller']} | {r['theta_cm']:.0f} | {r['stage']} | "
                     f"{_fmt(r['launch_engaged'])} | {_fmt(r['launch_time_s'])} | "
                     f"{_fmt(r['upshift_time_s'])} | {_fmt(r['jerk_rms_m_s3'], 1)} | "
                     f"{_fmt(r['stalled'])} | {_fmt(r['tracking_rmse_rad_s'])} | "
                     f"{_fmt(r['tracking_rmse_outside_gear_change_rad_s'])} | "
                     f"{_fmt(r['simulator']['tracking_rmse_rad_s'])} |")
    lines += ["", "Per controller (sums and means over the temperatures):", "",
              "| controller | stage | launches engaged | upshifts engaged | stalls | "
              "mean tracking rmse rad/s | outside the gear change | mean jerk rms | "
              "simulator's mean rmse |",
              "|---|---|---|---|---|---|---|---|---|"]
    for c, per in data["comparison"].items():
        for stage in (st for st in STAGES if st in per):
            s = per[stage]
            lines.append(f"| {c} | {stage} | {s['launches_engaged']}/{s['drives']} | "
                         f"{s['upshifts_engaged']}/{s['drives']} | {s['stalls']} | "
                         f"{s['mean_tracking_rmse_rad_s']:.2f} | "
                         f"{s['mean_tracking_rmse_outside_gear_change_rad_s']:.2f} | "
                         f"{s['mean_jerk_rms_m_s3']:.1f} "
                         f"| {s['mean_sim_tracking_rmse_rad_s']:.2f} |")
    if ora:
        lines += ["", "The oracle's parameter file ([oracle/vehicle.toml](oracle/vehicle.toml)) "
                  "is the nominal one with the concealed campaign written into the fields the "
                  "diagnosis writes; it cannot state: " + "; ".join(ora["not_stated"]) + "."]
    for c, block in (data.get("tuning_design") or {}).items():
        lines += ["", f"## The {c} design on each simulator, and on the car", "",
                  f"Procedure: {block['procedure']}.", "",
                  "| stage | tuning | simulator's mean rmse | rank of this design on the car "
                  f"(of {len(block['candidates'])}) | simulator vs car over all candidates: "
                  "Pearson | Spearman |", "|---|---|---|---|---|---|"]
        ag = block["agreement"]
        for st, d in block["stages"].items():
            tuning = ", ".join(f"{k} {v:.3g}" for k, v in d["tuning"].items())
            lines.append(f"| {st} | {tuning} | {d['sim_mean_tracking_rmse_rad_s']:.2f} | "
                         f"{ag['car_rank_of_chosen'][st]} | {ag['pearson'][st]:.2f} | "
                         f"{ag['spearman'][st]:.2f} |")
        lines += ["", "Candidates that track better than the hand-set tuning on each "
                  "simulator, and of those how many the design may take (no more stalls, as "
                  f"many launches, no more jerk, to {100 * JERK_RESOLUTION:.0f} %, than the "
                  "hand-set tuning): " + "; ".join(
                      f"{st} {d['better_than_hand_set']}, {d['better_and_feasible']}"
                      for st, d in block["stages"].items()) + "."]
    costs = data.get("effect_costs")
    if costs:
        names = list(costs)
        lines += ["", "## What each concealed effect costs the nominal designs", "",
                  "The nominal designs on the car with one concealed effect taken out, and "
                  "with none: mean tracking RMSE rad/s (outside the gear change), engagements "
                  "(launch + upshift). A design gains nothing from a diagnosis of an effect "
                  "whose removal does not lower its error.", "",
                  "| car | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        variants = ["the real car (all effects)"] + list(costs[names[0]])

        def cell(c, v):
            if v == variants[0]:
                n = data["comparison"][c]["nominal"]
                rmse, out_gc = (n["mean_tracking_rmse_rad_s"],
                                n["mean_tracking_rmse_outside_gear_change_rad_s"])
                eng, drives = n["launches_engaged"] + n["upshifts_engaged"], n["drives"]
            else:
                k = costs[c][v]
                rmse, out_gc = (k["mean_tracking_rmse_rad_s"],
                                k["mean_tracking_rmse_outside_gear_change_rad_s"])
                eng, drives = k["engagements"], k["drives"]
            return f"{rmse:.2f} ({out_gc:.2f}), {eng}/{2 * drives}"

        for v in variants:
            lines.append(f"| {v} | " + " | ".join(cell(c, v) for c in names) + " |")
    lines += ["", "## Discussion", ""]
    lines += discussion(data)
    ft = data["finetune"]
    lines += ["", f"PPO fine-tune: {ft['steps']} steps from {ft['from']} on {ft['env']} "
              f"({ft['note']})" + (f"; the corrected design drives with {ft['chosen']} "
                                   f"(design_ppo)" if ft.get("chosen") else "") + "."]
    if plots:
        lines += ["", "## Figures", ""]
        for c in data["comparison"]:
            lines.append(f"- real car speeds, nominal vs corrected design: "
                         f"[speeds_{c}.png](speeds_{c}.png)")
        lines.append("- per-controller summary: [summary.png](summary.png)")
        figs = data["diagnosis"].get("figures") or []
        lines.append("- the diagnosis' fit (residuals, before/after, mismatch map): "
                     "[diagnosis/report.md](diagnosis/report.md)"
                     + (" (" + ", ".join(f"[{f}]({f})" for f in figs) + ")" if figs else ""))
    t = data["timings_s"]
    lines += ["", "Runtime: " + ", ".join(f"{k} {v:.0f} s" for k, v in t.items()), ""]
    return "\n".join(lines)


def discussion(data: dict) -> list[str]:
    """Say, per controller, whether the corrected design helped and, where not, why."""
    out = []
    fams = {f["family"]: f for f in data["families"]}
    missed = [f["effect"] for f in data["families"] if not f["named"]]
    if missed:
        out.append(f"- The diagnosis did not name {', '.join(missed)} (its reasons above); the "
                   f"corrected simulator lacks {'it' if len(missed) == 1 else 'them'}, so no "
                   f"re-design could compensate {'it' if len(missed) == 1 else 'them'}.")
    for sentence in data.get("undiagnosable") or ():
        out.append(f"- Not in any diagnosis: {sentence}.")
    engine = data["diagnosis"].get("engine_response") or {}
    if engine.get("identified"):
        out.append(f"- Not a concealed effect, but a difference every car here has: "
                   f"{RC.ENGINE_DIFFERENCE}. The recordings log the TCU's torque request "
                   f"beside the ECU's torque, and the diagnosis found that {engine['statement']}"
                   + ("; the corrected file carries it." if engine["written"] else
                      f"; the file's timing lies within its intervals or "
                      f"{1e3 * engine['negligible_s']:.0f} ms of it, so the corrected file "
                      f"keeps that."))
    runs = data["runs"]
    for c, per in data["comparison"].items():
        n, k = per["nominal"], per["corrected"]
        verdict = ("helped" if per["engages_at_least_as_often"] and per["lower_tracking_error"]
                   else "did not help")
        out.append(f"- **{c}**: the corrected design {verdict}: engagements "
                   f"{n['launches_engaged'] + n['upshifts_engaged']} -> "
                   f"{k['launches_engaged'] + k['upshifts_engaged']} of "
                   f"{2 * n['drives']}, mean tracking RMSE {n['mean_tracking_rmse_rad_s']:.2f}"
                   f" -> {k['mean_tracking_rmse_rad_s']:.2f} rad/s on the car; on its own "
                   f"simulator {n['mean_sim_tracking_rmse_rad_s']:.2f} (nominal) -> "
                   f"{k['mean_sim_tracking_rmse_rad_s']:.2f} (corrected).")
        pairs = {}
        for r in runs:
            if r["controller"] == c:
                pairs.setdefault(r["theta_cm"], {})[r["stage"]] = r
        same = all(p.get("nominal", {}).get("tracking_rmse_rad_s")
                   == p.get("corrected", {}).get("tracking_rmse_rad_s") for p in pairs.values())
        if c in ("mpc_offset_free", "pi"):
            out.append(f"  {c} reads the parameters through its rigid 2-state model (inertias, "
                       f"engine gain, road load) and the TCU's temperature-blind torque map "
                       f"(kiss point, cushion); fade, dead time and shaft compliance are not in "
                       f"that model (its disturbance estimate or integral action absorbs "
                       f"them).")
        elif c == "mpc_thermal":
            out.append("  mpc_thermal inverts the temperature-aware torque map at the TCU's "
                       "temperature estimate: a fitted fade or cushion change reaches its "
                       "clutch command directly, a drive shaft or a dead time does not.")
        elif data["quick"]:
            out.append("  (quick run: the PPO fine-tune is a token one; its change says "
                       "nothing about fine-tuning.)")
        else:
            ppd = (data.get("ppo_design") or {}).get("stages", {}).get("corrected")
            if ppd and ppd["chosen"] == "shipped":
                out.append("  The corrected simulator kept the shipped policy (below), so the "
                           "corrected drives are the nominal ones: the fine-tune bought its "
                           "tracking there with what the design rule does not let it trade.")
            else:
                out.append("  PPO is the one design that learns the corrected simulator's "
                           "dynamics (the drive shaft included); where its simulator score "
                           "improves but the car's does not, the fine-tune fitted a simulator "
                           "that still differs from the car (the effects not named), and a "
                           "fine-tune's own spread (another seed, another budget) is of the "
                           "same size.")
            if ppd:
                cands = "; ".join(
                    f"{r['label']} {r['mean_tracking_rmse_rad_s']:.2f} rad/s, "
                    f"{r['launches_engaged']} launches, {r['stalls']} stalls, jerk "
                    f"{r['mean_jerk_rms_m_s3']:.2f}"
                    + ("" if r["feasible"] else " (refused)") for r in ppd["candidates"])
                car = "; ".join(
                    f"{r['label']} {r['car']['mean_tracking_rmse_rad_s']:.2f} rad/s, "
                    f"{r['car']['engagements']}/{2 * r['car']['drives']} engagements, jerk "
                    f"{r['car']['mean_jerk_rms_m_s3']:.2f}"
                    for r in ppd["candidates"] if "car" in r)
                out.append(f"  The fine-tune is a candidate design, kept only if the corrected "
                           f"simulator says it stalls less, or as often and tracks better, "
                           f"without engaging fewer launches or jerking more (to "
                           f"{100 * JERK_RESOLUTION:.0f} %) than the shipped policy "
                           f"(design_ppo): {cands}; chosen: {ppd['chosen']}."
                           + (f" The same candidates on the car (a check no design reads): "
                              f"{car}." if car else ""))
        block = (data.get("tuning_design") or {}).get(c)
        if block:
            ag, st = block["agreement"], block["stages"]
            out.append(f"  Its {'gains are' if c == 'pi' else 'weights and overshoot are'} its "
                       f"design, chosen on each simulator (design_tuning); of the "
                       f"{len(block['candidates'])} candidates the nominal simulator's choice "
                       f"ranks {ag['car_rank_of_chosen']['nominal']} on the car, the corrected "
                       f"one's {ag['car_rank_of_chosen']['corrected']}. Over all candidates the "
                       f"corrected simulator's tracking error correlates with the car's at "
                       f"Pearson {ag['pearson']['corrected']:.2f} (Spearman "
                       f"{ag['spearman']['corrected']:.2f}), the nominal one's at "
                       f"{ag['pearson']['nominal']:.2f} ({ag['spearman']['nominal']:.2f})"
                       + (f", the oracle's at {ag['pearson']['oracle']:.2f} "
                          f"({ag['spearman']['oracle']:.2f})" if "oracle" in st else "")
                       + ": how far each simulator can be trusted to choose a design.")
        if same and c != "ppo":
            out.append("  The drives are identical: the accepted modules change nothing this "
                       "design reads, so the re-designed controller is the nominal one.")
        if "oracle" in per:
            o = per["oracle"]
            if c == "ppo" and data["quick"]:
                gap = "(a token fine-tune as well)"
            elif per["oracle_lower_tracking_error"]:
                gap = ("against the nominal design the oracle lowers it: the corrected "
                       "design's shortfall is the diagnosis' (what it did not name or sized "
                       "wrong)" if not per["lower_tracking_error"] else
                       "against the nominal design the oracle lowers it too")
            elif per["lower_tracking_error"]:
                gap = ("against the nominal design the oracle does not lower it: its "
                       "simulator, the car's parameters as far as the file states them, chose "
                       "otherwise than the corrected one, and its choice does not track better "
                       "on the car")
            else:
                gap = ("against the nominal design the oracle does not lower it either: a "
                       "better diagnosis alone would not lower this design's tracking error "
                       "on the car")
            out.append(f"  Designed on the car's true parameters (oracle): engagements "
                       f"{o['launches_engaged'] + o['upshifts_engaged']} of {2 * o['drives']}, "
                       f"mean tracking RMSE {o['mean_tracking_rmse_rad_s']:.2f} rad/s "
                       f"(outside the gear change "
                       f"{o['mean_tracking_rmse_outside_gear_change_rad_s']:.2f}); {gap}.")
    for c, per_variant in (data.get("effect_costs") or {}).items():
        real = data["comparison"][c]["nominal"]["mean_tracking_rmse_rad_s"]
        singles = {k: v for k, v in per_variant.items() if k != "none"}
        parts = ", ".join(f"{k[len('without '):]} {real - v['mean_tracking_rmse_rad_s']:+.2f}"
                          for k, v in singles.items())
        out.append(f"- What each concealed effect costs the nominal {c} on the car (its "
                   f"tracking RMSE there {real:.2f} rad/s, less the same without the effect; "
                   f"negative: the effect makes tracking easier): {parts}; all of them "
                   f"{real - per_variant['none']['mean_tracking_rmse_rad_s']:+.2f}. "
                   f"That is what the effects' physics does to this design, not what a model "
                   f"error costs it: the car keeps its effects whatever the design knows"
                   + (f"; the oracle, which knows all of them, wins back "
                      f"{real - data['comparison'][c]['oracle']['mean_tracking_rmse_rad_s']:+.2f}"
                      f" rad/s" if "oracle" in data["comparison"][c] else "") + ".")
    hot = [r for r in runs if r["stage"] == "nominal" and not r["launch_engaged"]]
    if hot:
        temps = sorted({r["theta_cm"] for r in hot})
        out.append(f"- No design engaged the launch at {', '.join(f'{t:.0f}' for t in temps)} "
                   f"C: with the fade 30 C earlier the car's friction is at the table's floor "
                   f"(0.10 x) from 339 C, so the clutch cannot carry the launch torque whatever "
                   f"the controller asks; the facings then heat further while slipping.")
    if "actuator_dynamics" in fams and not fams["actuator_dynamics"]["named"]:
        out.append("- The 25 ms dead time sits between the logged command and the bearing; "
                   "the diagnosis replays the clutch from the logged bearing position (x_to_mm), "
                   "downstream of it, so it shows only in the command-to-position channel.")
    return out


def write_plots(folder: Path, controllers, plan, drives_nom, drives_cor, data,
                drives_ora=None) -> None:
    from matplotlib.figure import Figure

    from clutch_gym.files import atomic_savefig

    for c in controllers:
        fig = Figure(figsize=(3.2 * len(plan) + 1, 5.5), dpi=100)
        axes = fig.subplots(2, len(plan), sharex=True, squeeze=False)
        for j, run in enumerate(plan):
            key = (c, run["theta_cm"])
            (dn, simn), (dc, _) = drives_nom[key], drives_cor[key]
            for row, idx, label in ((0, 1, "omega_e"), (1, 2, "omega_c")):
                ax = axes[row, j]
                ax.plot(dn.trajectory[:, 0], dn.trajectory[:, idx], color="tab:red", lw=1.0,
                        label="real car, nominal design")
                ax.plot(dc.trajectory[:, 0], dc.trajectory[:, idx], color="tab:blue", lw=1.0,
                        label="real car, corrected design")
                if drives_ora:
                    do = drives_ora[key][0]
                    ax.plot(do.trajectory[:, 0], do.trajectory[:, idx], color="tab:green",
                            lw=0.8, label="real car, oracle design")
                ax.plot(simn[:, 0], simn[:, idx], color="0.5", lw=0.8, ls="--",
                        label="nominal simulator, nominal design")
                ax.plot(dn.trajectory[:, 0], dn.trajectory[:, idx + 2], color="k", lw=0.6,
                        ls=":", label="set-point")
                ax.set_ylabel(f"{label} [rad/s]", fontsize=8)
                ax.tick_params(labelsize=7)
                if row == 0:
                    ax.set_title(f"theta_cm = {run['theta_cm']:.0f} C", fontsize=9)
                else:
                    ax.set_xlabel("t [s]", fontsize=8)
        axes[0, 0].legend(fontsize=6, loc="lower right")
        fig.suptitle(f"{c}: speeds on the real car, before / after the re-design"
                     + (" (green: designed on the car's true parameters)" if drives_ora else ""),
                     fontsize=10)
        fig.tight_layout()
        atomic_savefig(fig, folder / f"speeds_{c}.png")
    fig = Figure(figsize=(9, 3.5), dpi=100)
    ax_r, ax_e = fig.subplots(1, 2)
    names = list(data["comparison"])
    x = np.arange(len(names))
    stages = [(st, col) for st, col in zip(STAGES, ("tab:red", "tab:blue", "tab:green"),
                                           strict=True)
              if all(st in data["comparison"][c] for c in names)]
    width = 0.8 / len(stages)
    for j, (stage, color) in enumerate(stages):
        off = (j - (len(stages) - 1) / 2) * width
        ax_r.bar(x + off, [data["comparison"][c][stage]["mean_tracking_rmse_rad_s"]
                           for c in names], width, color=color, label=stage)
        ax_e.bar(x + off, [data["comparison"][c][stage]["launches_engaged"]
                           + data["comparison"][c][stage]["upshifts_engaged"] for c in names],
                 width, color=color, label=stage)
    for ax, title in ((ax_r, "mean tracking RMSE [rad/s]"),
                      (ax_e, "engagements (launch + upshift)")):
        ax.set_xticks(x, names, fontsize=8)
        ax.set_title(title, fontsize=9)
    ax_r.legend(fontsize=7)
    fig.tight_layout()
    atomic_savefig(fig, folder / "summary.png")


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return None if math.isnan(v) or math.isinf(v) else v
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from clutch_gym.cli import Parser

    p = Parser(prog="clutch-gym sim2real", description="the sim-to-real loop: drive a "
               "concealed real car with controllers designed on the nominal simulator, "
               "diagnose, re-design, drive again; sim2real.json / .md and plots in --out")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output folder (new, empty or an earlier sim2real folder; replaced "
                        "as a whole)")
    p.add_argument("--quick", action="store_true",
                   help="two temperatures and a token PPO fine-tune (for the tests, ~1 min)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument("--controllers", nargs="+", default=None, metavar="NAME",
                   help=f"subset of {', '.join(CONTROLLER_NAMES)} (default all; --quick: "
                        f"{', '.join(QUICK_CONTROLLERS)})")
    p.add_argument("--finetune-steps", type=int, default=None, metavar="N",
                   help=f"PPO fine-tune timesteps (default {FULL_FINETUNE_STEPS}, quick "
                        f"{QUICK_FINETUNE_STEPS}; 0 skips it)")
    p.add_argument("--no-oracle", action="store_true",
                   help="skip the oracle stage (the re-design on the car's true parameters) "
                        "and the effect costs")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def main(argv=None) -> int:
    from clutch_gym.cli import user_error_classes, user_error_message

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        data = run_loop(args.out, quick=args.quick, seed=args.seed,
                        controllers=tuple(args.controllers) if args.controllers else None,
                        finetune_steps=args.finetune_steps, progress=not args.quiet,
                        plots=not args.no_plots, oracle=not args.no_oracle)
    except (Sim2RealError, *user_error_classes()) as exc:
        print(f"clutch-gym sim2real: {user_error_message(exc, argv)}", file=sys.stderr)
        return 2
    d = data["diagnosis"]
    print(f"diagnosis: {d['verdict']}; accepted "
          f"{', '.join(a['module'] for a in d['accepted']) or 'none'}")
    for c, per in data["comparison"].items():
        n, k = per["nominal"], per["corrected"]
        print(f"{c:>16}: engaged {n['launches_engaged'] + n['upshifts_engaged']} -> "
              f"{k['launches_engaged'] + k['upshifts_engaged']} of {2 * n['drives']}, "
              f"tracking rmse {n['mean_tracking_rmse_rad_s']:.2f} -> "
              f"{k['mean_tracking_rmse_rad_s']:.2f} rad/s"
              + (f" (oracle {per['oracle']['mean_tracking_rmse_rad_s']:.2f})"
                 if "oracle" in per else ""))
    print(f"wrote {args.out}/sim2real.json, sim2real.md and figures "
          f"({data['timings_s']['total_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

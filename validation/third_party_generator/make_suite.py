"""Write the indep3 suite: 31 cases of 10 recordings each, answer keys, suite.json, and the
sanity checks (sanity.json).  The original 30 cases are simulated as one batch, each case
appended later in a batch of its own (``gen.cases.batch_of``).

    python make_suite.py [OUT_DIR] [--replica R]     (default ./suite, replica 0)

Replica R > 0 keeps every case's frozen effect and size and draws its campaign on new seeds
(``gen.cases.case_seed``): a check of the diagnosis on campaigns nothing was read from."""
from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from gen.campaign import (PREROLL, draw_campaign, effect_to_noise, log_campaign,  # noqa: E402
                          noise_description, simulate_batched, write_recordings)
from gen.cases import CASES, batch_of, case_id, case_seed, omit_temps, omit_x  # noqa: E402
from gen.effects import CATALOGUE  # noqa: E402
from gen.nominal import Nominal  # noqa: E402
from gen.sensors import PERIOD  # noqa: E402


def gains(camp, effs):
    ge, gc = np.ones(camp["n"]), np.ones(camp["n"])
    for e, s in effs:
        p = e.params(s)
        ge, gc = ge * p.get("gain_e", 1.0), gc * p.get("gain_c", 1.0)
    return ge, gc


def run_checks(camp, runs):
    """Per-run sanity: lock-up, no stall, upshift into 2nd; timing summary."""
    out = {}
    for j, (cols, _clean, _noise, tr) in enumerate(runs):
        man = "launch" if camp["veh"]["man"][j] == 0 else "upshift"
        t = cols["t_s"]
        locked = tr["locked"] > 0.5
        end_locked = bool(locked[-int(0.5 / PERIOD):].all())
        end_slip = float(abs(tr["we_true"][-1] - tr["wc_true"][-1]))
        min_we = float(tr["we_true"].min())
        gear_end = int(tr["gear"][-1])
        # time of the final lock-up (start of the last locked stretch)
        unl = np.nonzero(~locked)[0]
        t_lock = float(t[unl[-1] + 1]) if len(unl) and unl[-1] + 1 < len(t) else float("nan")
        if man == "launch":
            t0 = camp["drv"]["t_go"][j] - PREROLL
            ok = end_locked and end_slip < 2.0 and min_we > 70.0
        else:
            t0 = camp["drv"]["t_req"][j] - PREROLL
            ok = end_locked and end_slip < 2.0 and min_we > 70.0 and gear_end == 2 \
                and bool((tr["gear"] == 0).any())
        out[camp["stems"][j]] = dict(manoeuvre=man, ok=bool(ok), end_locked=end_locked,
                                     end_slip_rad_s=round(end_slip, 3),
                                     min_engine_speed_rad_s=round(min_we, 1),
                                     final_gear=gear_end,
                                     engagement_time_s=round(t_lock - t0, 3),
                                     duration_s=round(float(t[-1] - t[0]), 2))
    return out


def main(out_dir: Path, replica: int = 0):
    t_start = time.time()
    nom = Nominal()
    camps = [draw_campaign(case_seed(i, replica), nom) for i in range(len(CASES))]
    jobs, where, batches = [], [], []
    for i, (name, kind, _tgt, size) in enumerate(CASES):
        effs = [] if name is None else [(CATALOGUE[name], size)]
        where.append(len(jobs))
        jobs.append((camps[i], effs))
        batches.append(batch_of(i))
        if effs:
            jobs.append((camps[i], []))       # the same campaign without the effect
            batches.append(batch_of(i))
    print(f"simulating {sum(c['n'] for c, _ in jobs)} runs in {len(set(batches))} batches ...",
          flush=True)
    recs = simulate_batched(nom, jobs, batches)
    print(f"  {time.time() - t_start:.0f} s", flush=True)
    logs = [log_campaign(c, r, *gains(c, e)) for (c, e), r in zip(jobs, recs)]

    if out_dir.exists():
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True)
    suite, table, sanity = [], [], {}
    from clutch_gym.recordings import read_folder
    for i, (name, kind, _tgt, size) in enumerate(CASES):
        cid, camp = case_id(i), camps[i]
        k = where[i]
        runs = logs[k]
        if name is None:
            e2n, sigma = 0.0, effect_to_noise(runs, runs)[1]
            effects = []
        else:
            e2n, sigma = effect_to_noise(runs, logs[k + 1])
            eff = CATALOGUE[name]
            params = {"size_name": eff.size_name, "size_unit": eff.size_unit}
            params.update(eff.params(size))
            effects = [{"name": eff.name, "family": eff.family, "in_library": eff.in_library,
                        "size": float(size), "form": eff.form, "params": params,
                        "effect_to_noise": round(e2n, 3)}]
        folder = out_dir / cid / "recordings"
        dropped = write_recordings(folder, camp, runs, nom, omit_x(i), omit_temps(i))
        nuisance = {}
        for j, stem in enumerate(camp["stems"]):
            cols, _c, _n, tr = runs[j]
            nuisance[stem] = {
                "mass_kg": round(float(camp["veh"]["mass"][j]), 3),
                "road_grade_rad": round(float(camp["veh"]["grade"][j]), 6),
                "theta_cm0_C": round(float(tr["thcm_true"][0]), 2),
                "theta_cm0_sidecar_C": float(camp["th_est"][j]),
                "theta_a_C": round(float(camp["veh"]["tha"][j]), 2),
                "manoeuvre": "launch" if camp["veh"]["man"][j] == 0 else "upshift"}
        key = {"generator": "indep3", "replica": replica, "seed": int(camp["seed"]),
               "tolerances": True,
               "ecu_torque_gain": round(camp["gain"], 6), "effects": effects,
               "total_effect_to_noise": round(e2n, 3), "noise": noise_description(sigma),
               "nuisance": nuisance, "columns_omitted": dropped,
               "note": "true torque = ecu_torque_gain x logged T_e_Nm (and the effect, if "
                       "any); mass_kg excludes a concealed payload; theta_cm0_C is the true "
                       "facing temperature at the first sample (the sidecar's is noisy, "
                       "theta_cm0_sidecar_C)"}
        (out_dir / cid / "answer_key.json").write_text(json.dumps(key, indent=1))
        suite.append({"case_id": cid, "kind": kind, "dir": f"{cid}/recordings"})
        # ---- sanity
        checks = run_checks(camp, runs)
        recs_read, others = read_folder(folder)
        sanity[cid] = {"runs": checks, "all_ok": all(c["ok"] for c in checks.values()),
                       "loaded": len(recs_read), "other_files": sorted(p.name for p in others),
                       "theta_cm0_range_C": [round(min(r[3]["thcm_true"][0] for r in runs), 1),
                                             round(max(r[3]["thcm_true"][0] for r in runs), 1)]}
        table.append((cid, kind, effects[0]["family"] if effects else "-",
                      name or "-", size, round(e2n, 2), sanity[cid]["all_ok"],
                      ",".join(dropped) or "-"))
        print(f"{cid} {kind:15s} {name or '-':30s} e2n {e2n:6.2f} ok {sanity[cid]['all_ok']} "
              f"loaded {len(recs_read)} omitted {dropped}", flush=True)
    (out_dir / "suite.json").write_text(json.dumps(suite, indent=1))
    nulls = [c for c, (n, *_r) in zip(suite, CASES) if n is None]
    th = [v for c in nulls for v in sanity[c["case_id"]]["theta_cm0_range_C"]]
    summary = {"all_runs_ok": all(s["all_ok"] for s in sanity.values()),
               "all_loaded": all(s["loaded"] == 10 for s in sanity.values()),
               "null_theta_cm0_range_C": [min(th), max(th)],
               "e2n_single": [t[5] for t in table if t[1] == "single"],
               "e2n_out_of_library": [t[5] for t in table if t[1] == "out_of_library"],
               "replica": replica, "wall_s": round(time.time() - t_start, 1)}
    (out_dir / "sanity.json").write_text(json.dumps({"summary": summary, "cases": sanity},
                                                    indent=1))
    (out_dir / "case_table.json").write_text(json.dumps(
        [dict(zip(("case_id", "kind", "family", "effect", "size", "effect_to_noise", "sanity_ok",
                   "omitted_columns"), t)) for t in table], indent=1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="write the indep3 suite")
    parser.add_argument("out_dir", nargs="?", type=Path, default=HERE / "suite")
    parser.add_argument("--replica", type=int, default=0,
                        help="0: the frozen suite; R > 0: the same cases on new campaign seeds")
    args = parser.parse_args()
    if args.replica < 0:
        parser.error("--replica must be >= 0")
    main(args.out_dir, args.replica)

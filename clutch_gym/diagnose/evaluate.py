"""The diagnosis tool scored on a fixed-seed suite of concealed-effect recordings.

``clutch-gym evaluate-diagnosis --out DIR`` generates every case of :data:`SUITE` with
:func:`clutch_gym.diagnose.synth.synthesize` (its seeds are :data:`EVALUATION_SEEDS`; the
thresholds in :mod:`.thresholds` were frozen before the suite was first scored, on cases
made with :data:`DEVELOPMENT_SEEDS`), runs :func:`clutch_gym.diagnose.diagnose` on each with
the answer key out of its sight, and scores the outputs:

=====================================  ====================================================
metric                                 definition (target, mismatch_tool.md §6.3)
=====================================  ====================================================
detection_rate                         effect cases with effect_to_noise >= 3 whose verdict
                                       is "unexplained" or that accept a module beyond the
                                       campaign's ECU bias (>= 95 %)
false_alarm_rate                       null cases (tolerances and the campaign ECU bias
                                       only) whose verdict is "unexplained" or that accept
                                       any family but engine_torque_error (<= 5 %)
ecu_gain_error_median                  |engine gain named - campaign ECU gain|, cases
                                       without a concealed engine effect
family_first_rate                      single in-library effect, effect_to_noise >= 3: the
                                       first accepted module's family (or the best-ranked
                                       one when none is accepted; the campaign's ECU bias,
                                       engine_torque_error, does not count when the truth is
                                       another family) is the truth's (>= 80 %)
family_first_or_group_rate             ... or the truth is in the indistinguishable group the
                                       tool reported together with its first family
family_top3_rate                       ... among the first three distinct families (>= 95 %)
out_of_library_unexplained_rate        out-of-library effects with verdict "unexplained"
                                       and no in-library module accepted beside it (>= 70 %)
parameter_error_median                 relative error of the parameters that mean the same
                                       in truth and library (sensor gain, engine gain,
                                       offset and delay, mass, grade)
heldout_nrmse_reduction_median         1 - heldout_after / heldout_before, single in-library
                                       effects with effect_to_noise >= 5, in the fit's own
                                       windowed replay (re-anchored every window)
heldout_free_nrmse_reduction_median    the same with the held-out recordings run free from
                                       the first sample to the last (the simulator as its
                                       user runs it; effect_to_noise is measured so) (>= 30 %)
heldout_degradations                   cases where an accepted module made the held-out
                                       NRMSE worse by > 2 %, windowed or run free (0)
two_effect_both_found_rate             both families accepted, two-effect cases
collinear_reported_rate                near-collinear pairs: both families accepted or
                                       reported as indistinguishable
runtime_median_s                       diagnosis wall time per case (10 recordings)
errors                                 cases whose diagnosis raised (verdict "error", a
                                       failure in every rate: a miss, on a null a false
                                       alarm; traceback in the case's diagnosis_error.txt)
=====================================  ====================================================

The 30 % target is judged on the free-run NRMSE, the footing ``effect_to_noise`` is measured
on (and the simulation error system identification validates with). The windowed replay
starts every window from the logged speeds, so an effect that acts by integration over
seconds hardly shows in it: a payload of 42x noise (proving ground, case pg38) is fitted by
the right module and cuts the free-run held-out NRMSE by 46 %, the windowed one by 1 %; with
noise at the residual floor the windowed reduction of a perfect model is capped near
1 - 1 / sqrt(1 + s^2) for a structure of s noise sigmas. Both are reported.

``--nulls N`` scores, instead of the suite, N null campaigns on seeds beyond it
(:data:`NULL_BATTERY_SEEDS`): a suite's twelve nulls bound a false-alarm rate of 0 only to
below 26 % (95 %), so the rate is also measured on more. ``--replica R`` scores the suite's
cases re-drawn on seeds + 10 000 R (:data:`REPLICA_SEED_STEP`): every threshold and rule was
set while looking at the suites' own cases, so their scores are no longer blind; a replica's
campaigns (noise, tolerances, ECU bias, temperatures) are ones nothing was tuned on.
``--nulls N --replica R`` does the same for the null battery.

``--cases DIR`` scores a suite another generator wrote (:func:`external_suite`: a
``suite.json`` listing the cases, each a folder of recordings with the answer key beside them
in the shape above): the same scores on data from a simulator the project did not write.

Per-case rows go to ``suite_cases.csv``; the scores to ``suite_scores.json`` and
``suite_scores.md`` (all written atomically). Existing case outputs are reused (resume).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Seeds of the evaluation suites (case i uses EVALUATION_SEEDS[i]; the proving-ground
#: suite PROVING_GROUND_SEEDS[i])
EVALUATION_SEEDS = tuple(range(1000, 1100))
PROVING_GROUND_SEEDS = tuple(range(2000, 2100))
#: Seeds used while developing the method and freezing the thresholds (and by the tests)
DEVELOPMENT_SEEDS = tuple(range(1, 1000))
#: Seeds of the null batteries (``--nulls N``): campaigns with per-run tolerances and the
#: campaign ECU bias only, beyond the suites' twelve, for a sharper false-alarm rate
NULL_BATTERY_SEEDS = {"synth": tuple(range(9100, 9200)),
                      "proving_ground": tuple(range(9000, 9100))}
#: ``--replica R``: the suite's cases re-drawn on its seeds + REPLICA_SEED_STEP x R, seeds
#: no development, threshold or scoring run has used (every seed above is below 10 000)
REPLICA_SEED_STEP = 10_000

IN_LIBRARY = ("fade_exponential", "slip_stribeck", "kiss_drift_quadratic",
              "cushion_softening_nonlinear", "shaft_compliance", "actuator_deadtime_2nd_order",
              "engine_torque_bias_delay", "mass_grade", "speed_sensor_gain")
OUT_OF_LIBRARY = ("backlash", "open_drag", "judder")

#: The two independent generators (``synth``: the project's first truth plant;
#: ``proving_ground``: a structurally different one, see its package docstring)
GENERATORS = ("synth", "proving_ground")


@dataclass(frozen=True)
class Case:
    case_id: str
    kind: str                              # null, single, out_of_library, two, collinear
    effects: tuple[tuple[str, float], ...]
    seed: int
    position_sensor: bool = True
    temperature_channels: bool = True
    generator: str = "synth"
    #: an external suite's case (``--cases``): its recordings folder and its answer key;
    #: nothing is generated
    recordings: str | None = None
    answer_key: str | None = None


def _adder(cases: list[Case], prefix: str, seeds: tuple[int, ...], generator: str):
    """``add(kind, effects)`` appending the next case of a suite to ``cases``."""
    def add(kind, effects, **kw):
        i = len(cases)
        # every fourth case without temperature channels, every fifth without a position
        # sensor: the tool must cope with the channels a real log may lack
        kw.setdefault("temperature_channels", i % 4 != 3)
        kw.setdefault("position_sensor", i % 5 != 4)
        name = "+".join(f"{e}={s:g}" for e, s in effects) or "none"
        cases.append(Case(f"{prefix}{i:02d}_{kind}_{name}", kind, tuple(effects), seeds[i],
                          generator=generator, **kw))
    return add


def _suite(seeds: tuple[int, ...] = EVALUATION_SEEDS) -> tuple[Case, ...]:
    """The synth suite: every case with per-run tolerances (mass, grade, ECU bias)."""
    cases: list[Case] = []
    add = _adder(cases, "", seeds, "synth")

    for _ in range(12):
        add("null", ())
    for effect in IN_LIBRARY:
        # from about the noise to far above it (effect_to_noise ~1 to ~100)
        sizes = (0.05, -0.2, 0.6) if effect == "slip_stribeck" else (0.05, 0.2, 0.6)
        for size in sizes:
            add("single", ((effect, size),))
    for effect in OUT_OF_LIBRARY:
        for size in (0.6, 1.0):
            add("out_of_library", ((effect, size),))
    for pair in (("fade_exponential", "mass_grade"), ("engine_torque_bias_delay",
                                                      "shaft_compliance"),
                 ("kiss_drift_quadratic", "speed_sensor_gain"),
                 ("slip_stribeck", "actuator_deadtime_2nd_order")):
        add("two", tuple((e, 0.6) for e in pair))
    for pair in (("fade_exponential", "kiss_drift_quadratic"),
                 ("kiss_drift_quadratic", "cushion_softening_nonlinear")):
        add("collinear", tuple((e, 0.6) for e in pair))
    return tuple(cases)


SUITE = _suite()


def _proving_ground_suite(seeds: tuple[int, ...] = PROVING_GROUND_SEEDS) -> tuple[Case, ...]:
    """The proving-ground suite (tolerances are always on in that generator)."""
    from clutch_gym.diagnose.proving_ground import IN_LIBRARY as PG_IN
    from clutch_gym.diagnose.proving_ground import OUT_OF_LIBRARY as PG_OUT

    cases: list[Case] = []
    add = _adder(cases, "pg", seeds, "proving_ground")

    for _ in range(12):
        add("null", ())
    for effect in PG_IN:
        for size in (0.05, 0.2, 0.6):
            add("single", ((effect, size),))
    for effect in PG_OUT:
        for size in (0.6, 1.0):
            add("out_of_library", ((effect, size),))
    pairs = [(PG_IN[i], PG_IN[j]) for i, j in ((0, 7), (6, 4), (2, 8), (1, 5))]
    for pair in pairs:
        add("two", tuple((e, 0.6) for e in pair))
    return tuple(cases)


def null_battery(n: int, generator: str = "synth", replica: int = 0) -> tuple[Case, ...]:
    """``n`` null campaigns of ``generator`` (seeds :data:`NULL_BATTERY_SEEDS`, the suites'
    pattern of missing channels): a false-alarm rate from more than a suite's twelve.
    ``replica`` R >= 1: the battery on its seeds + :data:`REPLICA_SEED_STEP` x R, campaigns
    no change was read from (the battery's own seeds are no longer blind once a change has
    been judged on them)."""
    if replica < 0:
        raise ValueError(f"--replica must be >= 0, got {replica}")
    seeds = tuple(s + REPLICA_SEED_STEP * replica for s in NULL_BATTERY_SEEDS[generator])
    if not 1 <= n <= len(seeds):
        raise ValueError(f"--nulls must be 1..{len(seeds)}, got {n}")
    cases: list[Case] = []
    add = _adder(cases, "x", seeds, generator)
    for _ in range(n):
        add("null", ())
    return tuple(cases)


#: Case kinds a suite may hold (the scores' definitions above say which rate reads which)
KINDS = ("null", "single", "out_of_library", "two", "collinear")


def _external_error(where: str, message: str) -> ValueError:
    return ValueError(f"{where}: {message}")


def _finite_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and bool(np.isfinite(v))


def _check_answer_key(key: object, path: Path) -> dict:
    """The fields of an answer key the scores read, checked (an error names the file and the
    field): ``effects`` (each ``family``, ``in_library``, ``effect_to_noise``, optional
    ``size``), optional ``total_effect_to_noise``, ``ecu_torque_gain``."""
    if not isinstance(key, dict):
        raise _external_error(str(path), "the answer key must be a JSON object")
    effects = key.get("effects")
    if not isinstance(effects, list):
        raise _external_error(str(path), "field 'effects' must be a list (empty for a null "
                                         "case)")
    for i, e in enumerate(effects):
        if not isinstance(e, dict):
            raise _external_error(str(path), f"effects[{i}] must be an object")
        if not isinstance(e.get("family"), str) or not e["family"]:
            raise _external_error(str(path), f"effects[{i}].family must be a non-empty string")
        if not isinstance(e.get("in_library"), bool):
            raise _external_error(str(path), f"effects[{i}].in_library must be true or false")
        for field in ("effect_to_noise", "size"):
            v = e.get(field, 0.0 if field == "size" else None)
            if not _finite_number(v):
                raise _external_error(str(path), f"effects[{i}].{field} must be a finite "
                                                 f"number, got {v!r}")
    for field in ("total_effect_to_noise", "ecu_torque_gain"):
        v = key.get(field)
        if v is not None and not _finite_number(v):
            raise _external_error(str(path), f"field {field!r} must be a finite number, "
                                             f"got {v!r}")
    return key


def external_suite(path) -> tuple[Case, ...]:
    """The cases of a suite another generator made (``--cases DIR``).

    ``DIR/suite.json`` is a list (or an object with a ``cases`` list) of ``{"case_id",
    "kind", "dir"}``: ``kind`` one of :data:`KINDS`, ``dir`` the case's folder relative to
    ``DIR``, whose ``recordings/`` subfolder (or the folder itself) holds the recordings and
    their sidecars, with ``answer_key.json`` beside them or in the folder above (see
    :func:`_check_answer_key`; the internal generators' keys have the same shape). The
    diagnosis reads the recordings folder as a user would (the answer key out of its sight);
    nothing there is written."""
    root = Path(path)
    manifest = root / "suite.json"
    if not manifest.is_file():
        raise ValueError(f"{manifest}: no such file (a --cases folder lists its cases in "
                         f"suite.json)")
    try:
        data = json.loads(manifest.read_text())
    except json.JSONDecodeError as exc:
        raise _external_error(str(manifest), f"not valid JSON ({exc})") from None
    entries = data.get("cases") if isinstance(data, dict) else data
    if not isinstance(entries, list) or not entries:
        raise _external_error(str(manifest), "must be a non-empty list of cases (or an object "
                                             "with a 'cases' list)")
    cases, seen = [], set()
    for i, entry in enumerate(entries):
        where = f"{manifest}, cases[{i}]"
        if not isinstance(entry, dict):
            raise _external_error(where, "must be an object with case_id, kind, dir")
        case_id, kind, folder = entry.get("case_id"), entry.get("kind"), entry.get("dir")
        if not isinstance(case_id, str) or not case_id or Path(case_id).name != case_id:
            raise _external_error(where, f"case_id must be a plain folder name, got "
                                         f"{case_id!r}")
        if case_id in seen:
            raise _external_error(where, f"case_id {case_id!r} appears twice")
        seen.add(case_id)
        if kind not in KINDS:
            raise _external_error(where, f"kind must be one of {', '.join(KINDS)}, got "
                                         f"{kind!r}")
        if not isinstance(folder, str) or not folder:
            raise _external_error(where, f"dir must be a folder relative to {root}, got "
                                         f"{folder!r}")
        case_dir = (root / folder).resolve()
        rec_dir = case_dir / "recordings" if (case_dir / "recordings").is_dir() else case_dir
        # the key beside the recordings (as the internal generators write it) or in the
        # folder above them, out of the diagnosis' sight
        found = [k for k in (rec_dir / "answer_key.json", rec_dir.parent / "answer_key.json")
                 if k.is_file()]
        if not found:
            raise _external_error(where, f"no answer_key.json in {rec_dir} or {rec_dir.parent}")
        key_path = found[0]
        try:
            key = json.loads(key_path.read_text())
        except json.JSONDecodeError as exc:
            raise _external_error(str(key_path), f"not valid JSON ({exc})") from None
        key = _check_answer_key(key, key_path)
        effects = tuple((str(e.get("name", e["family"])), float(e.get("size", 0.0)))
                        for e in key["effects"])
        cases.append(Case(case_id, kind, effects, int(key.get("seed", 0)),
                          generator=str(key.get("generator", "external")),
                          recordings=str(rec_dir), answer_key=str(key_path)))
    return tuple(cases)


def suite(generator: str = "synth", replica: int = 0) -> tuple[Case, ...]:
    """The fixed evaluation suite of one generator; ``replica`` R >= 1: the same cases (kinds,
    effects, sizes, channels) on the seeds + :data:`REPLICA_SEED_STEP` x R, campaigns the
    method was never developed, frozen or scored on."""
    if replica < 0:
        raise ValueError(f"--replica must be >= 0, got {replica}")
    shift = REPLICA_SEED_STEP * replica
    if generator == "synth":
        return SUITE if not replica else _suite(tuple(s + shift for s in EVALUATION_SEEDS))
    if generator == "proving_ground":
        return _proving_ground_suite(tuple(s + shift for s in PROVING_GROUND_SEEDS))
    raise ValueError(f"unknown generator {generator!r}; choose from {', '.join(GENERATORS)}")

CASE_COLUMNS = ("case_id", "kind", "effects", "truth_families", "in_library",
                "effect_to_noise", "verdict", "accepted", "accepted_beyond_bias",
                "ecu_gain_error", "first_family", "top3_families",
                "group_families", "heldout_before", "heldout_after", "train_before",
                "train_after", "parameter_errors", "runtime_s", "heldout_free_before",
                "heldout_free_after")


def _first_families(result: dict) -> list[str]:
    """Families in the order the tool names them: accepted modules, then the ranked ones; a
    finding the tool called minor (below practical significance) is not a named mismatch."""
    order = [a["family"] for a in result["accepted"]]
    for r in result["ranked"]:
        score = r.get("score")
        if r.get("minor") and r.get("passed"):
            continue
        if isinstance(score, (int, float)) and np.isfinite(score) and r["family"] not in order:
            order.append(r["family"])
    return order


#: answer-key parameter -> (accepted module, its parameter, transform of the key value).
#: Only quantities that mean the same in the truth and in the library are compared: a
#: second-order actuator's lags or an exponential fade have no one-to-one library parameter
_COMPARABLE = {
    "speed_sensor_gain": [("omega_c_gain_error", "clutch_speed_sensor_gain", "gain_error",
                           lambda v: v)],
    "engine_torque_bias_delay": [("gain", "engine_torque_delay", "gain", lambda v: v),
                                 ("offset_Nm", "engine_torque_delay", "offset_Nm", lambda v: v),
                                 ("delay_s", "engine_torque_delay", "delay_s", lambda v: v)],
    "mass_grade": [("mass_factor", "vehicle_mass", "mass_change", lambda v: v - 1.0),
                   ("road_grade_rad", "road_grade", "grade_rad", lambda v: v)],
}


def _parameter_errors(key: dict, result: dict) -> dict:
    errors = {}
    accepted = {a["module"]: a for a in result["accepted"]}
    for eff in key["effects"]:
        for key_name, module, param, transform in _COMPARABLE.get(eff["name"], []):
            if key_name in eff["params"] and module in accepted:
                truth = transform(float(eff["params"][key_name]))
                got = accepted[module]["params"][param]["value"]
                if key_name == "delay_s":
                    period = float(key["noise"]["sample_period_s"])
                    # both relative to the logged torque: the truth's delay is behind the
                    # ECU's own value, which the log carries torque_delay_samples late; the
                    # tool's is behind the torque after its whole-sample alignment
                    truth -= key["noise"]["torque_delay_samples"] * period
                    got += result["input_alignment"]["T_e_Nm"]["delay_s"]
                if truth != 0:
                    errors[f"{eff['name']}.{key_name}"] = abs(got - truth) / abs(truth)
    return errors


def _ecu_gain_error(key: dict, result: dict) -> float:
    """|gain found - campaign ECU gain| of a case with tolerances and no concealed engine
    effect, where the tool named an engine-torque gain (accepted or minor); else NaN."""
    if "ecu_torque_gain" not in key or any(e["family"] == "engine_torque_error"
                                           for e in key["effects"]):
        return float("nan")
    for a in list(result["accepted"]) + list(result.get("minor", [])):
        if a["family"] == "engine_torque_error" and "gain" in a["params"]:
            return abs(a["params"]["gain"]["value"] - float(key["ecu_torque_gain"]))
    return float("nan")


def _truth_columns(case: Case, key: dict) -> dict:
    """The row's columns that come from the case and its answer key alone."""
    return {
        "case_id": case.case_id, "kind": case.kind,
        "effects": ";".join(f"{e}={s:g}" for e, s in case.effects),
        "truth_families": ";".join(e["family"] for e in key["effects"] if e["in_library"]),
        "in_library": all(e["in_library"] for e in key["effects"]),
        "effect_to_noise": float(key.get("total_effect_to_noise", max(
            [e["effect_to_noise"] for e in key["effects"]], default=0.0))),
    }


def score_case(case: Case, key: dict, result: dict) -> dict:
    """One row of ``suite_cases.csv`` from a case, its answer key and the tool's output."""
    fams = [e["family"] for e in key["effects"] if e["in_library"]]
    groups = sorted({f for g in result.get("groups", []) for f in g["families"]})
    order = _first_families(result)
    if key.get("tolerances") and "engine_torque_error" not in fams:
        # every case of a campaign with tolerances carries a real ECU torque bias (answer key
        # "ecu_torque_gain"): naming it is right, and it does not take the concealed effect's
        # place in the order
        order = [f for f in order if f != "engine_torque_error"]
    bias_named = [f for f in (a["family"] for a in result["accepted"])
                  if f != "engine_torque_error" or "engine_torque_error" in fams]
    return {
        **_truth_columns(case, key),
        "verdict": result["verdict"],
        "accepted": ";".join(a["module"] for a in result["accepted"]),
        # accepted modules other than the campaign's ECU bias (a false alarm on a null case)
        "accepted_beyond_bias": ";".join(bias_named),
        "ecu_gain_error": _ecu_gain_error(key, result),
        "first_family": order[0] if order else "",
        "top3_families": ";".join(order[:3]),
        "group_families": ";".join(groups),
        **{k: result["nrmse"][k] for k in ("heldout_before", "heldout_after", "train_before",
                                           "train_after")},
        "parameter_errors": json.dumps(_parameter_errors(key, result)),
        "runtime_s": float(result["runtime_s"]),
        # the held-out recordings run free, start to end (absent in older results)
        **{k: result["nrmse"].get(k) for k in ("heldout_free_before", "heldout_free_after")},
    }


def run_case(case: Case, root: Path) -> dict:
    """Generate (unless present), diagnose (unless present) and score one case."""
    from clutch_gym.diagnose import diagnose

    case_dir = root / "cases" / case.case_id
    rec_dir = Path(case.recordings) if case.recordings else case_dir / "recordings"
    key_path = Path(case.answer_key) if case.answer_key else rec_dir / "answer_key.json"
    if case.recordings:
        case_dir.mkdir(parents=True, exist_ok=True)
    elif not key_path.exists():
        if case.generator == "proving_ground":
            from clutch_gym.diagnose.proving_ground import synthesize

            synthesize(rec_dir, effects=case.effects, seed=case.seed,
                       position_sensor=case.position_sensor,
                       temperature_channels=case.temperature_channels)
        else:
            from clutch_gym.diagnose.synth import synthesize

            synthesize(rec_dir, effects=case.effects, seed=case.seed,
                       position_sensor=case.position_sensor,
                       temperature_channels=case.temperature_channels, tolerances=True)
    key = json.loads(key_path.read_text())
    if not case.recordings and int(key.get("seed", case.seed)) != case.seed:
        raise ValueError(f"{case_dir} holds case {case.case_id} drawn on seed {key['seed']}, "
                         f"this run asks for seed {case.seed} (another --replica or suite): "
                         f"use another --out")
    out = case_dir / "diagnosis"
    result_path = out / "diagnosis.json"
    if result_path.exists():
        result = json.loads(result_path.read_text())
    else:
        t0 = time.perf_counter()
        try:
            diagnose(rec_dir, out, progress=False, plots=False)
        except Exception:  # one case's failure is scored as a failure, not the suite's end
            import traceback

            _atomic(case_dir / "diagnosis_error.txt", traceback.format_exc())
            return error_row(case, key, time.perf_counter() - t0)
        result = json.loads(result_path.read_text())
    return score_case(case, key, result)


def error_row(case: Case, key: dict, runtime_s: float) -> dict:
    """The row of a case whose diagnosis raised (its traceback in the case folder's
    ``diagnosis_error.txt``): verdict "error", which every rate counts as a failure (a miss,
    and on a null case a false alarm); the next run of the suite diagnoses it again."""
    row = {k: "" for k in CASE_COLUMNS}
    row.update(_truth_columns(case, key), verdict="error", ecu_gain_error=float("nan"),
               parameter_errors="{}", runtime_s=float(runtime_s))
    for k in ("heldout_before", "heldout_after", "train_before", "train_after",
              "heldout_free_before", "heldout_free_after"):
        row[k] = None
    return row


def _median(values) -> float | None:
    v = [float(x) for x in values if x is not None and np.isfinite(float(x))]
    return float(np.median(v)) if v else None


def _rate(flags) -> float | None:
    flags = list(flags)
    return float(np.mean(flags)) if flags else None


def summarise(rows: list[dict]) -> dict:
    """The suite's scores (see the module docstring) from the per-case rows."""
    def kind(*kinds):
        return [r for r in rows if r["kind"] in kinds]

    effect_rows = [r for r in rows if r["kind"] != "null" and r["effect_to_noise"] >= 3.0]
    single = [r for r in kind("single") if r["effect_to_noise"] >= 3.0]
    strong = [r for r in kind("single") if r["effect_to_noise"] >= 5.0]
    param_errors = [v for r in rows for v in json.loads(r["parameter_errors"]).values()]
    reductions = [1.0 - r["heldout_after"] / r["heldout_before"] for r in strong
                  if r["heldout_before"]]
    free_reductions = [1.0 - r["heldout_free_after"] / r["heldout_free_before"] for r in strong
                       if r.get("heldout_free_before")]
    degraded = [r["case_id"] for r in rows if r["accepted"] and (
        (r["heldout_before"] and r["heldout_after"] > 1.02 * r["heldout_before"])
        or (r.get("heldout_free_before")
            and r["heldout_free_after"] > 1.02 * r["heldout_free_before"]))]

    def both_found(r):
        truth = set(r["truth_families"].split(";"))
        accepted_fams = set(r["top3_families"].split(";")[:len(truth)])
        return truth <= accepted_fams

    def collinear_ok(r):
        truth = set(r["truth_families"].split(";"))
        return truth <= (set(r["group_families"].split(";"))
                         | set(r["top3_families"].split(";")[:2]))

    scores = {
        "cases": len(rows),
        "null_cases": len(kind("null")),
        # detected: "unexplained", or a module accepted beyond the campaign's ECU bias (with
        # the bias in every case, "explained" by the bias alone is not a detection)
        "detection_rate": _rate(r["verdict"] == "unexplained"
                                or bool(r.get("accepted_beyond_bias", r["accepted"]))
                                for r in effect_rows),
        "detection_cases": len(effect_rows),
        # a null case carries only per-run tolerances and the campaign ECU bias: saying
        # "unexplained" or naming any other physics is a false alarm; naming the bias is right
        "false_alarm_rate": _rate(r["verdict"] in ("unexplained", "error")
                                  or bool(r.get("accepted_beyond_bias", r["accepted"]))
                                  for r in kind("null")),
        "null_no_significant_mismatch_rate": _rate(r["verdict"] == "no_significant_mismatch"
                                                   for r in kind("null")),
        "ecu_gain_error_median": _median([r.get("ecu_gain_error", float("nan"))
                                          for r in rows]),
        "family_first_rate": _rate(r["first_family"] == r["truth_families"] for r in single),
        "family_first_or_group_rate": _rate(
            r["first_family"] == r["truth_families"]
            or (r["truth_families"] in r["group_families"].split(";")
                and r["first_family"] in r["group_families"].split(";")) for r in single),
        "family_top3_rate": _rate(r["truth_families"] in r["top3_families"].split(";")
                                  for r in single),
        "family_cases": len(single),
        # "unexplained" with nothing mislabelled: no in-library module accepted beside it
        "out_of_library_unexplained_rate": _rate(
            r["verdict"] == "unexplained" and not r.get("accepted_beyond_bias", r["accepted"])
            for r in kind("out_of_library")),
        "parameter_error_median": float(np.median(param_errors)) if param_errors else None,
        "parameter_within_20pct_rate": _rate(v <= 0.2 for v in param_errors),
        "parameter_comparisons": len(param_errors),
        "heldout_nrmse_reduction_median": float(np.median(reductions)) if reductions else None,
        "heldout_nrmse_reduction_min": float(np.min(reductions)) if reductions else None,
        "heldout_free_nrmse_reduction_median": (float(np.median(free_reductions))
                                                if free_reductions else None),
        "heldout_degradations": degraded,
        "two_effect_both_found_rate": _rate(both_found(r) for r in kind("two")),
        "collinear_reported_rate": _rate(collinear_ok(r) for r in kind("collinear")),
        "runtime_median_s": float(np.median([r["runtime_s"] for r in rows])) if rows else None,
        "runtime_max_s": float(np.max([r["runtime_s"] for r in rows])) if rows else None,
        # cases whose diagnosis raised (traceback: cases/<id>/diagnosis_error.txt)
        "errors": [r["case_id"] for r in rows if r["verdict"] == "error"],
    }
    scores["targets"] = {
        "detection_rate >= 0.95": _met(scores["detection_rate"], 0.95, True),
        "false_alarm_rate <= 0.05": _met(scores["false_alarm_rate"], 0.05, False),
        "family_first_rate >= 0.80": _met(scores["family_first_rate"], 0.80, True),
        "family_top3_rate >= 0.95": _met(scores["family_top3_rate"], 0.95, True),
        "out_of_library_unexplained_rate >= 0.70": _met(
            scores["out_of_library_unexplained_rate"], 0.70, True),
        "heldout_free_nrmse_reduction_median >= 0.30": _met(
            scores["heldout_free_nrmse_reduction_median"], 0.30, True),
        "no held-out degradation > 2 %": not degraded,
        "no case raised": not scores["errors"],
    }
    return scores


def _met(value, bound, at_least) -> bool | None:
    if value is None:
        return None
    return value >= bound if at_least else value <= bound


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_outputs(root: Path, rows: list[dict], scores: dict) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CASE_COLUMNS)
    writer.writeheader()
    for r in rows:
        writer.writerow({k: r[k] for k in CASE_COLUMNS})
    _atomic(root / "suite_cases.csv", buf.getvalue())
    _atomic(root / "suite_scores.json", json.dumps(scores, indent=2))
    lines = ["# Diagnosis evaluation suite", "",
             f"{scores['cases']} cases ({scores['null_cases']} null) of the "
             f"{scores.get('generator', 'synth')} generator, seeds "
             f"{scores.get('seeds', ['?', '?'])[0]}..{scores.get('seeds', ['?', '?'])[-1]}, "
             f"per-run tolerances (mass, grade, ECU bias) in every case.", "",
             "| metric | value |", "|---|---|"]
    for k, v in scores.items():
        if k != "targets":
            lines.append(f"| {k} | {v if not isinstance(v, float) else f'{v:.3g}'} |")
    lines += ["", "| target | met |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in scores["targets"].items()]
    lines += ["", "| case | truth | effect/noise | verdict | accepted | first family |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case_id']} | {r['truth_families'] or '-'} | "
                     f"{r['effect_to_noise']:.1f} | {r['verdict']} | {r['accepted'] or '-'} | "
                     f"{r['first_family'] or '-'} |")
    _atomic(root / "suite_scores.md", "\n".join(lines) + "\n")


def _run_one(args):
    case, root = args
    return run_case(case, Path(root))


def evaluate_suite(root, workers: int = 2, limit: int | None = None,
                   progress: bool = True, generator: str = "synth",
                   nulls: int | None = None, replica: int = 0,
                   cases_dir=None) -> dict:
    """Run and score a generator's suite (or its first ``limit`` cases; or, with ``nulls``,
    its null battery of that many cases, :func:`null_battery`; or, with ``replica``, the
    suite (or the battery) re-drawn on unused seeds, :func:`suite`; or, with ``cases_dir``,
    the suite another generator wrote there, :func:`external_suite`) into ``root``."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    root = Path(root)
    if cases_dir is not None and (nulls is not None or replica):
        raise ValueError("--cases scores the suite in that folder: --nulls and --replica "
                         "are the internal generators' and do not combine with it")
    if cases_dir is not None:
        cases = external_suite(cases_dir)
        generator = ",".join(sorted({c.generator for c in cases}))
    else:
        cases = (null_battery(nulls, generator, replica) if nulls is not None
                 else suite(generator, replica))
    root.mkdir(parents=True, exist_ok=True)
    cases = cases[:limit] if limit else cases
    t0 = time.perf_counter()
    jobs = [(c, str(root)) for c in cases]
    if workers > 1:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            rows = list(tqdm(pool.map(_run_one, jobs), total=len(jobs),
                             desc="diagnosis suite", unit="case", disable=not progress))
    else:
        rows = [_run_one(j) for j in tqdm(jobs, desc="diagnosis suite", unit="case",
                                          disable=not progress)]
    scores = summarise(rows)
    scores["generator"] = generator
    scores["replica"] = int(replica)
    scores["seeds"] = [cases[0].seed, cases[-1].seed] if cases else []
    scores["wall_time_s"] = time.perf_counter() - t0
    write_outputs(root, rows, scores)
    return scores


def add_cli(subparsers) -> None:
    p = subparsers.add_parser("evaluate-diagnosis",
                              help="score the diagnosis tool on the fixed-seed suite")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="suite folder: the generated cases, their diagnoses and the scores "
                        "(created if missing; finished cases are reused)")
    p.add_argument("--workers", type=int, default=2,
                   help="cases diagnosed in parallel processes (default 2)")
    p.add_argument("--limit", type=int, default=None, help="only the first N cases")
    p.add_argument("--generator", choices=GENERATORS, default="synth",
                   help="which truth generator's suite (default synth)")
    p.add_argument("--nulls", type=int, default=None, metavar="N",
                   help="instead of the suite, N null campaigns (tolerances and the ECU "
                        "bias only; seeds beyond the suite's): the false-alarm rate")
    p.add_argument("--replica", type=int, default=0, metavar="R",
                   help="the suite's cases (with --nulls: the null battery) re-drawn on "
                        "seeds + 10000 R, which no development or scoring run has used: how "
                        "the scores hold on campaigns the method was never tuned on "
                        "(default 0: the suite)")
    p.add_argument("--cases", type=Path, default=None, metavar="DIR",
                   help="instead of an internal generator's suite, the cases another "
                        "generator wrote in DIR (DIR/suite.json lists them; see "
                        "clutch_gym.diagnose.evaluate.external_suite): the diagnoses and "
                        "scores go to --out, DIR is only read")
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    try:
        scores = evaluate_suite(args.out, workers=args.workers, limit=args.limit,
                                generator=args.generator, nulls=args.nulls,
                                replica=args.replica, cases_dir=args.cases)
    except ValueError as exc:
        print(f"clutch-gym evaluate-diagnosis: {exc}", file=sys.stderr)
        return 2
    for k, v in scores["targets"].items():
        print(f"{k:45s} {v}")
    if scores["errors"]:
        print(f"diagnosis raised on {', '.join(scores['errors'])} (cases/<id>/"
              f"diagnosis_error.txt); they are diagnosed again on the next run")
    print(f"wrote {args.out}/suite_scores.json, suite_scores.md, suite_cases.csv")
    return 0

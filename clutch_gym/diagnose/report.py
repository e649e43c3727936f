"""``report.md`` and its figures for a diagnosis (written atomically)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .data import MODES

_MODE_COLOURS = {"open": "#dddddd", "slipping": "#fde0b0", "locked": "#cfe8cf",
                 "shifting": "#c9d8f0"}


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp)
    os.replace(tmp, path)


def _shade(ax, d) -> None:
    mode = d.mode
    edges = np.flatnonzero(np.diff(mode)) + 1
    starts = np.r_[0, edges]
    ends = np.r_[edges, d.n - 1]
    for a, b in zip(starts, ends, strict=True):
        ax.axvspan(d.t[a], d.t[b], color=_MODE_COLOURS[MODES[mode[a]]], lw=0, zorder=0)


def _residual_figure(recs, e0, e1, path: Path, worst: list[int]) -> None:
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    fig = Figure(figsize=(11, 2.4 * len(worst) + 0.6), dpi=90)
    axes = fig.subplots(len(worst), 1, squeeze=False)[:, 0]
    for ax, j in zip(axes, worst, strict=True):
        d = recs[j]
        _shade(ax, d)
        for i, ch in enumerate(d.channels[:2]):
            ax.plot(d.t, e0.residuals[j][i], lw=0.6, color=("#999999", "#bbbbbb")[i],
                    label=f"{ch.name} before")
            ax.plot(d.t, e1.residuals[j][i], lw=0.8, color=("C3", "C0")[i],
                    label=f"{ch.name} after")
        ax.set_ylabel(f"{d.name}\nresidual [sigma]")
    axes[0].legend(handles=axes[0].get_legend_handles_labels()[0]
                   + [Patch(color=c, label=m) for m, c in _MODE_COLOURS.items()],
                   ncol=4, fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("windowed replay residuals (measured - model), modes shaded")
    fig.tight_layout()
    _save(fig, path)


def _fit_figure(recs, e0, e1, path: Path, j: int) -> None:
    from matplotlib.figure import Figure

    d = recs[j]
    fig = Figure(figsize=(11, 5), dpi=90)
    axes = fig.subplots(2, 1, sharex=True)
    for ax, i in zip(axes, (0, 1), strict=True):
        ch = d.channels[i]
        _shade(ax, d)
        ax.plot(d.t, ch.measured, ".", ms=2, color="k", label="recording")
        ax.plot(d.t, e0.outputs[j][:, ch.out_col], lw=1, color="#999999", label="nominal")
        ax.plot(d.t, e1.outputs[j][:, ch.out_col], lw=1, color="C3", label="fitted")
        ax.set_ylabel(ch.name)
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("time [s]")
    fig.suptitle(f"{d.name}: windowed replay before and after the fit")
    fig.tight_layout()
    _save(fig, path)


def _map_figure(mmap, path: Path) -> None:
    from matplotlib.figure import Figure

    channels = list(mmap["by_region"])
    variables = sorted({v for c in channels for v in mmap["by_region"][c]})
    fig = Figure(figsize=(12, 1.9 * len(channels) + 1.2), dpi=90)
    axes = fig.subplots(len(channels), 2, squeeze=False,
                        gridspec_kw={"width_ratios": [1, 3]})
    for row, name in enumerate(channels):
        modes = mmap["by_mode"][name]
        z = [modes.get(m, {}).get("z", np.nan) for m in MODES]
        ax = axes[row, 0]
        ax.bar(MODES, z, color=["C3" if abs(v) > 4.5 else "C7" for v in np.nan_to_num(z)])
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"{name}\nz of mean")
        ax.tick_params(axis="x", labelsize=7)
        grid = np.full((len(variables), 5), np.nan)
        for i, var in enumerate(variables):
            cells = list(mmap["by_region"][name].get(var, {}).values())[:5]
            for k, c in enumerate(cells):
                grid[i, k] = c["z"]
        ax = axes[row, 1]
        lim = max(5.0, float(np.nanmax(np.abs(grid))) if np.isfinite(grid).any() else 5.0)
        im = ax.imshow(grid, aspect="auto", cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.set_yticks(range(len(variables)), variables, fontsize=7)
        ax.set_xticks(range(5), [f"bin {k + 1}" for k in range(5)], fontsize=7)
        fig.colorbar(im, ax=ax, label="z of mean residual")
    fig.suptitle("mismatch map of the nominal model: by mode (left), by operating-region "
                 "quantile bin (right)")
    fig.tight_layout()
    _save(fig, path)


def _fmt(x, digits=4):
    if x is None:
        return "-"
    if isinstance(x, float):
        if not np.isfinite(x):
            return "-"
        return f"{x:.{digits}g}"
    return str(x)


def write_report(out_dir: Path, result: dict, recs, e0, e1, mmap0, accepted,
                 plots: bool = True) -> None:
    """``report.md`` into ``out_dir``, with its figures where ``plots``."""
    worst = list(np.argsort(-e0.sse)[: min(3, len(recs))])
    figures = []
    if plots:
        try:
            _residual_figure(recs, e0, e1, out_dir / "residuals.png", worst)
            _fit_figure(recs, e0, e1, out_dir / "fit_before_after.png", worst[0])
            _map_figure(mmap0, out_dir / "mismatch_map.png")
            figures = ["residuals.png", "fit_before_after.png", "mismatch_map.png"]
        except Exception as exc:  # a figure must never cost the diagnosis itself
            figures = []
            result.setdefault("warnings", []).append(f"figures not written: {exc}")

    lines = ["# Diagnosis report", "", f"Run id: {result.get('run_id', '-')}", "",
             f"**Verdict: {result['verdict'].replace('_', ' ')}**", "",
             f"{len(recs)} recordings ({len(result['recordings']['train'])} for fitting, "
             f"{len(result['recordings']['heldout'])} held out: "
             f"{result['recordings']['split']}); runtime {result['runtime_s']:.1f} s.", "",
             ""] + [f"> Warning: {w}" for w in result.get("warnings", [])] + [
             "", "## Where the simulator is wrong", ""]
    lines += [f"- {s}" for s in result["located"]["summary"]] or ["- nowhere beyond the noise"]
    practical = result.get("practical")
    if practical:
        lines += ["", "## Size in physical units", "",
                  f"- nominal model: {practical['before_sentence']}",
                  f"- after the accepted physics: {practical['after_sentence']}",
                  "- practically significant: "
                  + ("; ".join(practical["matters_after"]) or "no (below the thresholds "
                     f"{practical['thresholds']})")]
    lines += ["", "## Accepted physics", ""]
    if result["accepted"]:
        for a in result["accepted"]:
            lines.append(f"- **{a['module']}** ({a['family']}): {a['statement']}; dBIC "
                         f"{a['score']:.0f}, bootstrap {100 * (a['bootstrap_fraction'] or 0):.0f}"
                         f" %, held-out gain {_fmt(a['heldout_gain'], 3)}")
            if a.get("practical_size"):
                lines.append(f"  - not minor: {a['practical_size']}")
            for name, p in a["params"].items():
                lines.append(f"  - {name} = {_fmt(p['value'])} {p['unit']} (95 % CI "
                             f"{_fmt(p['ci95'][0])} .. {_fmt(p['ci95'][1])})")
    else:
        lines.append("- none")
    for g in result["groups"]:
        lines += ["", f"**Cannot tell apart:** {', '.join(g['modules'])} "
                      f"({', '.join(g['families'])}). Experiment: {g['experiment']}."]
    for c in result.get("encompassing", []):
        verdict = (f"{c['rival']} taken: {c['best']} adds nothing beyond it"
                   if c["rival_encompasses_best"] else f"{c['taken']} kept")
        lines.append(f"- encompassing, round {c['round']}: {c['rival']} on top of {c['best']} "
                     f"dBIC {c['rival_on_top_of_best_dbic']:.0f}, {c['best']} on top of "
                     f"{c['rival']} dBIC {c['best_on_top_of_rival_dbic']:.0f}: {verdict}")
    for m in result.get("minor", []):
        lines.append(f"- minor (below practical significance, not in the parameter file): "
                     f"**{m['module']}**: {m['statement']}")
    for m in result.get("stand_ins", []):
        lines.append(f"- stand-in, not accepted: **{m['module']}**: {m['why']}")
    if result["unexplained"]:
        lines += ["", "## Unexplained mismatch", ""]
        lines += [f"- {s}" for s in result["unexplained"][0]["summary"]]
        candidates = result["unexplained"][0].get("candidates", [])
        if candidates:
            lines += ["", "What the remaining residual looks like (strongest first):", ""]
            for c in candidates[:5]:
                lines.append(f"- {'**strong** ' if c['strong'] else ''}{c['kind']} "
                             f"(strength {c['strength']:.1f}): {c['physics']}")
        for p in result.get("proposed", []):
            lines += ["", f"Proposed correction for {p['kind']} (not one of the named "
                          f"families; not accepted, not in the parameter file): {p['statement']}"]
            if "heldout_nrmse" in p:
                lines.append(
                    f"on the held-out recordings it would take the NRMSE "
                    f"{_fmt(p['heldout_nrmse']['before'])} -> "
                    f"{_fmt(p['heldout_nrmse']['after'])} (run free "
                    f"{_fmt(p['heldout_free_nrmse']['before'])} -> "
                    f"{_fmt(p['heldout_free_nrmse']['after'])}; log-likelihood gain "
                    f"{p['heldout_gain']:.0f}).")
    nuisance = result.get("nuisance", {})
    if nuisance:
        lines += ["", "## Per-run nuisance (not in the parameter file)", "",
                  "| recording | mass, kg | grade, rad | initial facing, C |", "|---|---|---|---|"]
        for name, v in nuisance.items():
            lines.append(
                f"| {name} | {v['mass_kg']['value']:.0f} ({v['mass_kg']['ci95'][0]:.0f}.."
                f"{v['mass_kg']['ci95'][1]:.0f}) | {v['road_grade_rad']['value']:+.4f} | "
                f"{v['theta_cm0_C']['value']:.0f} |")
        log = (result.get("input_alignment") or {}).get("theta_cm_C")
        if log:
            lines += ["", f"The facing temperature is a state of the heat balance; "
                          f"{log['meaning']} (from {log['updates']} updates of "
                          f"{log['recordings']} recordings)."]
    engine = result.get("engine_response") or {}
    if engine.get("identified"):
        lines += ["", "## Engine response (torque request -> ECU torque; not a speed residual)",
                  "", f"From the logged torque request of {len(engine['recordings'])} "
                      f"recordings ({engine['samples']} samples): {engine['statement']}; the "
                      f"ECU torque predicted from the request to "
                      f"{engine['rms_error_Nm']['fitted']:.2f} N m RMS (the file's timing: "
                      f"{engine['rms_error_Nm']['file']:.2f}). "
                  + ("Written into `fitted_params.toml` (" + ", ".join(
                      engine["differs_from_file"]) + " off the file's by more than "
                      f"{1e3 * engine['negligible_s']:.0f} ms)."
                     if engine["written"] else "The file's timing stands.")]
    stale = (result.get("input_alignment") or {}).get("x_to_ref_mm_stale")
    if stale:
        lines += ["", f"Stale command samples ({sum(stale['samples'].values())} in "
                      f"{len(stale['samples'])} recordings): {stale['meaning']}."]
    n = result["nrmse"]
    lines += ["", "## Fit", "", "| NRMSE | before | after |", "|---|---|---|",
              f"| training | {_fmt(n['train_before'])} | {_fmt(n['train_after'])} |",
              f"| held out | {_fmt(n['heldout_before'])} | {_fmt(n['heldout_after'])} |",
              "", "## Every hypothesis tried (round 1: alone against the nominal model)", "",
              "| module | family | dBIC | SSE reduction | in its modes | passed | accepted | "
              "why not |", "|---|---|---|---|---|---|---|---|"]
    for r in result["ranked"]:
        lines.append(f"| {r['module']} | {r['family']} | {_fmt(r['score'], 5)} | "
                     f"{_fmt(100 * r.get('sse_reduction', float('nan')), 3)} % | "
                     f"{_fmt(100 * r.get('signature_match', float('nan')), 3)} % | "
                     f"{'yes' if r.get('passed') else 'no'} | "
                     f"{'yes' if r['accepted'] else 'no'} | {'; '.join(r['reasons'])} |")
    if result["fitted_params_notes"]:
        lines += ["", "Notes on the parameter file (how a finding is written into it, or why "
                  "it cannot be):", ""]
        lines += [f"- {n}" for n in result["fitted_params_notes"]]
    lines += ["", "The corrected simulator: `gymnasium.make(\"clutch_gym:ClutchGym/"
                  "LaunchUpshift-v0\", params=\"fitted_params.toml\")`.", ""]
    for f in figures:
        lines += [f"![{f}]({f})", ""]
    tmp = out_dir / "report.md.tmp"
    tmp.write_text("\n".join(lines))
    os.replace(tmp, out_dir / "report.md")

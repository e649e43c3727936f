"""The ``clutch-gym`` command.

    clutch-gym demo --out DIR      launch + upshift at the paper's four temperature pairs
                                   with the paper MPC (or --controller pi); plots and
                                   metrics in DIR
    clutch-gym paper --out DIR     the paper's results reproduced: paper_results.json/.md
                                   and the paper-style figures
    clutch-gym train --config YAML --out DIR [--resume]   PPO (stable-baselines3)
    clutch-gym benchmark --out DIR [--controllers ...]    controllers over temperatures x seeds
    clutch-gym params --out FILE   write the default parameter file (TOML) to edit
    clutch-gym diagnose RECORDINGS_DIR --out DIR   where simulator and recordings differ,
                                   which physics is missing, the fit with it:
                                   diagnosis.json, report.md, fitted_params.toml
    clutch-gym synth-recordings --effect NAME[=SIZE] --out DIR   concealed-effect test
                                   drives from a higher-fidelity plant (+ answer_key.json)
    clutch-gym synth-proving-ground --effect NAME[=SIZE] --out DIR   the same from a
                                   second, structurally independent generator
    clutch-gym evaluate-diagnosis --out DIR [--generator synth|proving_ground]   score the
                                   diagnosis on a generator's fixed-seed suite (--cases
                                   SUITE_DIR: on any generator's suite written there)
    clutch-gym --version           the installed version

A user error (a bad parameter, config or recording file, a missing input, an unusable --out,
an unknown controller) is one line ``clutch-gym <cmd>: <message>`` on stderr and exit status
2; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _write_json(path: Path, data) -> None:
    from clutch_gym.files import atomic_write_json

    atomic_write_json(path, data)


def _save_figure(fig, path: Path) -> None:
    from clutch_gym.files import atomic_savefig

    atomic_savefig(fig, path)


def demo(out: Path, params=None, controller: str = "mpc") -> dict:
    """Launch + upshift (request at 6 s) at (80,80), (144,110), (275,213), (350,250)."""
    import gymnasium as gym
    from matplotlib.figure import Figure
    from tqdm import tqdm

    import clutch_gym  # noqa: F401
    from clutch_gym.baselines.mpc import SwitchedMPC
    from clutch_gym.baselines.pi import PISlipController
    from clutch_gym.envs.render import plot_speeds, plot_throwout
    from clutch_gym.eval.rollout import metrics_with_none, run_episode
    from clutch_gym.scenarios import PAPER_TEMPERATURES

    out.mkdir(parents=True, exist_ok=True)
    overview = Figure(figsize=(12, 7), dpi=100)
    axes = overview.subplots(2, 4, sharex=True, squeeze=False)
    results = {}
    for k, (name, (theta_cm, theta_cs)) in enumerate(
            tqdm(PAPER_TEMPERATURES.items(), desc="demo: paper temperature pairs", unit="run")):
        ctl = SwitchedMPC(params) if controller == "mpc" else PISlipController(params)
        env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=name, params=params,
                       action_mode=ctl.action_mode)
        traj, info, total = run_episode(env, ctl, seed=0)
        metrics = metrics_with_none(info["metrics"])     # null, not NaN, for "not reached"
        results[name] = {"theta_cm": theta_cm, "theta_cs": theta_cs, "controller": ctl.name,
                         "return": total, **metrics}
        fig = Figure(figsize=(7, 5), dpi=100)
        ax_w, ax_x = fig.subplots(2, 1, sharex=True)
        plot_speeds(ax_w, traj)
        plot_throwout(ax_x, traj)
        fig.suptitle(f"{ctl.name}, launch + upshift, theta_cm = {theta_cm:.0f} C, "
                     f"theta_cs = {theta_cs:.0f} C", fontsize=10)
        fig.tight_layout()
        _save_figure(fig, out / f"demo_{name}.png")
        plot_speeds(axes[0, k], traj, legend_size=6)
        plot_throwout(axes[1, k], traj, legend_size=6)
        axes[0, k].set_title(f"({theta_cm:.0f}, {theta_cs:.0f}) C", fontsize=10)
    overview.suptitle(f"{ctl.name} at the paper's temperature pairs (theta_cm, theta_cs)")
    overview.tight_layout()
    _save_figure(overview, out / "demo_overview.png")
    _write_json(out / "demo_metrics.json", results)
    return results


#: The project's user-error exceptions, by module: a CLI run that raises one prints
#: ``clutch-gym <cmd>: <message>`` and exits 2. Looked up in ``sys.modules`` when an error
#: arrives (a class can only be raised once its module is imported), so ``main`` imports no
#: heavy module to catch them. Anything else is a bug and keeps its traceback.
USER_ERRORS = {
    "clutch_gym.params": ("ParameterError",),
    "clutch_gym.recordings": ("RecordingError",),
    "clutch_gym.diagnose.output": ("OutputError",),
    "clutch_gym.training.train": ("ConfigError",),
    "clutch_gym.training.policy_io": ("PolicyFileError",),
    "clutch_gym.eval.benchmark": ("SpecError", "OutputFolderBusy"),
    "clutch_gym.eval.dataset": ("DatasetError",),
}
#: OS errors about a path the user named (a missing input, a file where a folder goes, ...)
PATH_ERRORS = (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError,
               PermissionError)
_PREFIX = {"RecordingError": "bad recording: "}


def user_error_classes() -> tuple[type[BaseException], ...]:
    """The classes of :data:`USER_ERRORS` whose modules are imported, and the path errors."""
    classes = list(PATH_ERRORS)
    for module, names in USER_ERRORS.items():
        mod = sys.modules.get(module)
        classes += [getattr(mod, n) for n in names if mod is not None and hasattr(mod, n)]
    return tuple(classes)


def _option_of(path, argv) -> str | None:
    """The option (``--out``, ...) of ``argv`` whose value is ``path``, if one is."""
    import os

    target = os.path.abspath(os.fspath(path))
    for k, arg in enumerate(argv):
        opt, eq, value = arg.partition("=")
        if not eq:
            opt, value = arg, (argv[k + 1] if k + 1 < len(argv) else None)
        if opt.startswith("--") and value and os.path.abspath(value) == target:
            return opt
    return None


def user_error_message(exc: BaseException, argv=()) -> str:
    """One line saying what is wrong (and, for an OS error, which path of which option)."""
    import os

    if isinstance(exc, OSError) and exc.filename is not None:
        what = exc.strerror or type(exc).__name__
        if isinstance(exc, FileExistsError) and os.path.isfile(exc.filename):
            what = "is a file, not a folder"
        where = f"{exc.filename}" + (f" -> {exc.filename2}" if exc.filename2 else "")
        option = _option_of(exc.filename, argv)
        text = f"{option + ' ' if option else ''}{where}: {what}"
    else:
        text = str(exc) or type(exc).__name__
    text = " ".join(part.strip() for part in text.splitlines() if part.strip())
    return _PREFIX.get(type(exc).__name__, "") + text


class _Parser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one line (``PROG: MESSAGE (see --help)``)
    with exit status 2, like the project's other user errors."""

    #: the prog errors name: main sets the subcommand's, as the top parser reports some of
    #: a subcommand's errors (unrecognised arguments)
    error_prog: str | None = None

    def error(self, message):
        prog = self.error_prog or self.prog
        self.exit(2, f"{prog}: {message} (see {prog} --help)\n")


#: the parser the delegated commands (train, benchmark, convert-policy, dataset) build too
Parser = _Parser


def build_parser() -> argparse.ArgumentParser:
    """The ``clutch-gym`` parser (train, benchmark and convert-policy parse their own
    arguments: :func:`main` hands them everything after the subcommand)."""
    from clutch_gym import __version__

    parser = _Parser(prog="clutch-gym", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"clutch-gym {__version__}",
                        help="print the installed clutch-gym version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p_demo = sub.add_parser("demo", help="launch + upshift at the paper's temperature pairs")
    p_demo.add_argument("--out", type=Path, default=Path("out/demo"), metavar="DIR",
                        help="output folder for demo_overview.png, demo_<pair>.png and "
                             "demo_metrics.json (created if missing; default out/demo)")
    p_demo.add_argument("--params", help="parameter file (TOML); default parameters if omitted")
    p_demo.add_argument("--controller", choices=("mpc", "pi"), default="mpc",
                        help="the paper's switched MPC (default) or the PI slip controller")
    p_paper = sub.add_parser("paper", help="reproduce the paper's results (JSON, table, figures)")
    p_paper.add_argument("--out", type=Path, default=Path("out/paper"), metavar="DIR",
                         help="output folder for paper_results.json, paper_results.md and the "
                              "paper-style figures (created if missing; default out/paper)")
    p_paper.add_argument("--params", help="parameter file (TOML); default parameters if "
                         "omitted")
    p_paper.add_argument("--no-sensitivity", action="store_true",
                         help="skip the sensitivity of the conclusions (~1 min)")
    sub.add_parser("train", help="train PPO from a YAML config (see clutch_gym/training/train.py)",
                   add_help=False)
    sub.add_parser("benchmark", help="benchmark controllers (see clutch_gym/eval/benchmark.py)",
                   add_help=False)
    sub.add_parser("convert-policy", help="turn an SB3 model.zip (+ vecnormalize.pkl) into a "
                   "pickle-free policy folder (needs --trust-pickle)", add_help=False)
    sub.add_parser("dataset", help="record controllers' episodes as Minari datasets "
                   "(see clutch_gym/eval/dataset.py)", add_help=False)
    sub.add_parser("sim2real", help="the sim-to-real loop: drive a concealed real car, "
                   "diagnose, re-design, drive again (see clutch_gym/eval/sim2real.py)",
                   add_help=False)
    p_params = sub.add_parser("params", help="write the default parameter file")
    p_params.add_argument("--out", type=Path, required=True, metavar="FILE",
                          help="the TOML file to write (its folder must exist; an existing "
                               "file is replaced)")
    p_diag = sub.add_parser("diagnose", help="locate and explain simulator-vs-recording "
                            "mismatch in a folder of recordings")
    p_diag.add_argument("recordings", type=Path, metavar="RECORDINGS_DIR",
                        help="folder of CSV/Parquet recordings with TOML sidecars")
    p_diag.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="output folder (diagnosis.json, report.md, fitted_params.toml); "
                             "a new, empty or earlier diagnosis folder, replaced as a whole")
    p_diag.add_argument("--no-plots", action="store_true", help="skip the report's figures")
    p_diag.add_argument("--quiet", action="store_true", help="no progress bars")
    p_diag.add_argument("--params-root", type=Path, default=None, metavar="DIR",
                        help="a folder the sidecars' params may point into besides "
                             "RECORDINGS_DIR (nothing outside either is read)")
    from clutch_gym.diagnose.evaluate import add_cli as add_evaluate_cli
    from clutch_gym.diagnose.proving_ground import add_cli as add_proving_ground_cli
    from clutch_gym.diagnose.synth import add_cli as add_synth_cli

    add_synth_cli(sub)
    add_proving_ground_cli(sub)
    add_evaluate_cli(sub)
    return parser


#: subcommands with their own parser: module, function taking the remaining arguments
DELEGATED = {
    "train": ("clutch_gym.training.train", "main"),
    "benchmark": ("clutch_gym.eval.benchmark", "main"),
    "convert-policy": ("clutch_gym.training.policy_io", "main"),
    "dataset": ("clutch_gym.eval.dataset", "main"),
    "sim2real": ("clutch_gym.eval.sim2real", "main"),
}


def main(argv=None) -> int:
    """Run ``clutch-gym``; a user error (see :data:`USER_ERRORS`) is one line on stderr and
    exit status 2, never a traceback."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and argv[0] in (*DELEGATED, *_OWN) else None
    try:
        return _run(argv)
    except user_error_classes() as exc:
        print(f"clutch-gym{' ' + command if command else ''}: {user_error_message(exc, argv)}",
              file=sys.stderr)
        return 2


_OWN = ("demo", "paper", "params", "diagnose", "synth-recordings", "synth-proving-ground",
        "evaluate-diagnosis")


def _run(argv: list) -> int:
    if argv and argv[0] in DELEGATED:
        import importlib

        module, func = DELEGATED[argv[0]]
        return int(getattr(importlib.import_module(module), func)(argv[1:]) or 0)
    parser = build_parser()
    if argv and argv[0] in _OWN:
        parser.error_prog = f"clutch-gym {argv[0]}"
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is not None:
        return int(args.func(args) or 0)

    if args.command in ("demo", "paper") and args.params:
        from clutch_gym.params import load_params

        load_params(args.params)          # a bad file is refused before anything is written
    if args.command == "demo":
        results = demo(args.out, args.params, args.controller)
        print(f"{'pair':>9} {'launch s':>9} {'upshift s':>10} {'jerk rms':>9} "
              f"{'friction kJ':>12} {'min w_e':>8}")
        for name, r in results.items():
            def fmt(v):
                return f"{v:.2f}" if isinstance(v, float) else "-"
            print(f"{name:>9} {fmt(r['engagement_time_s']):>9} {fmt(r['upshift_time_s']):>10} "
                  f"{r['jerk_rms_m_s3']:9.1f} {r['friction_energy_J'] / 1e3:12.2f} "
                  f"{r['min_omega_e_rad_s']:8.1f}")
        print(f"plots: {args.out}/demo_overview.png and demo_<pair>.png; "
              f"metrics: {args.out}/demo_metrics.json")
    elif args.command == "paper":
        from clutch_gym.eval.paper import check_targets, reproduce

        rows = reproduce(args.out, args.params, with_sensitivity=not args.no_sensitivity)
        print((args.out / "paper_results.md").read_text())
        missed = [d for d, met, _ in check_targets(rows) if not met]
        print(f"wrote {args.out}/paper_results.json, paper_results.md and figures; "
              f"targets missed: {missed or 'none'}")
    elif args.command == "diagnose":
        from clutch_gym.diagnose import diagnose

        # RecordingError and OutputError: one line, exit 2 (main)
        result = diagnose(args.recordings, args.out, progress=not args.quiet,
                          plots=not args.no_plots, params_root=args.params_root)
        print(f"verdict: {result['verdict']}")
        if result["verdict"] == "insufficient_excitation":
            print(f"  {result['why']}")
        for a in result["accepted"]:
            print(f"  accepted {a['module']} ({a['family']}): {a['statement']}")
        for g in result["groups"]:
            print(f"  cannot tell apart {', '.join(g['modules'])}: {g['experiment']}")
        n = result["nrmse"]
        if n["heldout_before"] is not None:
            print(f"  NRMSE held out {n['heldout_before']:.4g} -> {n['heldout_after']:.4g}, "
                  f"training {n['train_before']:.4g} -> {n['train_after']:.4g}")
        print(f"wrote {args.out}/diagnosis.json, report.md, fitted_params.toml "
              f"({result['runtime_s']:.1f} s)")
    elif args.command == "params":
        from clutch_gym.params import ClutchParams

        try:
            ClutchParams().to_toml(args.out)
        except OSError as exc:
            print(f"clutch-gym params: cannot write {args.out}: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {args.out}")
    return 0

if __name__ == "__main__":
    sys.exit(main())

"""The ``synth-recordings`` command line."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from clutch_gym.diagnose.synth.case import synthesize
from clutch_gym.diagnose.synth.effects import EFFECTS

__all__ = ["add_cli"]

def _effect_arg(text: str):
    if text == "none":
        return None
    name, _, size = text.partition("=")
    if name not in EFFECTS:
        raise argparse.ArgumentTypeError(
            f"unknown effect {name!r}; choose from: none, {', '.join(EFFECTS)}")
    try:
        value = float(size) if size else 0.6
    except ValueError:
        raise argparse.ArgumentTypeError(f"effect {name}: size {size!r} is not a number") \
            from None
    lo, hi = EFFECTS[name].size_range
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"effect {name}: size {value} outside [{lo}, {hi}]")
    return (name, value)


def _cli(args) -> int:
    effects = [e for e in (args.effect or []) if e is not None]
    t0 = time.perf_counter()
    key = synthesize(args.out, effects, seed=args.seed, n_launch=args.launches,
                     n_upshift=args.upshifts, position_sensor=not args.no_position_sensor,
                     temperature_channels=not args.no_temperature_channels, fmt=args.format,
                     tolerances=args.tolerances)
    desc = ", ".join(f"{e['name']}={e['size']:g} (effect/noise {e['effect_to_noise']:.1f})"
                     for e in key["effects"]) or "none (null case)"
    tol = (f", tolerances (ECU torque gain {key['ecu_torque_gain']:.4f})"
           if key.get("tolerances") else "")
    print(f"synth-recordings: {len(key['recordings'])} recordings, seed {key['seed']}, "
          f"effects: {desc}{tol}, {time.perf_counter() - t0:.1f} s")
    print(Path(args.out) / "answer_key.json")
    return 0


def add_cli(subparsers) -> None:
    """Register ``synth-recordings`` on an argparse subparsers object (handler: ``func``)."""
    p = subparsers.add_parser(
        "synth-recordings", help="write synthetic test-drive recordings with concealed effects",
        description="Truth-plant recordings (launches and 1st->2nd upshifts) with optional "
                    "concealed effects, plus a blind answer_key.json. Effects: "
                    + ", ".join(EFFECTS))
    p.add_argument("--effect", action="append", type=_effect_arg, metavar="NAME[=SIZE]",
                   help="effect to conceal (repeatable; size 0..1, default 0.6; 'none' for a "
                        "null case)")
    p.add_argument("--seed", type=int, default=0,
                   help="campaign seed: the same seed writes the same recordings (default 0)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output folder for the recordings, their TOML sidecars and "
                        "answer_key.json (created if missing)")
    p.add_argument("--launches", type=int, default=6,
                   help="number of launch recordings (default 6)")
    p.add_argument("--upshifts", type=int, default=4,
                   help="number of 1st->2nd upshift recordings (default 4)")
    p.add_argument("--no-position-sensor", action="store_true",
                   help="omit x_to_mm (only the command is recorded)")
    p.add_argument("--no-temperature-channels", action="store_true",
                   help="omit the theta_cm_C / theta_cs_C estimate channels")
    p.add_argument("--format", choices=("csv", "parquet"), default="csv",
                   help="recording file format (default csv)")
    p.add_argument("--tolerances", action="store_true",
                   help="per-run tolerances: each recording its own vehicle mass (+-2 %%) and "
                        "road grade (+-0.003 rad), the campaign one ECU torque bias (+-2 %%); "
                        "the sidecars state them as a [tolerance]")
    p.set_defaults(func=_cli)

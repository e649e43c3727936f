"""Diagnosis runtime on a 10-recording x 10 s test drive, against a reference in the same run.

Target (issue 5): a 10-recording x 10 s diagnosis in <= 60 s on 2 cores. The machines are
shared and noisy, so the script also times a fixed reference workload -- one nominal replay of
every recording, the unit the fitting loop repeats -- and prints the diagnosis time in
replays, which does not drift with the machine's load the way seconds do.

    python benchmarks/bench_diagnose.py [--reps 3] [--effect fade_exponential=0.6]
                                        [--generator synth|proving_ground]

Both generators' cases carry per-run tolerances (mass, grade, ECU bias), so the timing
includes the per-run nuisance estimation.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from clutch_gym.diagnose import diagnose
from clutch_gym.diagnose.data import prepare
from clutch_gym.diagnose.synth import synthesize
from clutch_gym.recordings import read_folder


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--effect", default=None,
                        help="concealed effect NAME=SIZE, or 'none' (default: a fade of "
                             "the chosen generator at 0.6)")
    parser.add_argument("--generator", choices=("synth", "proving_ground"), default="synth")
    args = parser.parse_args(argv)
    if args.effect is None:
        args.effect = ("fade_exponential=0.6" if args.generator == "synth"
                       else "fade_logistic=0.6")
    effects = () if args.effect == "none" else (
        (args.effect.split("=")[0], float(args.effect.split("=")[1])),)
    with tempfile.TemporaryDirectory() as tmp:
        rec_dir = Path(tmp) / "rec"
        if args.generator == "synth":
            synthesize(rec_dir, effects=effects, seed=7, n_launch=6, n_upshift=4,
                       tolerances=True)
        else:
            from clutch_gym.diagnose.proving_ground import synthesize as synthesize_pg

            synthesize_pg(rec_dir, effects=effects, seed=7, n_launch=6, n_upshift=4)
        recordings, _ = read_folder(rec_dir)
        durations = [r.duration_s for r in recordings]
        recs = [prepare(r) for r in recordings]
        diagnose(rec_dir, Path(tmp) / "warm", progress=False, plots=False)  # compile
        times, replays = [], []
        for rep in range(args.reps):
            t0 = time.perf_counter()
            for _ in range(20):
                for d in recs:
                    d.run(d.pv, d.cv)
            replay_s = (time.perf_counter() - t0) / 20
            t0 = time.perf_counter()
            result = diagnose(rec_dir, Path(tmp) / f"out{rep}", progress=False, plots=True)
            times.append(time.perf_counter() - t0)
            replays.append(times[-1] / replay_s)
    print(f"{len(recordings)} recordings, {np.mean(durations):.1f} s each on average "
          f"({sum(r.n for r in recordings)} samples); {args.generator}, effect {args.effect}; "
          f"verdict {result['verdict']}, accepted "
          f"{[a['module'] for a in result['accepted']]}")
    print(f"diagnosis wall time: median {np.median(times):.1f} s [{min(times):.1f} - "
          f"{max(times):.1f}] over {args.reps} runs (target <= 60 s on 2 cores)")
    print(f"in nominal replays of all recordings (reference measured in the same run): "
          f"median {np.median(replays):.0f} [{min(replays):.0f} - {max(replays):.0f}]")


if __name__ == "__main__":
    main()

"""Where the simulator and recordings differ, what physics was left out, and the fit with it.

Pipeline (``clutch-gym diagnose RECORDINGS_DIR --out DIR``):

1. :mod:`.replay` / :mod:`.data` -- replay the nominal simulator on each recording's inputs,
   free and in re-initialised windows, and label every sample open / slipping / locked /
   shifting;
2. :mod:`.nuisance` -- per-run mass, grade, initial facing temperature and heat share, held
   within the sidecar's tolerances; the facing temperature a state, its log a measurement;
3. :mod:`.locate` -- the mismatch map (mode, operating region, time, frequency, lag, torque
   domain) with significance against the noise floor on the effective sample size;
4. :mod:`.library` -- candidate physics modules with fixed family identifiers;
5. :mod:`.fit` -- output-error fits (scipy least squares) jointly with the nuisances, BIC on
   n_eff, event bootstrap, held-out tests; :mod:`.signature` -- does a module explain the
   residual where and how its physics acts; :mod:`.practical` -- the size of what remains in
   physical units; :mod:`.pipeline` runs the greedy selection and writes the results;
6. :mod:`.characterise` -- what an unexplained residual looks like (orders, judder, lash,
   droop, drag); a strong ripple or judder, which the 0.1 s segment means of the practical
   size average out, matters by its torque amplitude (``practical.oscillation_matters``);
7. :mod:`.report` -- ``report.md`` and figures, written with the other results into a
   temporary folder that :mod:`.output` swaps in as a whole (one run's set, one ``run_id``).

Before step 1, :mod:`.segments` skips recordings shorter than one window, cuts recordings
longer than ``LONG_RECORDING_SAMPLES`` to their excited events (bounded time and memory for
a test-day log), and gives the verdict ``insufficient_excitation`` when no window is excited.

Two independent generators make concealed-effect recordings: :mod:`.synth` and
:mod:`.proving_ground` (no code shared beyond ``clutch_gym.physics``); :mod:`.evaluate` scores
the tool on a fixed-seed suite of each.
"""

from .pipeline import diagnose

__all__ = ["diagnose"]

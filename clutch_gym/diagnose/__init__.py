"""Where the simulator and recordings differ, what physics was left out, and the fit with it.

Pipeline (``clutch-gym diagnose RECORDINGS_DIR --out DIR``):

1. :mod:`.replay` / :mod:`.data` -- replay the nominal simulator on each recording's inputs,
   free and in re-initialised windows, and label every sample open / slipping / locked /
   shifting;
2. :mod:`.locate` -- the mismatch map (mode, operating region, time, frequency, lag, torque
   domain) with significance against the noise floor on the effective sample size;
3. :mod:`.library` -- candidate physics modules with fixed family identifiers;
4. :mod:`.fit` -- output-error fits (scipy least squares), BIC on n_eff, event bootstrap,
   held-out tests; :mod:`.pipeline` runs the greedy selection and writes the results;
5. :mod:`.report` -- ``report.md`` and figures.

:mod:`.synth` generates concealed-effect recordings from a higher-fidelity plant, and
:mod:`.evaluate` scores the tool on a fixed-seed suite of them.
"""

from .pipeline import diagnose

__all__ = ["diagnose"]

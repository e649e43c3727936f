"""When a finding is of practical size (clutch_gym.diagnose.practical, pipeline).

Real recordings (two launches and an upshift of the project's generator) with residuals of
known form: white noise, or white noise plus a slow engine-speed structure of a few noise
sigmas, which the structure test resolves and the practical size calls a mismatch.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from clutch_gym.diagnose import fit as F
from clutch_gym.diagnose import practical as PR
from clutch_gym.diagnose.data import _window_means, prepare
from clutch_gym.diagnose.pipeline import _takes_below_practical, align_inputs
from clutch_gym.diagnose.synth import synthesize
from clutch_gym.recordings import read_folder


@pytest.fixture(scope="module")
def split_case(tmp_path_factory):
    root = tmp_path_factory.mktemp("practical") / "null"
    synthesize(root, seed=3, n_launch=2, n_upshift=1)
    recs = [prepare(r) for r in read_folder(root)[0]]
    align_inputs(recs)
    return recs[:2], recs[2:]


def _evaluation(recs, structured: bool, seed: int):
    """The nominal model's evaluation of ``recs`` with its residuals replaced: white noise,
    plus (``structured``) a 1 Hz engine-speed wave of 5 noise sigmas; window means out and
    unused samples zero, as Prepared.residuals leaves them."""
    rng = np.random.default_rng(seed)
    residuals = []
    for d in recs:
        r = rng.standard_normal((len(d.channels), d.n))
        if structured:
            r[0] += 5.0 * np.sin(2 * np.pi * 1.0 * d.t)
        for i, ch in enumerate(d.channels):
            r[i] -= _window_means(r[i], d.window_id, ch.use)
            r[i] = np.where(ch.use, r[i], 0.0)
        residuals.append(r)
    return dataclasses.replace(F.evaluate(recs, []), residuals=residuals)


def test_a_negligible_fit_that_takes_a_practical_mismatch_away_is_not_minor(split_case):
    """A finding whose parameters all lie inside their negligible distances is listed as
    minor, unless the residual it was fitted on is a practical mismatch and the one it leaves
    is not (R15 synth case 30: a 0.75 % ECU gain with a 4 ms delay, 12x noise, had been
    'minor' and the verdict no_significant_mismatch): then it is what the mismatch was, by the
    verdict's own measure."""
    train, held = split_case
    structured = (_evaluation(train, True, 1), _evaluation(held, True, 2))
    white = (_evaluation(train, False, 3), _evaluation(held, False, 4))
    # the structured residual is a practical mismatch, the white one is not
    recs = train + held
    for (ev_train, ev_held), expected in ((structured, True), (white, False)):
        ev = dataclasses.replace(ev_train, outputs=ev_train.outputs + ev_held.outputs,
                                 residuals=ev_train.residuals + ev_held.residuals)
        structure = F.structure_test(recs, ev)
        matters, _ = PR.matters(PR.size(recs, ev, structure))
        assert (bool(structure["significant"]) and matters) is expected

    def row(after):
        return {"fit": SimpleNamespace(evaluation=after[0]), "heldout_eval": after[1]}

    why = _takes_below_practical(train, held, *structured, row(white))
    assert why and "omega_e_rad_s structure" in why and "the one it leaves is not" in why
    # nothing to take away, or a mismatch still left: the finding stays minor
    assert _takes_below_practical(train, held, *white, row(white)) is None
    assert _takes_below_practical(train, held, *structured, row(structured)) is None

"""Piecewise-linear knot tables (friction fade, engine full-load curve).

``interp`` has numpy's ``np.interp`` semantics (linear, clamped at the end knots). Compiled
code calling it with a scalar gets a short knot search (the tables hold at most 12 knots);
numba's generic ``np.interp`` costs ~170 ns per scalar call, which dominated the plant step.
Arrays go to ``np.interp``.
"""

import numpy as np
from numba import types
from numba.extending import overload

from clutch_gym._jit import njit


def interp(x, xs, ys):
    """y(x) on the table (xs, ys); xs increasing; clamped outside [xs[0], xs[-1]]."""
    return np.interp(x, xs, ys)


@overload(interp, jit_options={"cache": True})
def _interp_compiled(x, xs, ys):
    if isinstance(x, (types.Float, types.Integer)):
        def scalar(x, xs, ys):
            n = xs.shape[0]
            if x <= xs[0]:
                return ys[0]
            if x >= xs[n - 1]:
                return ys[n - 1]
            j = 1
            while xs[j] < x:
                j += 1
            w = (x - xs[j - 1]) / (xs[j] - xs[j - 1])
            return ys[j - 1] + w * (ys[j] - ys[j - 1])
        return scalar

    def array(x, xs, ys):
        return np.interp(x, xs, ys)
    return array


@njit
def packed_table(x, pv, xs_index, ys_index, count_index):
    """Look x up in a knot table stored in the packed parameter vector ``pv``: knots at
    ``pv[xs_index:]`` and ``pv[ys_index:]``, their count at ``pv[count_index]`` (the tables
    are padded to ``params.MAX_KNOTS``)."""
    n = int(pv[count_index])
    return interp(x, pv[xs_index:xs_index + n], pv[ys_index:ys_index + n])

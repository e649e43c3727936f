"""Piecewise-linear knot tables (friction fade, engine full-load curve).

``interp`` has numpy's ``np.interp`` semantics (linear, clamped at the end knots). Compiled
code calling it with a scalar gets a short knot search (the tables hold at most 12 knots);
numba's generic ``np.interp`` costs ~170 ns per scalar call, which dominated the plant step.
Arrays go to ``np.interp``.
"""

import numpy as np
from numba import types
from numba.extending import overload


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

"""Robust noise statistics the diagnosis shares: a white-noise sigma from the median absolute
deviation, of a residual or of a signal's second differences (which remove its slow part)."""

from __future__ import annotations

import numpy as np

#: MAD of a unit normal (its 75 % quantile): MAD / this is the normal sigma
MAD_PER_SIGMA = 0.6744897501960817


def mad_sigma(x: np.ndarray) -> float:
    """Normal-consistent sigma of ``x`` from its median absolute deviation."""
    x = np.asarray(x, float)
    return float(np.median(np.abs(x - np.median(x)))) / MAD_PER_SIGMA


def second_difference_sigma(y: np.ndarray) -> float:
    """White-noise sigma of a sampled signal from its second differences (their variance is
    6 sigma^2 for white noise; a smooth signal's own part nearly vanishes in them); NaN with
    fewer than three second differences."""
    d2 = np.diff(np.asarray(y, float), 2)
    if d2.size < 3:
        return float("nan")
    return mad_sigma(d2) / np.sqrt(6.0)

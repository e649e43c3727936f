"""Ride-comfort measures of the longitudinal acceleration: shuffle amplitude and VDV.

Both are computed online, one control period at a time, from the vehicle's acceleration at
the wheel contact (``plant.ACCEL``, the wheel speed's change over the period times R_w):

=================  ==========================================================================
measure            definition
=================  ==========================================================================
shuffle_m_s2       peak-to-peak of the acceleration band-passed to the first driveline mode
                   (2-10 Hz, 2nd-order Butterworth), over the SHUFFLE_WINDOW_S after each
                   lock-up of the clutch in gear; the largest over the episode's lock-ups
vdv_m_s1_75        vibration dose value (ISO 2631-1:1997 §6.3.2), (integral of a_w^4 dt)^(1/4),
                   a_w the acceleration weighted with W_d (horizontal axes, seated: band
                   limit 0.4 Hz high-pass, a-v transition at 2 Hz with Q 0.63); the 100 Hz
                   band limit lies above the 50 Hz Nyquist frequency of the 100 Hz control
                   rate and is left out
=================  ==========================================================================

The filters are biquads (bilinear transform, scipy) run in direct form II transposed; their
coefficients are a (N_FILTERS, 5) array ``(b0, b1, b2, a1, a2)`` handed to the compiled env.
"""

from __future__ import annotations

import numpy as np
import scipy.signal

from clutch_gym._jit import njit

#: Window after a lock-up over which the shuffle's peak-to-peak is taken, s (the first mode
#: at 2-6 Hz has rung down to a tenth within about a second at a damping ratio of 0.07)
SHUFFLE_WINDOW_S = 1.0
#: Pass band of the shuffle filter, Hz
SHUFFLE_BAND_HZ = (2.0, 10.0)
#: ISO 2631-1 W_d: band-limiting high-pass corner, a-v transition frequency and its Q
WD_HIGHPASS_HZ = 0.4
WD_TRANSITION_HZ = 2.0
WD_TRANSITION_Q = 0.63

BANDPASS, WD_HIGHPASS, WD_TRANSITION = range(3)
N_FILTERS = 3


def _biquad(b, a) -> np.ndarray:
    b = np.asarray(b, float) / a[0]
    a = np.asarray(a, float) / a[0]
    b = np.pad(b, (0, 3 - b.size))
    a = np.pad(a, (0, 3 - a.size))
    return np.array([b[0], b[1], b[2], a[1], a[2]])


def filter_coefficients(dt: float) -> np.ndarray:
    """(N_FILTERS, 5) biquad coefficients of the comfort filters at sample period dt [s]."""
    fs = 1.0 / dt
    out = np.zeros((N_FILTERS, 5))
    b, a = scipy.signal.butter(1, SHUFFLE_BAND_HZ, btype="bandpass", fs=fs)
    out[BANDPASS] = _biquad(b, a)
    b, a = scipy.signal.butter(2, WD_HIGHPASS_HZ, btype="highpass", fs=fs)
    out[WD_HIGHPASS] = _biquad(b, a)
    # a-v transition of W_d: (1 + s / w3) / (1 + s / (Q4 w4) + s^2 / w4^2), f3 = f4 = 2 Hz
    w = 2.0 * np.pi * WD_TRANSITION_HZ
    num = [1.0 / w, 1.0]
    den = [1.0 / w ** 2, 1.0 / (WD_TRANSITION_Q * w), 1.0]
    b, a = scipy.signal.bilinear(num, den, fs=fs)
    out[WD_TRANSITION] = _biquad(b, a)
    return out


@njit
def biquad_step(c, z, k, x):
    """One sample of biquad ``c`` (b0, b1, b2, a1, a2) with state z[k], z[k + 1]."""
    y = c[0] * x + z[k]
    z[k] = c[1] * x - c[3] * y + z[k + 1]
    z[k + 1] = c[2] * x - c[4] * y
    return y


def vdv(accel: np.ndarray, dt: float) -> float:
    """Vibration dose value [m/s^1.75] of an acceleration record (offline, same filters)."""
    c = filter_coefficients(dt)
    y = scipy.signal.lfilter(c[WD_HIGHPASS, :3], np.r_[1.0, c[WD_HIGHPASS, 3:]], accel)
    y = scipy.signal.lfilter(c[WD_TRANSITION, :3], np.r_[1.0, c[WD_TRANSITION, 3:]], y)
    return float(np.sum(y ** 4) * dt) ** 0.25

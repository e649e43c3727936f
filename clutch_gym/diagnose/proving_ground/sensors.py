"""The proving ground's sensor chain and data logger.

=================  ==========================================================================
channel            model
=================  ==========================================================================
omega_e_rad_s      60-2 tooth wheel on the flywheel; at each read the ECU averages over the
                   tooth edges of the last 10 ms, (angle between first and last edge) / (time
                   between them), the missing-tooth gap accounted for; with fewer than two
                   edges in the window, the last tooth period, bounded by pitch / (time since
                   the last edge), 0 after 0.3 s without an edge. Then + N(0, sigma),
                   sigma drawn per campaign in [0.15, 0.35] rad/s, floored at 0, quantised
                   to 0.125 rad/s; a wheel at rest reads exactly 0
omega_c_rad_s      30-tooth wheel on the clutch (primary) shaft, same processing; no direction
                   detection (reads |omega|)
t_s                the values are taken at the TCU's 10 ms task instants; the logger's time
                   stamp is that instant + U(-1.5, 1.5) ms (less for fast logging), t_s[0] = 0
T_e_Nm             ECU torque estimate, logged ``torque_delay_samples`` (1 or 2 per campaign)
                   samples late, 1 N m resolution
x_to_mm            actuator position sensor + N(0, 0.015 mm), 0.01 mm resolution (optional);
                   it sits on the actuator, upstream of the release linkage
x_to_ref_mm        the TCU's position command, held from its sample to the next, 1 um steps
gear               engaged gear (0 in neutral) at the sample instant
theta_cm/cs_C      the TCU's thermal estimate: truth through a first-order lag (1-2 s per
                   campaign), sampled about once a second (period 0.9-1.1 s per campaign) with
                   N(0, 1.5 C), held, 0.1 C resolution (optional)
theta_a_C          ambient, constant per campaign
T_fc_ref_Nm        the clutch torque the TCU's map associates with its command, 0.1 N m
=================  ==========================================================================

The TCU reads the same speed values as the logger (one measurement, two users).
"""

from __future__ import annotations

import math

import numpy as np

from .truth import njit

#: edge ring buffer length per wheel
NB = 256
ENGINE_TEETH = 60          # positions on the flywheel wheel
ENGINE_MISSING = 2         # ... of which this many are missing (60-2)
CLUTCH_TEETH = 30
SPEED_WINDOW_S = 0.01
EDGE_TIMEOUT_S = 0.3
SPEED_QUANTUM_RAD_S = 0.125
TORQUE_QUANTUM_NM = 1.0
POSITION_NOISE_MM = 0.015
POSITION_QUANTUM_MM = 0.01
COMMAND_QUANTUM_MM = 0.001
TEMPERATURE_NOISE_C = 1.5
TEMPERATURE_QUANTUM_C = 0.1
JITTER_S = 0.0015

# meta: count, travelled angle, pitch, positions per revolution, missing positions
M_COUNT, M_S, M_PITCH, M_NPOS, M_NMISS = range(5)


@njit
def _missing(k, meta):
    npos = meta[M_NPOS]
    pos = k - npos * math.floor(k / npos)
    return pos >= npos - meta[M_NMISS] - 0.5


@njit
def _push(times, pos, meta, t, k):
    i = int(meta[M_COUNT]) % NB
    times[i] = t
    pos[i] = k
    meta[M_COUNT] += 1.0


@njit
def wheel_init(times, pos, meta, teeth, missing, s0, omega0, t0):
    """Start a wheel at travelled angle s0 [rad] at time t0, with the edges a wheel turning
    at the constant speed omega0 [rad/s] would have left in the buffer."""
    meta[M_COUNT] = 0.0
    meta[M_S] = s0
    meta[M_PITCH] = 2.0 * math.pi / teeth
    meta[M_NPOS] = teeth
    meta[M_NMISS] = missing
    if omega0 <= 0.0:
        return
    pitch = meta[M_PITCH]
    k_last = math.floor(s0 / pitch)
    n_back = min(NB - 1, int(EDGE_TIMEOUT_S * omega0 / pitch) + 2)
    for j in range(n_back, -1, -1):
        k = k_last - j
        if not _missing(k, meta):
            _push(times, pos, meta, t0 - (s0 - k * pitch) / omega0, k)


@njit
def wheel_advance(times, pos, meta, s1, t0, h):
    """Register the tooth edges passed while the travelled angle went meta[S] -> s1 over
    [t0, t0 + h] (edge times interpolated linearly)."""
    s0 = meta[M_S]
    if s1 <= s0:
        return
    pitch = meta[M_PITCH]
    k0 = math.floor(s0 / pitch) + 1
    k1 = math.floor(s1 / pitch)
    k = k0
    while k <= k1:
        if not _missing(k, meta):
            _push(times, pos, meta, t0 + h * (k * pitch - s0) / (s1 - s0), k)
        k += 1
    meta[M_S] = s1


@njit
def wheel_read(times, pos, meta, t):
    """Speed [rad/s] the control unit computes at time t from the edges it has seen."""
    n = int(meta[M_COUNT])
    if n < 2:
        return 0.0
    pitch = meta[M_PITCH]
    last = (n - 1) % NB
    t_last = times[last]
    if t - t_last > EDGE_TIMEOUT_S:
        return 0.0
    first = last
    m = 1
    while m < min(n, NB):
        j = (n - 1 - m) % NB
        if times[j] < t - SPEED_WINDOW_S:
            break
        first = j
        m += 1
    if first != last:
        return (pos[last] - pos[first]) * pitch / (t_last - times[first])
    prev = (n - 2) % NB
    w = (pos[last] - pos[prev]) * pitch / max(t_last - times[prev], 1e-9)
    if t > t_last:
        w = min(w, pitch / (t - t_last))
    return w


@njit
def quantise(v, q):
    return q * math.floor(v / q + 0.5)


@njit
def reading(w, noise):
    """The logged / TCU speed value: tooth-wheel speed + noise, never negative (no direction
    detection), quantised; a wheel at rest (no edges) reads exactly 0."""
    if w <= 0.0:
        return 0.0
    return quantise(max(w + noise, 0.0), SPEED_QUANTUM_RAD_S)


# --------------------------------------------------------------------------------------
# Logger (Python): stamps, delays, resolution of the channels the loop does not quantise
# --------------------------------------------------------------------------------------


def time_stamps(n: int, period: float, rng: np.random.Generator) -> np.ndarray:
    """Logger stamps: the sample instants k * period plus U(-J, J) jitter, t_s[0] = 0."""
    jit = min(JITTER_S, 0.3 * period)
    t = np.arange(n) * period + rng.uniform(-jit, jit, n)
    t[0] = 0.0
    return np.round(t, 6)


def delayed(values: np.ndarray, delay: int, before: float) -> np.ndarray:
    """values logged ``delay`` samples late; the first samples carry the value before t = 0."""
    out = np.empty_like(values)
    out[delay:] = values[:len(values) - delay]
    out[:delay] = before
    return out


def position_reading(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Actuator position sensor: noise and resolution."""
    v = x + rng.normal(0.0, POSITION_NOISE_MM, x.shape)
    return np.round(np.round(v / POSITION_QUANTUM_MM) * POSITION_QUANTUM_MM, 6)


def resolution(values: np.ndarray, quantum: float) -> np.ndarray:
    return np.round(np.round(values / quantum) * quantum, 6)

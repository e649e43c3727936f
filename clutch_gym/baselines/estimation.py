"""State and parameter estimators for the offset-free and adaptive MPCs (issue 13).

* :class:`DisturbanceKalmanFilter`: a Kalman filter on the ZOH driveline the MPC predicts
  with (``clutch_gym.physics.driveline.discrete_model``), augmented with two constant
  (random-walk) input-disturbance torques d = (d_e, d_fc) [N m] that the plant adds to the
  requests (T_e, T_fc). The model switches with the MPC's (1st / 2nd gear slipping, engaged).
  Estimating d is what makes the MPC offset-free: whatever the clutch really transmits, the
  controller predicts with u + d; filtering the speeds through the model is what keeps the
  sensor noise out of the torques.
* :class:`ClutchMapEstimator`: an extended Kalman filter with exponential forgetting (an
  extended RLS) on two parameters of the clutch-torque map, a friction scale s and a kiss-point
  advance dx [mm], from the engine-shaft torque balance. The map is the plant's own eq. (4) at
  the TCU's calibration temperature, shifted and scaled; it never sees a true temperature.

Shapes: speeds (2,) = (omega_e, omega_c) rad/s; torques N m; the augmented state is
z = (omega_e, omega_c, d_e, d_fc) (4,).
"""

from __future__ import annotations

import numpy as np

from clutch_gym import layout as L
from clutch_gym.physics.clutch import clutch_torque
from clutch_gym.physics.driveline import discrete_model
from clutch_gym.tcu import position_for_torque_thermal


def augmented_model(pv: np.ndarray, gear: int, engaged: bool, dt: float):
    """(A, B, E) of the driveline augmented with input disturbances, z = (x, d), (4,).

    x+ = a x + b_u (u + d) + e w, d+ = d, with (a, b_u, e) the plant's ZOH model of
    :func:`~clutch_gym.physics.driveline.discrete_model` (b_u: the T_e and T_fc columns, e the
    T_w column). A (4, 4), B (4, 2), E (4, 1). Engaged, the T_fc column of b_u is zero, so
    d_fc has no effect there (it is held, not observed).
    """
    a, b, _ = discrete_model(pv, gear, engaged=engaged, dt=dt)
    b_u, e = b[:, :2], b[:, 2:]
    big_a = np.eye(4)
    big_a[:2, :2] = a
    big_a[:2, 2:] = b_u
    big_b = np.zeros((4, 2))
    big_b[:2] = b_u
    big_e = np.zeros((4, 1))
    big_e[:2] = e
    return big_a, big_b, big_e


def load_disturbance_model(pv: np.ndarray, gear: int, engaged: bool, dt: float):
    """(A, B, E) of the driveline with a clutch-torque error and a load disturbance, (4,).

    z = (omega_e, omega_c, d_fc, d_w): the ZOH model of
    :func:`~clutch_gym.physics.driveline.discrete_model` with

        x+ = a x + b_e T_e + b_fc (T_fc + d_fc) + e (T_w + d_w),   d+ = d,

    inputs u = (T_e, T_fc) [N m] with T_e the torque the engine *delivered* (the ECU's
    estimate, known one sample later), d_fc [N m] the error of the clutch torque the plant
    transmits, d_w [N m, at the wheels] the error of the road load the model computes. Why
    this split and not :func:`augmented_model`'s (d_e, d_fc): with T_e measured, the engine
    shaft (engine, flywheel, the clutch's driving side: no compliance anywhere) sees the
    clutch torque alone, so its row is what estimates d_fc; the clutch row then leaves d_w,
    whatever loads the driven side that the rigid model does not know (grade, mass, the
    compliance's transient torque). Engaged, d_fc has no effect (its column is zero; it is
    held, not observed) and d_w lumps every load error of the locked driveline; a slow
    random walk on it (the offset-free MPC's) keeps the compliance's ringing out of it.
    A (4, 4), B (4, 2), E (4, 1).
    """
    a, b, _ = discrete_model(pv, gear, engaged=engaged, dt=dt)
    big_a = np.eye(4)
    big_a[:2, :2] = a
    big_a[:2, 2] = b[:, 1]
    big_a[:2, 3] = b[:, 2]
    big_b = np.zeros((4, 2))
    big_b[:2] = b[:, :2]
    big_e = np.zeros((4, 1))
    big_e[:2, 0] = b[:, 2]
    return big_a, big_b, big_e


class DisturbanceKalmanFilter:
    """Kalman filter on z = (omega_e, omega_c, d_e, d_fc) with switched models.

    ``models``: key -> (A, B, E) of :func:`augmented_model`. Noise (standard deviations):
    ``speed_noise_rad_s`` of each speed measurement (R = sigma^2 I, 2 x 2);
    ``speed_process_rad_s`` per step on the speeds (what the rigid model misses between
    samples); ``disturbance_process_Nm`` (2,) per step on (d_e, d_fc) (how fast the torque
    mismatch may drift: a random walk); ``disturbance_prior_Nm`` (2,) the prior on d, also
    restored when the model switches (the disturbance of one model is not the other's).
    """

    def __init__(self, models: dict, speed_noise_rad_s: float, speed_process_rad_s: float,
                 disturbance_process_Nm, disturbance_prior_Nm):
        self.models = models
        self.r = np.eye(2) * float(speed_noise_rad_s) ** 2
        self.q = np.diag([speed_process_rad_s ** 2, speed_process_rad_s ** 2,
                          *(np.asarray(disturbance_process_Nm, dtype=float) ** 2)])
        self.p_d0 = np.diag(np.asarray(disturbance_prior_Nm, dtype=float) ** 2)
        self.c = np.hstack([np.eye(2), np.zeros((2, 2))])
        self.z: np.ndarray | None = None
        self.p: np.ndarray | None = None
        self.key = None

    def reset(self) -> None:
        self.z = None
        self.p = None
        self.key = None

    def update(self, y: np.ndarray, r: np.ndarray | None = None) -> np.ndarray:
        """Measurement update with the speeds y (2,); the first call initialises z from y,
        d = 0. ``r`` (2, 2): this sample's measurement covariance [(rad/s)^2] instead of the
        one built in (a measurement whose composition changes with the gear). Returns the
        filtered z (4,)."""
        y = np.asarray(y, dtype=float)
        r = self.r if r is None else np.asarray(r, dtype=float)
        if self.z is None:
            self.z = np.array([y[0], y[1], 0.0, 0.0])
            self.p = np.zeros((4, 4))
            self.p[:2, :2] = r
            self.p[2:, 2:] = self.p_d0
            return self.z
        c, p = self.c, self.p
        s = c @ p @ c.T + r
        k = np.linalg.solve(s, c @ p).T  # P C' S^-1 (S symmetric)
        self.z = self.z + k @ (y - c @ self.z)
        ikc = np.eye(4) - k @ c
        self.p = ikc @ p @ ikc.T + k @ r @ k.T  # Joseph form: stays symmetric PSD
        return self.z

    def predict(self, key, u: np.ndarray, w: float, speed_process_scale=(1.0, 1.0)) -> None:
        """Time update to the next sample with model ``key``, inputs u (2,) = (T_e, T_fc)
        requested [N m] and load w = T_w [N m]. ``speed_process_scale`` (2,) multiplies the
        speeds' process noise (e.g. where the model does not hold: the gearbox in neutral)."""
        a, b, e = self.models[key]
        if key != self.key:
            if self.key is not None:  # a new model: its disturbance starts uncertain again
                self.p[2:, :] = 0.0
                self.p[:, 2:] = 0.0
                self.p[2:, 2:] = self.p_d0
            self.key = key
        self.z = a @ self.z + b @ u + e[:, 0] * w
        q = self.q.copy()
        q[0, 0] *= speed_process_scale[0] ** 2
        q[1, 1] *= speed_process_scale[1] ** 2
        self.p = a @ self.p @ a.T + q

    @property
    def speeds(self) -> np.ndarray:
        return self.z[:2]

    @property
    def disturbance(self) -> np.ndarray:
        return self.z[2:]


def engine_side_clutch_torque(omega_e0: float, omega_e1: float, t_e: float,
                              a: np.ndarray, b: np.ndarray) -> float:
    """Clutch torque [N m] over one step from the engine shaft's ZOH balance.

    The engine row of the slipping model (a, b of ``discrete_model``: b columns T_e, T_fc,
    T_w) is omega_e1 = a00 omega_e0 + b00 T_e + b01 T_fc; solved for T_fc. It holds in every
    gear (the engine does not see the gearbox), and needs only the two engine-speed samples and
    the engine-torque estimate.
    """
    return (omega_e1 - a[0, 0] * omega_e0 - b[0, 0] * t_e) / b[0, 1]


#: Step of the central difference of the clutch map for dT/dx_to, mm
_DX_MM = 1e-3


class ClutchMapEstimator:
    """Extended RLS / EKF on theta = (s, dx) of the corrected torque map

        T_fc = s * clutch_torque(x_to + dx, theta_ref, theta_ref, slip)

    (eq. 4 of the plant at the TCU's calibration temperature theta_ref, for both facing and
    cushion: the TCU's cold clutch, with the slip dependence of mu). s [-] lumps the friction
    fade and any mu spread; dx [mm] is the kiss-point advance (a hot cushion kisses earlier,
    so the clutch acts as if the bearing were dx further in). Shapes: theta (2,), P (2, 2).

    ``torque_noise_Nm``: std of one torque measurement; ``forgetting``: lambda of P <- P /
    lambda per update (memory ~ 1 / (1 - lambda) samples), with P capped at its prior so it
    cannot wind up while the clutch is not excited; ``prior_std`` (2,) of (s, dx);
    ``bounds`` ((s_lo, s_hi), (dx_lo, dx_hi)); ``iterations`` of the iterated EKF update.
    """

    def __init__(self, pv: np.ndarray, torque_noise_Nm: float = 15.0, forgetting: float = 0.995,
                 prior_std=(0.3, 0.3), bounds=((0.05, 2.0), (-0.5, 1.0)), iterations: int = 3):
        self.pv = pv
        self.iterations = int(iterations)
        self.theta_ref = float(pv[L.TCU_CALIBRATION_TEMPERATURE_C])
        self.r = float(torque_noise_Nm) ** 2
        self.lam = float(forgetting)
        self.p0 = np.diag(np.asarray(prior_std, dtype=float) ** 2)
        self.bounds = np.asarray(bounds, dtype=float)
        self.stroke = (float(pv[L.ACTUATOR_STROKE_MIN_MM]), float(pv[L.ACTUATOR_STROKE_MAX_MM]))
        self.reset()

    def reset(self) -> None:
        self.theta = np.array([1.0, 0.0])
        self.p = self.p0.copy()
        self.updates = 0

    def cold_map(self, x_to_mm: float, slip_rad_s: float) -> float:
        """The TCU's cold clutch torque [N m] at bearing position x_to [mm] and slip [rad/s]."""
        t = self.theta_ref
        return float(clutch_torque(x_to_mm, t, t, abs(slip_rad_s), self.pv))

    def torque(self, x_to_mm: float, slip_rad_s: float) -> float:
        """The corrected map: estimated clutch torque [N m]."""
        s, dx = self.theta
        return s * self.cold_map(x_to_mm + dx, slip_rad_s)

    def update(self, x_to_mm: float, slip_rad_s: float, torque_Nm: float) -> None:
        """One measurement: the clutch torque magnitude [N m] transmitted while slipping."""
        prior, p = self.theta, self.p
        theta = prior
        # iterated EKF (Gauss-Newton on prior + this sample): the map is strongly nonlinear
        # in dx (progressive cushion) and s, dx trade off along a curved valley; one
        # linearisation far from the optimum leaves the plain EKF overconfident and biased
        for _ in range(self.iterations):
            s, dx = theta
            g = self.cold_map(x_to_mm + dx, slip_rad_s)
            dg = (self.cold_map(x_to_mm + dx + _DX_MM, slip_rad_s)
                  - self.cold_map(x_to_mm + dx - _DX_MM, slip_rad_s)) / (2.0 * _DX_MM)
            jac = np.array([g, s * dg])
            ph = p @ jac
            k = ph / (jac @ ph + self.r)
            theta = prior + k * (torque_Nm - s * g - jac @ (prior - theta))
            theta = np.clip(theta, self.bounds[:, 0], self.bounds[:, 1])
        self.theta = theta
        p = (p - np.outer(k, ph)) / self.lam
        p = 0.5 * (p + p.T)
        # cap at the prior: without excitation forgetting would let P grow without bound;
        # scaling the whole matrix keeps it positive definite
        grow = float(np.max(np.diag(p) / np.diag(self.p0)))
        self.p = p / grow if grow > 1.0 else p
        self.updates += 1

    def capacity(self, slip_rad_s: float) -> float:
        """Largest torque [N m] the clutch carries fully closed, by the corrected map."""
        return self.torque(self.stroke[1], slip_rad_s)

    def position_for_torque(self, torque_Nm: float, slip_rad_s: float) -> float:
        """x_to_ref [mm] for a clutch torque [N m] on the corrected map (its inverse)."""
        s, dx = self.theta
        t = self.theta_ref
        x = position_for_torque_thermal(torque_Nm / s, t, t, abs(slip_rad_s), self.pv) - dx
        return min(max(x, self.stroke[0]), self.stroke[1])


__all__ = ["ClutchMapEstimator", "DisturbanceKalmanFilter", "augmented_model",
           "engine_side_clutch_torque", "load_disturbance_model"]

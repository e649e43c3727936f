"""Torsional compliance of the vehicle-fidelity driveline: clutch-disc damper and half-shafts.

The paper's driveline is rigid. With ``fidelity="vehicle"`` the clutch disc drives the
wheels through two Kelvin-Voigt elements in series:

* the clutch-disc damper, at the disc: a two-stage spring (idle stage k1 up to +-phi_1, drive
  stage k2 beyond) that runs onto a stiff stop at +-phi_stop, with viscous damping c_d;
* the half-shafts (both, with the tyres' torsion), at the wheels: k_s, c_s.

The gearbox inertias are lumped to the ends (J_a1 with the disc, J_a2 with the wheels), so the
node between the two elements is massless: it carries the same torque on both sides,
``r T_d = T_s`` with r the total ratio, and its position splits the relative rotation
``omega_c / r - omega_w`` between the twists. Their local mode lies far above the shuffle
(hundreds of Hz) and would need a much smaller step; the massless node removes it and leaves
a first-order split, stepped linearly implicit (stable at any stiffness, also on the stop).

States: ``phi_d`` (damper twist at the disc, rad), ``phi_s`` (shaft twist at the wheels, rad).
With the gearbox in neutral, nothing holds the node: both elements relax to zero torque.
"""

import numpy as np

from clutch_gym import layout as L
from clutch_gym._jit import njit


@njit
def _damper_curve(pv):
    """(idle, drive, stop stiffness [N m/rad], idle-stage and stop angles [rad])."""
    return (pv[L.COMPLIANCE_DAMPER_STAGE1_STIFFNESS_NM_RAD],
            pv[L.COMPLIANCE_DAMPER_STAGE2_STIFFNESS_NM_RAD],
            pv[L.COMPLIANCE_DAMPER_STOP_STIFFNESS_NM_RAD],
            pv[L.COMPLIANCE_DAMPER_STAGE1_ANGLE_RAD],
            pv[L.COMPLIANCE_DAMPER_STOP_ANGLE_RAD])


@njit
def damper_spring_torque(phi, pv):
    """Spring torque of the clutch-disc damper [N m] at twist ``phi`` [rad] (odd in phi)."""
    k1, k2, k3, a1, a2 = _damper_curve(pv)
    x = abs(phi)
    if x <= a1:
        t = k1 * x
    elif x <= a2:
        t = k1 * a1 + k2 * (x - a1)
    else:
        t = k1 * a1 + k2 * (a2 - a1) + k3 * (x - a2)
    return np.sign(phi) * t


@njit
def damper_stiffness(phi, pv):
    """Local slope d T / d phi of the damper spring [N m/rad]."""
    x = abs(phi)
    if x <= pv[L.COMPLIANCE_DAMPER_STAGE1_ANGLE_RAD]:
        return pv[L.COMPLIANCE_DAMPER_STAGE1_STIFFNESS_NM_RAD]
    if x <= pv[L.COMPLIANCE_DAMPER_STOP_ANGLE_RAD]:
        return pv[L.COMPLIANCE_DAMPER_STAGE2_STIFFNESS_NM_RAD]
    return pv[L.COMPLIANCE_DAMPER_STOP_STIFFNESS_NM_RAD]


@njit
def damper_twist_for_torque(torque, pv):
    """Inverse of :func:`damper_spring_torque`: the twist [rad] that carries ``torque``."""
    k1, k2, k3, a1, a2 = _damper_curve(pv)
    t = abs(torque)
    t1 = k1 * a1
    t2 = t1 + k2 * (a2 - a1)
    if t <= t1:
        x = t / k1
    elif t <= t2:
        x = a1 + (t - t1) / k2
    else:
        x = a2 + (t - t2) / k3
    return np.sign(torque) * x


@njit
def damper_potential_J(phi, pv):
    """Energy stored in the damper spring [J] at twist ``phi`` (the integral of its torque)."""
    k1, k2, k3, a1, a2 = _damper_curve(pv)
    x = abs(phi)
    if x <= a1:
        return 0.5 * k1 * x * x
    e1 = 0.5 * k1 * a1 * a1
    t1 = k1 * a1
    if x <= a2:
        d = x - a1
        return e1 + t1 * d + 0.5 * k2 * d * d
    d2 = a2 - a1
    e2 = e1 + t1 * d2 + 0.5 * k2 * d2 * d2
    d = x - a2
    return e2 + (t1 + k2 * d2) * d + 0.5 * k3 * d * d


@njit
def compliance_potential_J(phi_d, phi_s, pv):
    """Energy stored in both springs [J]."""
    return (damper_potential_J(phi_d, pv)
            + 0.5 * pv[L.COMPLIANCE_HALFSHAFT_STIFFNESS_NM_RAD] * phi_s * phi_s)


@njit
def shaft_torque(phi_d, phi_s, rel_rate, ratio, pv):
    """Torque the compliance transmits at the wheels [N m] (r times the damper's torque).

    ``rel_rate`` = omega_c / r - omega_w [rad/s]. The massless node's equilibrium,
    r (K_d(phi_d) + c_d dphi_d) = k_s phi_s + c_s dphi_s with dphi_d / r + dphi_s = rel_rate,
    fixes the split of the rate and so the damping torques.
    """
    k_s = pv[L.COMPLIANCE_HALFSHAFT_STIFFNESS_NM_RAD]
    c_s = pv[L.COMPLIANCE_HALFSHAFT_DAMPING_NMS_RAD]
    c_d = pv[L.COMPLIANCE_DAMPER_DAMPING_NMS_RAD]
    rate_d = ((k_s * phi_s + c_s * rel_rate - ratio * damper_spring_torque(phi_d, pv))
              / (ratio * c_d + c_s / ratio))
    return k_s * phi_s + c_s * (rel_rate - rate_d / ratio)


@njit
def compliance_step(phi_d, phi_s, rel_rate, ratio, h, pv):
    """Advance both twists over h [s] at the mean relative rate ``rel_rate`` (in gear).

    Linearly implicit Euler on the split (the damper's local slope is the Jacobian), so the
    stop cannot make it unstable; the total twist phi_d / r + phi_s moves by exactly
    rel_rate * h. Returns (phi_d, phi_s).
    """
    k_s = pv[L.COMPLIANCE_HALFSHAFT_STIFFNESS_NM_RAD]
    c_s = pv[L.COMPLIANCE_HALFSHAFT_DAMPING_NMS_RAD]
    c_d = pv[L.COMPLIANCE_DAMPER_DAMPING_NMS_RAD]
    den = ratio * c_d + c_s / ratio
    num = k_s * (phi_s + rel_rate * h) + c_s * rel_rate - ratio * damper_spring_torque(phi_d, pv)
    delta = num / (den / h + k_s / ratio + ratio * damper_stiffness(phi_d, pv))
    return phi_d + delta, phi_s + rel_rate * h - delta / ratio


@njit
def compliance_relax(phi_d, phi_s, h, pv):
    """Both elements relax with nothing holding the node (gearbox in neutral) over h [s].

    The shaft's decay is exact; the damper's is linearly implicit. Returns (phi_d, phi_s).
    """
    k_s = pv[L.COMPLIANCE_HALFSHAFT_STIFFNESS_NM_RAD]
    c_s = pv[L.COMPLIANCE_HALFSHAFT_DAMPING_NMS_RAD]
    c_d = pv[L.COMPLIANCE_DAMPER_DAMPING_NMS_RAD]
    phi_s = phi_s * np.exp(-h * k_s / c_s)
    phi_d = phi_d - h * damper_spring_torque(phi_d, pv) / (c_d + h * damper_stiffness(phi_d, pv))
    return phi_d, phi_s


def first_mode_hz(pv: np.ndarray, gear: int, locked: bool = True) -> float:
    """Undamped first (shuffle) mode of the compliant driveline in ``gear``, Hz.

    Drive-stage damper in series with the shafts, between the engine side (locked: engine,
    disc and primary shaft; slipping: disc and primary shaft) referred to the wheels and the
    wheel side (vehicle mass, wheels, J_a2).
    """
    from clutch_gym.physics.driveline import (
        engine_inertia,
        primary_side_inertia,
        total_ratio,
        wheel_side_inertia,
    )

    r = float(total_ratio(gear, pv))
    j_up = (float(primary_side_inertia(pv)) + (float(engine_inertia(pv)) if locked else 0.0))
    j_up *= r * r
    j_w = float(wheel_side_inertia(pv))
    k = 1.0 / (1.0 / pv[L.COMPLIANCE_HALFSHAFT_STIFFNESS_NM_RAD]
               + 1.0 / (pv[L.COMPLIANCE_DAMPER_STAGE2_STIFFNESS_NM_RAD] * r * r))
    return float(np.sqrt(k * (1.0 / j_up + 1.0 / j_w)) / (2.0 * np.pi))

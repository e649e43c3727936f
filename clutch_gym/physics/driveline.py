"""The 2-DOF switched driveline of paper eq. (5)-(10), its road load and its linear models.

State 1 is the engine + flywheel speed omega_e, state 2 the clutch-disc / primary-shaft speed
omega_c (physics_params.md §1 item 2); wheel speed is omega_c / r in gear. Eq. (6) at the
primary shaft, with J_v(r) = J_a1 + (J_a2 + J_w)/r^2 (eq. 7) and J_w = J_wheels + m R_w^2 so
the vehicle's mass is in the model (§1 item 3):

    (J_e + J_f) dw_e/dt = T_e - b_e w_e - T_fc                    (5)
    (J_c + J_v(r)) dw_c/dt = T_fc - b_g w_c - T_w / r              (6)
    (J_e + J_f + J_c + J_v(r)) dw_e/dt = T_e - (b_e + b_g) w_e - T_w / r   (8, locked)

The compiled plant integrates these; :func:`linear_model` and :func:`discrete_model` hand the
same equations, built from the same functions, to model-based controllers (eq. 9-10).
"""

import numpy as np
import scipy.linalg

from clutch_gym import layout as L
from clutch_gym._jit import njit


@njit
def total_ratio(gear, pv):
    """r of eq. (6): gearbox ratio of gear 1 or 2 times the final drive."""
    return pv[L.DRIVELINE_GEAR_RATIOS + gear - 1] * pv[L.DRIVELINE_FINAL_DRIVE_RATIO]


@njit
def engine_inertia(pv):
    """J_e + J_f, kg m^2."""
    return pv[L.DRIVELINE_ENGINE_INERTIA_KG_M2] + pv[L.DRIVELINE_FLYWHEEL_INERTIA_KG_M2]


@njit
def wheel_side_inertia(pv):
    """J_a2 + J_w at the wheels, J_w = wheels and axles + m R_w^2 (vehicle mass), kg m^2."""
    r_w = pv[L.VEHICLE_WHEEL_RADIUS_M]
    return (pv[L.DRIVELINE_SECONDARY_INERTIA_KG_M2] + pv[L.VEHICLE_WHEEL_INERTIA_KG_M2]
            + pv[L.VEHICLE_MASS_KG] * r_w * r_w)


@njit
def primary_side_inertia(pv):
    """J_c + J_a1: what the clutch drives with the gearbox in neutral, kg m^2."""
    return pv[L.DRIVELINE_CLUTCH_INERTIA_KG_M2] + pv[L.DRIVELINE_PRIMARY_SHAFT_INERTIA_KG_M2]


@njit
def clutch_side_inertia(ratio, pv):
    """J_c + J_v(r) of eq. (6)-(7) in gear with total ratio r, kg m^2."""
    return primary_side_inertia(pv) + wheel_side_inertia(pv) / (ratio * ratio)



@njit
def locked_shaft_torque(net_torque, road_torque, ratio, pv):
    """Torque at the wheels [N m] that the shafts of a driveline locked in gear (total ratio
    ``ratio``) carry while the net engine torque ``net_torque`` (T_e - (b_e + b_g) w_e, N m)
    accelerates it against ``road_torque`` (T_w of :func:`road_load_torque`, N m): eq. (8)
    split at the shafts, the engine and primary side J_p = J_e + J_f + J_c + J_a1 and the
    wheel side J_ws of :func:`wheel_side_inertia` sharing one acceleration,

        T_s = (r J_ws T_net + r^2 J_p T_w) / (r^2 J_p + J_ws).

    In steady driving (T_net = T_w / r) it is the road load."""
    j_p = engine_inertia(pv) + primary_side_inertia(pv)
    j_ws = wheel_side_inertia(pv)
    return (ratio * j_ws * net_torque + ratio * ratio * j_p * road_torque) / (
        ratio * ratio * j_p + j_ws)

@njit
def road_load_torque(omega_w, pv):
    """Load torque T_w at the wheels [N m] at wheel speed omega_w [rad/s].

    Rolling resistance (regularised through zero speed so a vehicle at rest stays at rest),
    aerodynamic drag and grade.
    """
    r_w = pv[L.VEHICLE_WHEEL_RADIUS_M]
    v = r_w * omega_w
    weight = pv[L.VEHICLE_MASS_KG] * pv[L.VEHICLE_GRAVITY_M_S2]
    grade = pv[L.VEHICLE_ROAD_GRADE_RAD]
    rolling = pv[L.VEHICLE_ROLLING_RESISTANCE] * weight * np.cos(grade) * np.tanh(v / 0.05)
    aero = 0.5 * pv[L.VEHICLE_AIR_DENSITY_KG_M3] * pv[L.VEHICLE_DRAG_AREA_M2] * v * np.abs(v)
    return r_w * (rolling + aero + weight * np.sin(grade))


def linear_model(pv: np.ndarray, gear: int, engaged: bool):
    """Continuous (A, B, C) of eq. (9) for x = (w_e, w_c), u = (T_e, T_fc, T_w), y = x.

    Slipping: eq. (5)-(6). Engaged: eq. (8) for both states (w_c = w_e); T_fc then has no
    effect (its column of B is zero). T_w is the wheel load torque of :func:`road_load_torque`.
    """
    r = float(total_ratio(gear, pv))
    j_e = float(engine_inertia(pv))
    j_c = float(clutch_side_inertia(r, pv))
    b_e = pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD]
    b_g = pv[L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD]
    if engaged:
        j = j_e + j_c
        a = np.array([[-(b_e + b_g) / j, 0.0], [0.0, -(b_e + b_g) / j]])
        b = np.array([[1.0 / j, 0.0, -1.0 / (r * j)], [1.0 / j, 0.0, -1.0 / (r * j)]])
    else:
        a = np.array([[-b_e / j_e, 0.0], [0.0, -b_g / j_c]])
        b = np.array([[1.0 / j_e, -1.0 / j_e, 0.0], [0.0, 1.0 / j_c, -1.0 / (r * j_c)]])
    return a, b, np.eye(2)


def discrete_model(pv: np.ndarray, gear: int, engaged: bool, dt: float | None = None):
    """Zero-order-hold discretisation (eq. 10) of :func:`linear_model` at dt (default Ts)."""
    if dt is None:
        dt = float(pv[L.SCENARIO_CONTROL_PERIOD_S])
    a, b, c = linear_model(pv, gear, engaged)
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a
    block[:n, n:] = b
    phi = scipy.linalg.expm(block * dt)
    return phi[:n, :n], phi[:n, n:], c

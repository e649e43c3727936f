"""Engine torque: the command's rate limit (paper eq. 13) and the engine's own envelope.

The paper treats T_e as an ideal input bounded by [-50, 250] N m (eq. 11). The plant adds
what a real engine cannot do: more than its full-load curve at the current speed, or less
than its closed-throttle drag (physics_params.md §2.2, assumptions). At vehicle fidelity the
plant also passes the command through an idle governor and a manifold lag
(:func:`idle_governor`, :func:`manifold_lag`), the functions the diagnosis replays a logged
torque request through (``clutch_gym.diagnose.engine_response``).
"""

import numpy as np

from clutch_gym import layout as L
from clutch_gym._jit import njit
from clutch_gym.physics.tables import packed_table


@njit
def full_load_torque(omega_e, pv):
    """Maximum engine torque [N m] at engine speed omega_e [rad/s]."""
    return packed_table(omega_e, pv, L.ENGINE_FULL_LOAD_SPEED_RAD_S, L.ENGINE_FULL_LOAD_TORQUE_NM,
                        L.ENGINE_FULL_LOAD_KNOTS)


@njit
def motoring_torque(omega_e, pv):
    """Closed-throttle (drag) torque [N m], -(T0 + k omega_e), floored at T_e^min.

    Drag opposes rotation: its constant part fades through zero speed (over ~1 rad/s) so an
    engine that has stopped is not driven backwards by its own friction.
    """
    drag = -(pv[L.ENGINE_MOTORING_TORQUE_NM] * np.tanh(omega_e)
             + pv[L.ENGINE_MOTORING_TORQUE_SLOPE_NMS_RAD] * omega_e)
    return np.maximum(drag, pv[L.ENGINE_TORQUE_MIN_NM])


@njit
def engine_torque(command_Nm, previous_Nm, omega_e, dt, pv):
    """Torque the engine delivers over the next period [N m].

    The command is bounded to [T_e^min, T_e^max], moved at most ``torque_rate * dt`` from the
    previous delivered torque, then held inside [motoring, full load] at omega_e.
    """
    step = pv[L.ENGINE_TORQUE_RATE_NM_S] * dt
    t = np.minimum(np.maximum(command_Nm, pv[L.ENGINE_TORQUE_MIN_NM]), pv[L.ENGINE_TORQUE_MAX_NM])
    t = np.minimum(np.maximum(t, previous_Nm - step), previous_Nm + step)
    return np.minimum(np.maximum(t, motoring_torque(omega_e, pv)), full_load_torque(omega_e, pv))


@njit
def delivered_torque(ecu_torque_Nm, pv):
    """Torque at the crank [N m] for the ECU's torque (its estimate, the env's T_e).

    ``delivered_torque_gain * T_e + delivered_torque_offset``; the identity with the paper's
    ideal engine. The diagnosis replay and the plant both go through here.
    """
    return (pv[L.ENGINE_DELIVERED_TORQUE_GAIN] * ecu_torque_Nm
            + pv[L.ENGINE_DELIVERED_TORQUE_OFFSET_NM])


@njit
def idle_governor(omega_e, integral, dt, pv):
    """The idle governor over one period: a PI on the speed deficit below idle that never
    takes torque away, its integral held in [0, max / k_i] (anti-windup). Returns (torque
    added to the request [N m], the new integral [rad])."""
    deficit = pv[L.ENGINE_IDLE_SPEED_RAD_S] - omega_e
    k_i = pv[L.ENGINE_IDLE_GOVERNOR_INTEGRAL_NM_RAD]
    gov_max = pv[L.ENGINE_IDLE_GOVERNOR_MAX_NM]
    integral = integral + deficit * dt
    integral = max(integral, 0.0)
    if k_i > 0.0:
        integral = min(integral, gov_max / k_i)
    governor = min(max(pv[L.ENGINE_IDLE_GOVERNOR_GAIN_NMS_RAD] * deficit + k_i * integral,
                       0.0), gov_max)
    return governor, integral


@njit
def manifold_lag(target_Nm, previous_Nm, dt, pv):
    """The torque target through the manifold's first-order lag over one period [N m]: time
    constant ``torque_lag_rise_s`` while the target lies above the lagged torque,
    ``torque_lag_fall_s`` below (a throttle opens slower than it closes); 0 s = no lag."""
    tau = pv[L.ENGINE_TORQUE_LAG_RISE_S] if target_Nm > previous_Nm else pv[
        L.ENGINE_TORQUE_LAG_FALL_S]
    return target_Nm if tau <= 0.0 else target_Nm + (previous_Nm - target_Nm) * np.exp(-dt / tau)

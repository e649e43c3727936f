"""Per-run tolerances of a test campaign (``tolerances=True``): every recording's own vehicle
mass and road grade, and one campaign-wide bias of the ECU torque estimate. They are nuisance,
not effects: the sidecars state the nominal values with a ``[tolerance]``, the answer key lists
the draws apart from the effects, and each effect's effect-to-noise ratio is taken with the
tolerances in both arms.

Draws (uniform; streams of their own, so the manoeuvres' streams are the same with or without)

===============  =======================================  ====================================
quantity         draw                                      applied in the truth
===============  =======================================  ====================================
mass factor      U(0.98, 1.02), one per recording          vehicle mass of that run's truth
road grade       U(-0.003, 0.003) rad, one per recording   added to that run's truth grade
ECU torque gain  U(0.98, 1.02), one per case               crank torque = gain x the ECU torque
===============  =======================================  ====================================

``mass_grade`` composes with them: its payload multiplies the run's mass, its grade adds to
the run's grade. The ECU gain multiplies the torque the engine delivers for the ECU's
estimate (with ``engine_torque_bias_delay``: ``g (1 + b) T_ecu(t - d) + T0``); the logged
``T_e_Nm`` stays the ECU's own estimate, the value the driver/TCU see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clutch_gym import layout as L
from clutch_gym.diagnose.synth.effects import _P0, E_ENG_GAIN

__all__ = ["MASS_TOLERANCE", "ROAD_GRADE_TOLERANCE_RAD", "ECU_TORQUE_TOLERANCE", "Nuisance"]

MASS_TOLERANCE = 0.02             # relative half-width of the per-run mass draw
ROAD_GRADE_TOLERANCE_RAD = 0.003  # half-width of the per-run grade draw, rad (0.3 %)
ECU_TORQUE_TOLERANCE = 0.02       # relative half-width of the campaign's ECU torque bias
_STREAM = 3  # random streams [seed, 3, ...] (manoeuvres: [seed, 1, i] and [seed, 2, i])


@dataclass(frozen=True)
class Nuisance:
    """One run's tolerance draws: its mass factor and grade, and the case's ECU torque gain."""

    mass_factor: float
    road_grade_rad: float
    ecu_torque_gain: float

    @property
    def mass_kg(self) -> float:
        """The run's vehicle mass before any concealed payload (``mass_grade``), kg."""
        return _P0.vehicle.mass_kg * self.mass_factor


def _ecu_torque_gain(seed: int) -> float:
    rng = np.random.default_rng([seed, _STREAM, 0])
    return float(rng.uniform(1.0 - ECU_TORQUE_TOLERANCE, 1.0 + ECU_TORQUE_TOLERANCE))


def _draw(seed: int, kind: int, i: int, ecu_torque_gain: float) -> Nuisance:
    """Manoeuvre i of a kind (0 launch, 1 upshift): its own stream, so a run's draws do not
    depend on how many runs the case has."""
    rng = np.random.default_rng([seed, _STREAM, kind + 1, i])
    mass = float(rng.uniform(1.0 - MASS_TOLERANCE, 1.0 + MASS_TOLERANCE))
    grade = float(rng.uniform(-ROAD_GRADE_TOLERANCE_RAD, ROAD_GRADE_TOLERANCE_RAD))
    return Nuisance(mass, grade, ecu_torque_gain)


def _apply(nuisance: Nuisance, ev: np.ndarray, pv: np.ndarray) -> None:
    """Put a run's draws into its (copied) effect vector and truth parameter row, on top of
    the effects already there."""
    pv[L.VEHICLE_MASS_KG] *= nuisance.mass_factor
    pv[L.VEHICLE_ROAD_GRADE_RAD] += nuisance.road_grade_rad
    ev[E_ENG_GAIN] *= nuisance.ecu_torque_gain


def _sidecar_tolerance() -> dict:
    """The ``[tolerance]`` a test engineer states for every run (about the [known] values)."""
    return {"mass_kg": MASS_TOLERANCE * _P0.vehicle.mass_kg,
            "road_grade_rad": ROAD_GRADE_TOLERANCE_RAD}

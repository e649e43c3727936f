"""The suite: 31 cases, fixed seeds, FROZEN effect sizes (tuned once by tune.py to land the
effect-to-noise ratio near ``target``; never re-tuned after freezing).  Cases 1-30 are the
original suite; case 31 (friction_gradient_judder) was appended later and is simulated in its
own batch (``batch_of``) so that the first 30 stay bit-identical."""

# (effect name or None, kind, target effect-to-noise used for tuning, FROZEN size)
# sizes frozen after tune.py (see README); do not re-tune
CASES = [
    (None, "null", 0, 0.0),
    ("fade_logistic", "single", 5.0, 0.3),
    ("shaft_linear", "single", 6.0, 18000.0),
    ("slip_negative_saturating", "single", 5.0, 0.0436),
    ("payload_mass", "single", 11.0, 37.0),
    (None, "null", 0, 0.0),
    ("gearbox_backlash", "out_of_library", 6.0, 0.04),
    ("kiss_offset_wear", "single", 7.0, 0.138),
    ("engine_torque_delay", "single", 6.0, 0.03),
    ("actuator_deadtime_lag", "single", 7.0, 0.00705),
    ("cushion_hot_soft_quadratic", "single", 5.5, 0.0906),
    (None, "null", 0, 0.0),
    ("actuator_play_rate", "single", 5.0, 0.065),
    ("fade_knee", "single", 4.0, 0.00134),
    ("clutch_speed_gain", "single", 4.5, 0.00911),
    ("geometric_judder", "out_of_library", 5.0, 0.0401),
    ("kiss_thermal_power15", "single", 4.5, 0.351),
    (None, "null", 0, 0.0),
    ("slip_sqrt_rise", "single", 8.0, 0.013),
    ("open_clutch_drag", "out_of_library", 7.0, 3.58),
    ("shaft_two_stage", "single", 8.0, 4000.0),
    ("engine_speed_loss", "single", 8.0, 1.3),
    ("cushion_linear_blend", "single", 6.0, 0.4),
    ("heavier_flywheel", "out_of_library", 6.0, 0.055),
    (None, "null", 0, 0.0),
    ("rolling_speed_dependent", "single", 10.0, 0.00319),
    ("sliding_acceleration_friction", "out_of_library", 8.0, 0.023),
    ("engine_speed_gain", "single", 8.0, -0.016),
    (None, "null", 0, 0.0),
    ("weak_synchroniser", "out_of_library", 5.0, 0.129),
    # appended after the original 30 (own simulation batch, see batch_of)
    ("friction_gradient_judder", "out_of_library", 8.0, 0.0132),
]

#: cases 1..N_ORIGINAL form the original suite, simulated together in one batch
N_ORIGINAL = 30


def batch_of(i):
    """Simulation batch of case i.  A batch's end time (its longest run) sets the length of
    every run's TCU noise draw, so a case appended later gets a batch of its own: adding it
    then changes nothing the original cases produce."""
    return 0 if i < N_ORIGINAL else i

# starting sizes for tuning, and whether the effect grows with 1/size (stiffness, rate)
START = {
    "fade_logistic": 0.30, "fade_knee": 1.5e-3, "slip_negative_saturating": 0.053,
    "slip_sqrt_rise": 0.013, "kiss_offset_wear": 0.15, "kiss_thermal_power15": 0.32,
    "cushion_hot_soft_quadratic": 0.10, "cushion_linear_blend": 0.4, "shaft_linear": 18000.0,
    "shaft_two_stage": 4000.0, "actuator_deadtime_lag": 0.006, "actuator_play_rate": 0.08,
    "engine_torque_delay": 0.03, "engine_speed_loss": 1.3, "payload_mass": 37.0,
    "rolling_speed_dependent": 0.0037, "clutch_speed_gain": 0.01, "engine_speed_gain": -0.016,
    "gearbox_backlash": 0.04, "geometric_judder": 0.07, "open_clutch_drag": 3.0,
    "heavier_flywheel": 0.1, "sliding_acceleration_friction": 0.026,
    "weak_synchroniser": 0.2, "friction_gradient_judder": 0.015,
}
INVERSE = {"shaft_linear", "shaft_two_stage"}


def case_id(i):
    return f"indep3_c{i + 1:02d}"


#: a replica's seeds lie this far from the suite's (replica 0: the frozen suite itself)
REPLICA_SEED_STRIDE = 10_000


def case_seed(i, replica=0):
    """Case i's campaign seed; replica r > 0 draws new campaigns (masses, grades, temperatures,
    ECU bias, noise) for the same frozen effects and sizes, on seeds no case used before."""
    return 3000 + 17 * i + REPLICA_SEED_STRIDE * replica


def omit_x(i):          # every 5th case logs no measured position
    return i % 5 == 4


def omit_temps(i):      # every 4th case logs no facing / cushion temperature
    return i % 4 == 3

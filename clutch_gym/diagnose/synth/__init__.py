"""Synthetic test-drive recordings from a higher-fidelity *truth* plant with concealed effects.

The recordings test the model-mismatch diagnosis tool (``shared/reference/mismatch_tool.md``
§6.1 tier 2): a truth simulator that shares the nominal physics *functions* (eq. 4 clutch
torque, cushion curve, friction map, road load, inertias, engine envelope, thermal steps) but
not the plant's integrator drives a closed-loop driver/TCU through launches and 1st -> 2nd
upshifts, and may carry effects the nominal model lacks, in functional forms that differ from
the diagnosis library's (§6.1: "results with exactly matching forms are optimistic").
``answer_key.json`` is for the scorer only; the recordings and sidecars do not name the effect.

Truth plant (no effect = the nominal physics)
---------------------------------------------
* Integrator: Heun (RK2) on steps of at most 0.5 ms (the plant: explicit Euler, 2.5 ms), with
  Karnopp-type stick/slip: locked while the torque needed to stay locked is within the static
  capacity; a slip crossing zero inside a step is located by interpolating the predictor, the
  speeds merge with momentum conserved and the stick test decides again. The synchroniser's
  speed match is located the same way; it starts exactly ``neutral_time`` after gear-out.
* Actuator: the nominal first-order lag, stepped exactly (``physics.actuator``).
* Thermal: facing heat balance and cushion eq. (3) stepped once per control period with the
  period's friction power (``physics.thermal``, the plant's semantics); the fade factor is
  taken at the period's start temperature, as the plant does.
* Gear actuator: the TCU pulls the dog clutch out at its 100 Hz tick once it has asked for the
  new gear and the clutch torque is below ``gear_release_torque``; gear-out is on a sample.
* Timing: control loop and logger share the jittered 100 Hz ticks; commands are held from
  their tick to the next; each period is integrated with its true length.

Manoeuvres (seeded; per case ``n_launch`` launches and ``n_upshift`` upshifts)
-----------------------------------------------------------------------------
* launch (7-9 s): standstill in 1st with the clutch 0.4 mm below the TCU's kiss point, the
  engine on its idle governor; then the governor target rises towards 185-230 rad/s and the
  TCU closes the clutch with a rate-limited slip PI (slip reference to zero in 2-2.8 s); at
  lock-up the clutch closes fully and the driver drives on: throttle, tip-out, tip-in.
  Initial facing temperature spread over 80-300 C, cushion near its eq. (1) steady state.
* upshift (6-8 s): engaged in 1st at 335-365 rad/s; torque handover (engine and clutch torque
  ramp down together), clutch open 1 mm below the kiss point, gear out, synchroniser, gear
  in, clutch closes with slip while the engine is pulled down (0.5-0.8 s), lock-up, then
  throttle, tip-out, tip-in in 2nd. Facing temperature 80-280 C.
The TCU maps its clutch torque request to ``x_to_ref`` with the temperature-blind
:func:`clutch_gym.tcu.position_for_torque` (paper §VIII); the driver's pedal always wobbles by
a few N m (0.3-2 Hz).

Effects (``size`` in [0, 1]: 0 = none, 1 = strong but physically plausible; the parameters
grow linearly with size unless noted; ``slip_stribeck`` also takes negative sizes)

============================  ====================  ===  ===========================================
effect                        family                lib  truth form; parameters at size 1
============================  ====================  ===  ===========================================
fade_exponential              friction_fade         yes  mu *= exp(-((theta_cm - 200 C)/T)^2) above
                                                         200 C; T = 80 C / size (200 C at 0.4)
slip_stribeck                 friction_slip_slope   yes  mu *= 1 + g tanh(v_s / 2 m/s); g = 0.3 size
kiss_drift_quadratic          kiss_point_drift      yes  kiss earlier by o + q ((theta_cs-80)/100)^2
                                                         at the bearing; o = 0.12 mm, q = 0.15 mm
cushion_softening_nonlinear   cushion_stiffness     yes  F *= 1 - k max((theta_cs - 80)/100, 0)^1.5;
                                                         k = 0.15
shaft_compliance              driveline_compliance  yes  drive shaft k, c (zeta 0.1) + 10 N m
                                                         Coulomb; locked-1st mode 3 Hz / sqrt(size)
actuator_deadtime_2nd_order   actuator_dynamics     yes  dead time 60 ms, then two lags
                                                         tau1 = 0.06 s, tau2 = 0.04 s (sum 0.1 s)
engine_torque_bias_delay      engine_torque_error   yes  T_crank(t) = g T_ecu(t - d) + T0;
                                                         g = 0.85, d = 80 ms, T0 = -6 N m
mass_grade                    road_load_error       yes  payload +30 %, grade 0.06 rad (hill-hold
                                                         brake at rest); not in vehicle.toml
speed_sensor_gain             sensor_error          yes  omega_c read as (1 + e) omega_c; e = 0.04
backlash                      out_of_library        no   lash, 4 deg at the wheels, in a stiff
                                                         (12 Hz, zeta 0.3) shaft
open_drag                     out_of_library        no   (d0 + d1 |slip|) across the clutch while
                                                         below the kiss point; 3 N m, 0.02 N m s/rad
judder                        out_of_library        no   mu *= 1 + a sin(2 pi f t + phi) in slip;
                                                         a = 0.3, f = 9 Hz, phi per recording
============================  ====================  ===  ===========================================

Sensor chain (every recording)
------------------------------
===============  =============================================================================
channel          model
===============  =============================================================================
t_s              ticks k * 10 ms + U(-1, 1) ms jitter (t_0 = 0), strictly increasing
omega_e, omega_c truth at t_s + N(0, 0.3 rad/s), quantised to 0.1 rad/s
T_e_Nm           ECU torque estimate of the *previous* period (one-sample delay), 0.5 N m steps
x_to_mm          bearing position + N(0, 0.01 mm), quantised to 0.005 mm (optional)
x_to_ref_mm      the TCU command, held from this sample to the next
gear             engaged gear after this tick's gear logic (0 in neutral)
theta_cm/cs_C    TCU estimates: truth + N(0, 1 C), updated every 0.5 s and held (optional)
theta_a_C        ambient, constant 25 C
T_fc_ref_Nm      clutch torque the TCU asked for (0 while the clutch is held open)
===============  =============================================================================

Per-run tolerances (``tolerances=True``; :mod:`.tolerances`)
------------------------------------------------------------
A test campaign's runs differ in what the parameter file cannot pin down. Each recording gets
its own vehicle mass, nominal x U(0.98, 1.02), and road grade, U(-0.003, 0.003) rad; the
case one ECU torque bias: the engine delivers gain x T_ecu with gain ~ U(0.98, 1.02), while
``T_e_Nm`` logs the ECU's own estimate. Each draw has its own random stream (``[seed, 3,
...]``), so the manoeuvres, ticks and noise are those of the case without tolerances. The
sidecars state what a test engineer knows: ``[known]`` the nominal mass and grade 0 (as
always) and ``[tolerance] mass_kg = 0.02 x nominal``, ``road_grade_rad = 0.003``.
``mass_grade`` composes with the draws (its payload multiplies the run's mass, its grade
adds to the run's grade); every effect-to-noise replay has the tolerances in both arms.

Layout of the package: :mod:`.effects` (specs, effect vector), :mod:`.truth` (compiled truth
plant), :mod:`.driver` (driver/TCU, manoeuvres), :mod:`.sensors` (sensor chain, recordings),
:mod:`.tolerances` (per-run nuisance), :mod:`.case` (closed-loop runs, effect-to-noise,
files, nominal replay), :mod:`.cli` (``synth-recordings``).

A replay that wants the engine torque of the period [t_k, t_k+1) reads ``T_e_Nm[k + 1]``
(:data:`ENGINE_TORQUE_DELAY_SAMPLES`); :func:`replay_nominal` does so. A launch starts with the
bearing at ``x_to_ref_mm[0]``, an upshift locked in 1st with the clutch closed (8 mm).

Answer key
----------
``{"seed", "effects": [{"name", "family", "in_library", "size", "params",
"effect_to_noise", "effect_to_noise_window_max"}], "total_effect_to_noise", ...,
"noise", "recordings"}``, with tolerances also ``"tolerances": true``, ``"ecu_torque_gain"``
and ``"nuisance": {recording: {"mass_kg", "road_grade_rad"}}`` (the draws; ``mass_kg`` before
any ``mass_grade`` payload; the keys are absent without tolerances, so such a case stays byte
for byte the same). ``effect_to_noise`` = RMS over all recordings and both speed
channels of (truth with the effect - truth without it, driven open loop by the same recorded
bearing command, ECU torque and gear request), noise-free sensor readings, over the speed
noise sigma; ``..._window_max`` is the largest such RMS over 0.5 s windows (effects that act
only in part of a manoeuvre, e.g. judder in slip, show there).
"""

# the public API, gathered from the parts (each part's ``__all__``)
from clutch_gym.diagnose.synth import case, cli, driver, effects, sensors, tolerances, truth
from clutch_gym.diagnose.synth.case import *  # noqa: F403
from clutch_gym.diagnose.synth.cli import *  # noqa: F403
from clutch_gym.diagnose.synth.driver import *  # noqa: F403
from clutch_gym.diagnose.synth.effects import *  # noqa: F403
from clutch_gym.diagnose.synth.sensors import *  # noqa: F403
from clutch_gym.diagnose.synth.tolerances import *  # noqa: F403
from clutch_gym.diagnose.synth.truth import *  # noqa: F403

__all__ = [*effects.__all__, *truth.__all__, *driver.__all__, *sensors.__all__,
           *tolerances.__all__, *case.__all__, *cli.__all__]

"""A proving-ground test campaign: the project's second, structurally independent generator of
synthetic test-drive recordings with concealed effects.

It checks the diagnosis tool (``clutch_gym.diagnose``) against data it was not built with: it
shares no code with the tool or with the first generator (``clutch_gym.diagnose.synth``), only
the component functions of :mod:`clutch_gym.physics`, the parameter set
(:mod:`clutch_gym.params`) and the file format (:mod:`clutch_gym.recordings`).

=============  ================================================================================
module         part
=============  ================================================================================
truth          the vehicle: RK4 at 1 ms, Karnopp stick/slip band, optional disc damper and
               lash shaft bodies, exact actuator lag, 10 ms thermal steps, cone synchroniser
driver         driver pedal schedules, engine ECU (pedal map, idle governor), TCU tracking an
               engine-speed target through its own cold torque map; upshift with handover
sensors        tooth-wheel speed measurement (60-2 and 30 teeth), noise, quantisation, logger
               stamps with jitter, delayed ECU torque, the TCU's slow thermal estimate
effects        13 concealed effects (9 families in the library, 4 outside it)
loop           one manoeuvre compiled: truth, sensors, controllers and logger at their rates
campaign       manoeuvres, per-run tolerances, effect-to-noise ratios, files, answer key
cli            ``clutch-gym synth-proving-ground``
=============  ================================================================================

How it differs from the first generator, part by part:

=================  =====================================  =====================================
part               clutch_gym.diagnose.synth              proving_ground
=================  =====================================  =====================================
integrator         Heun, 0.5 ms, located stick/slip       RK4, 1 ms fixed, Karnopp band
controller         slip PI, TCU map clutch_gym.tcu        engine-speed target, own cold map
                                                          table + PI, thermal protection
driver             throttle wobble 0.3-2 Hz               pedal steps/ramps, tip-in/out,
                                                          kick-downs, idle governor
speed sensor       truth at the jittered stamp + N, 0.1   tooth-edge averages (60-2 / 30),
                                                          values at the task instant, stamp
                                                          jitter +-1.5 ms, 0.125 rad/s
torque signal      1 sample late, 0.5 N m                 1-2 samples late, 1 N m, +-2 % gain
temperatures       truth + N(0, 1), 0.5 s hold            1-2 s lag, ~1 s hold, N(0, 1.5)
per-run nuisance   none                                   mass +-2 %, grade +-0.003 rad
synchroniser       constant cone torque, located match    proportional-limited cone, threshold
=================  =====================================  =====================================
"""

from .campaign import answer_key, simulate_case, synthesize
from .cli import add_cli
from .effects import EFFECTS, FAMILIES, IN_LIBRARY, OUT_OF_LIBRARY, EffectSpec

__all__ = ["EFFECTS", "FAMILIES", "IN_LIBRARY", "OUT_OF_LIBRARY", "EffectSpec", "add_cli",
           "answer_key", "simulate_case", "synthesize"]

"""Physics of the dry clutch, one module per phenomenon.

Every function is compiled with numba and written branch-free with numpy operations, so the
same function takes scalars (inside the compiled plant step, one vehicle at a time) or numpy
arrays (batched over N vehicles from Python). Parameters come as the packed vector of
:func:`clutch_gym.params.pack`; ``pv`` in every signature.

| module        | phenomenon                                             | paper        |
|---------------|--------------------------------------------------------|--------------|
| friction      | mu(v_s, p, theta_cm): sliding speed, pressure, fade     | §IV, Figs 2-3|
| cushion       | F(delta, theta_cs), lever, thermal kiss-point advance   | §III, Fig 1  |
| clutch        | torque transmissibility T_fc = n mu R_m F               | eq. (4)      |
| thermal       | cushion-spring temperature; facing heat balance         | eq. (1)-(3)  |
| actuator      | throwout-bearing first-order lag                        | §VIII        |
| engine        | torque envelope and rate limit; idle governor, manifold | eq. (11),(13)|
|               | lag (vehicle fidelity; the diagnosis' engine response)  |              |
| driveline     | 2-DOF inertias, road load, state-space and ZOH matrices | eq. (5)-(10) |
"""

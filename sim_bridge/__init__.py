"""sim_bridge: the nonlinear pneumatic actuator and its bridge to the CAN bus.

Modules:

- ``params``: :class:`~sim_bridge.params.PlantParams`, every number and
  modelling choice of the plant (Table 1 as defaults), validated;
- ``valve``: the 4/3 closed-centre valve: spool, orifice areas (eq. 19), the
  pipe's friction in series, compressible orifice flow;
- ``chambers``: the state equations: the two chambers' mass and energy
  balance (eqs. 20-22) and the rod, free or resting on a stop;
- ``integrator``: the embedded Runge-Kutta pairs, step-size control, and
  the location of impacts and lift-offs;
- ``plant``: :class:`~sim_bridge.plant.Plant`, stepped one 10 ms period at a
  time (zero-order hold), and its sensor outputs;
- ``characterize``: the paper's Figs. 6-9 recomputed on this plant;
- ``node``: the bridge node: VALVE_COMMAND in, PLANT_FEEDBACK out.

Where things go: a new physical effect gets its parameter in ``params``
(with its default and reason) and its equations in the module that owns that
part; the bus side only in ``node``.
"""

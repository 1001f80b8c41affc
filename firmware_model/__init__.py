"""firmware_model: the position controller as it runs on the MCU.

Pure Python that mirrors microcontroller C: integers only, standard library
only, no I/O, no clock, no python-can, no DBC.  The node talks to the bus
through its own small CAN driver interface (the HAL); the python-can
implementation of that driver lives outside this package
(``host.nodes.hal``).  What the MCU cannot read from the DBC (frame ids,
layouts, value codes, the E2E CRC) it keeps as constants, tested equal to the
protocol layer (:mod:`dbc`).

Modules:

- ``fixedpoint``: the C99 / CMSIS primitives every computation goes through;
- ``params``: the calibration table (every tunable value, its type, scaling,
  limits and default) and the byte image laid out from it;
- ``controllers``: the control laws (ILC eq. 58, PID eq. 60, learning ILC);
- ``node``: the 100 Hz tick: frame checks, state machine, control step, transmit;
- ``codec``: raw pack/unpack of the frames; ``e2e``: CRC-8 and alive counter;
- ``hal``: the CAN driver interface (and an in-memory driver for tests);
- ``calibration``: active and working pages, the validated all-or-nothing commit;
- ``nvm``: the non-volatile image of the calibration, with its CRC-32;
- ``xcp_slave``: the XCP command handler over the calibration memory;
- ``daq``: the slave's dynamic DAQ (lists, ODTs, events, DTOs) over the
  measurable memory; ``measurements``: the table of that memory (every internal
  variable XCP DAQ can read); ``xcp_codes``: the XCP codes both share;
- ``timing``: the control task's timing figures, kept as an MCU keeps them.

Where things go: a new control law is a class in ``controllers`` with
``init``/``reset``/``step``/``track`` and a "Scaling and overflow" note, its
parameters rows of ``params``, its code a value of ControllerSelect in the DBC
(and ``controllers.CTRL_*``).
"""

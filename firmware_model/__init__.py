"""firmware_model: the position controller as it runs on the MCU.

Pure Python that mirrors microcontroller C: integers only, standard library
only, no I/O, no clock, no python-can.  The node talks to the bus through
its own small CAN driver interface (the HAL); the python-can implementation
of that driver lives outside this package (``host.firmware_hal``).

Modules: ``fixedpoint`` (C/CMSIS primitives), ``e2e`` (CRC-8 and counter
protection), ``codec`` (raw pack/unpack of the firmware's frames), ``hal``
(CAN driver interface), ``controllers`` (ILC eq. 58, PID eq. 60, learning ILC),
``node`` (the 100 Hz tick and state machine), ``params`` (calibration table).
"""

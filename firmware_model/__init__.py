"""firmware_model: the position controller as it runs on the MCU.

Pure Python that mirrors microcontroller C: integers only, standard library
only, no I/O, no clock, no python-can.  The node talks to the bus through
its own small CAN driver interface (the HAL); the python-can implementation
of that driver lives outside this package.
"""

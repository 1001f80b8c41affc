"""The fault layer: seeded faults on any bench, and the experiments that measure them.

- :mod:`host.faults.kill`: loggers killed mid-traffic, and what their traces keep.
"""

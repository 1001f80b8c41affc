"""The bench's python-can interfaces, their fault layer, and bus options.

- :mod:`host.interfaces.inprocess`: ``interface = "inprocess"``, the zero-copy bus of a
  lock-step bench (a ``can.interface`` entry point);
- :mod:`host.interfaces.faulty`: ``interface = "faulty"``, any bus through seeded faults;
- :mod:`host.interfaces.faultspec`: those faults and their parameters, parsed;
- :mod:`host.interfaces.busopts`: ``-i/-c/-b`` options in python-can's own form, and
  opening a bus from them.
"""

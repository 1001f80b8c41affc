"""The fault layer: seeded faults on any bench, and the experiments that measure them.

- :mod:`host.interfaces.faultspec`: the faults and their parameters, from the command
  line (``drop:p=0.1,ids=0x100``) or a scenario's ``[[fault]]`` tables;
- :mod:`host.interfaces.faulty`: ``interface = "faulty"``, the python-can bus that
  passes a node's frames through them (a ``can.interface`` entry point);
- :mod:`host.studies.faults.run`: a scenario run with faults beside the fault-free
  run, and the comparison (``pneubench faults``); :mod:`host.studies.faults.plot`
  draws it;
- :mod:`host.studies.faults.kill`: loggers killed mid-traffic, and what their traces
  keep;
- :mod:`host.studies.faults.xcp`: calibration pushes through a lossy link, checked;
- :mod:`host.studies.faults.crc`: exhaustive counts of the bit errors the E2E CRC misses;
- :mod:`host.studies.faults.fuzz`: fuzz targets for the nodes, decoders and loaders.

docs/faults.md is the user's guide.
"""

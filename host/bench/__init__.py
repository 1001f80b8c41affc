"""Running a bench: the lock-step loop, the process runner, the firmware on it, replays.

- :mod:`host.bench.lockstep`: every node in one process on one bus, one loop that ticks
  them (``pneubench run``), on simulated or wall-clock time (:mod:`host.bench.clock`);
- :mod:`host.bench.processes`: every node its own process (``pneubench run --processes``);
- :mod:`host.bench.firmware`: which firmware runs, the Python model or the C build;
- :mod:`host.bench.measure`: ``--measure`` in process, the firmware's XCP DAQ events and a
  pyxcp master recording them;
- :mod:`host.bench.replay`: a lock-step trace replayed into the C firmware, frame for frame.

A bench is built from :mod:`host.nodes` on buses of :mod:`host.interfaces`, and its frames
become a result in :mod:`host.analysis`.
"""

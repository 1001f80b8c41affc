"""Many-run work: evaluations on a Dask cluster, tuning, sweeps, comparisons, learning
trials, identification and the fault experiments.

- :mod:`host.studies.engine`: the Dask client (a LocalCluster or ``--scheduler``) and
  progress;
- :mod:`host.studies.evaluation`: one scenario run with a gain set, as a plain function a
  worker runs;
- :mod:`host.studies.tune`, :mod:`host.studies.sweep`, :mod:`host.studies.compare`,
  :mod:`host.studies.learn`, :mod:`host.studies.identify`: the studies, and their reports;
- :mod:`host.studies.faults`: runs under seeded faults, kills, lossy calibration, fuzzing;
- :mod:`host.studies.mcu_cost`: instructions per tick and stack per controller, on the
  emulated Cortex-M4.
"""

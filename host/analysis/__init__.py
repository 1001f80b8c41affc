"""What a run's frames say: traces read and written, metrics, events, verdict, summary, plots.

- :mod:`host.analysis.trace`: CAN trace files (BLF, ASC, candump, CSV, TRC, MF4);
- :mod:`host.analysis.metrics`: the per-tick series decoded from the frames, and the
  paper's metrics computed from it;
- :mod:`host.analysis.events`: every event of a run, and the verdict they allow;
- :mod:`host.analysis.results`: metrics.json, one shape for every runner
  (``metrics.schema.json`` beside it);
- :mod:`host.analysis.summary`: the console summary; :mod:`host.analysis.plots` and
  :mod:`host.analysis.figures` the figures.

Nothing here runs a bench: ``pneubench report`` gives a trace alone the same analysis.
"""

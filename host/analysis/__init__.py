"""What a run's frames say: traces read and written, metrics, events, verdict, summary, plots.

- :mod:`host.analysis.trace`: CAN trace files (BLF, ASC, candump, CSV, TRC, MF4);
- :mod:`host.analysis.metrics`: the per-tick series decoded from the frames, and the
  paper's metrics computed from it;
- :mod:`host.analysis.events`: every event of a run;
- :mod:`host.analysis.verdict`, :mod:`host.analysis.expect`, :mod:`host.analysis.judge`:
  the verdicts, each expectation judged into a check, and a run's judgement on what its
  scenario declares (everything else a note);
- :mod:`host.analysis.export`: a trace's signals as CSV, MATLAB .mat or Parquet columns;
- :mod:`host.analysis.results`: metrics.json, one shape for every runner
  (``metrics.schema.json`` beside it);
- :mod:`host.analysis.summary`: the console summary; :mod:`host.analysis.plots` and
  :mod:`host.analysis.figures` the figures.

Nothing here runs a bench: ``pneubench report`` gives a trace alone the same analysis.
"""

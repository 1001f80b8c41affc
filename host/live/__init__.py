"""The live bench: a run watched, judged and calibrated while it runs, in a browser.

``pneubench live`` (and ``pneubench run --live``) serves a page on 127.0.0.1 that
shows a running bench as it runs and talks to its firmware over XCP.  The view
reads the run as another node would, never from inside the control loop:

- :mod:`host.live.stream`: frames -> one flat sample per tick, decoded through the
  DBC (E2E-checked), into an append-only store; any other decoded sample stream
  (the firmware's XCP DAQ variables) merges into the same ticks;
- :mod:`host.live.taps`: where the frames come from: the lock-step recorder's
  list (read from the view's thread), or a bus connection of the view's own;
- :mod:`host.live.runs`: one run on the bench (lock-step, paced to a chosen
  speed, or one process per node in real time), started and stopped from the page,
  its calibration pushes on the same XCP path as ``pneubench gains``;
- :mod:`host.live.judge`: the verdict so far (the completed steps, every event);
- :mod:`host.live.udp`: the same samples as one JSON datagram per tick
  (PlotJuggler's UDP server);
- :mod:`host.live.session`: the bench the page shows: the current run, its feed,
  its calibration, independent of any page;
- :mod:`host.live.page` and :mod:`host.live.server`: the Bokeh document and server;
- the view in a process of its own (as the command line runs it): :mod:`host.live.wire`
  (the two processes' messages and the channel that never blocks the bench),
  :mod:`host.live.forward` (the bench's end: raw frames out, the page's commands in),
  :mod:`host.live.view` (the view's process: server, decoding, judge, UDP) and
  :mod:`host.live.viewproc` (the view's process started, watched and ended from the bench's).

Imports: ``live/`` sits beside ``studies/``, above ``bench/``: it runs benches and
reads their frames, and nothing below it imports it.
"""

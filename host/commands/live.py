"""``pneubench live``: the bench in a browser, watched and calibrated while it runs.

Serves the live page (:mod:`host.live`) on 127.0.0.1; runs are started, stopped and
chosen from the page (or at once with ``--start``).  ``pneubench run --live`` is the
same page with the run its options describe started at once (:func:`run_live`).
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from host.analysis.summary import print_summary
from host.base.errors import UnavailableError
from host.base.options import add_options, from_options
from host.commands import (
    DURATION,
    PORT,
    HelpFormatter,
    add_firmware_option,
    add_scenario_options,
    check_firmware,
    verdict_status,
)
from host.commands.measure import add_run_measure_options, run_measure_of
from host.live import runs
from host.live.server import DEFAULT_PORT, require_bokeh
from host.live.session import LiveBench, RunRequest
from host.live.udp import DEFAULT_PORT as UDP_PORT
from host.live.viewproc import serve

FINAL_WAIT_S = 60.0
"""How long ``live --start`` waits, after the page has closed, for its first run to end."""


def add_live_options(p: argparse.ArgumentParser, *, prefix: str = "") -> None:
    """``--port`` (``--live-port`` on ``run``), ``--speed``, ``--udp [PORT]``."""
    g = p.add_argument_group("the live page")
    g.add_argument(
        f"--{prefix}port",
        dest="live_port",
        type=PORT,
        default=DEFAULT_PORT,
        metavar="PORT",
        help="the page's port on 127.0.0.1 (0: a free one)",
    )
    add_options(g, RunRequest, "speed")
    g.add_argument(
        "--udp",
        type=PORT,
        nargs="?",
        const=UDP_PORT,
        default=None,
        metavar="PORT",
        help=f"also send every tick as one JSON object to 127.0.0.1:PORT (default {UDP_PORT}, "
        "PlotJuggler's UDP server)",
    )


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "live",
        help="watch and calibrate a running bench in the browser (127.0.0.1)",
        description="Serve the live page on 127.0.0.1: scrolling plots, the state and "
        "events of the run, its verdict so far and its metrics at the end; calibration of "
        "the firmware over XCP; start, stop, scenario, controller and speed from the page. "
        "Every run writes what `pneubench run` writes, in a folder of its own under --out.",
        epilog=(
            "examples:\n"
            "  pneubench live                          # then open http://127.0.0.1:5006/\n"
            "  pneubench live --start --speed 10x\n"
            "  pneubench live --start --processes --udp   # real time; PlotJuggler on 9870\n"
            "  pneubench live --measure law_output,pid_integrator   # DAQ on the page\n"
            "  pneubench run --live --scenario paper-disturbance"
        ),
        formatter_class=HelpFormatter,
    )
    add_scenario_options(p)
    p.add_argument(
        "--duration",
        type=DURATION,
        default=None,
        metavar="S",
        help="override the scenario's duration (s)",
    )
    p.add_argument(
        "--processes",
        action="store_true",
        help="one process per node on the wall clock (else lock-step, paced)",
    )
    add_firmware_option(p)
    add_run_measure_options(p)
    p.add_argument("--start", action="store_true", help="start a run at once")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("runs") / "live",
        metavar="DIR",
        help="each run writes into a folder of its own here",
    )
    add_live_options(p)
    p.set_defaults(func=_do_live)


def request_of(args: argparse.Namespace, kills: tuple[tuple[str, float], ...] = ()) -> RunRequest:
    """The run the options describe, checked before anything starts."""
    check_firmware(args.firmware)
    req = from_options(
        RunRequest,
        args,
        scenario=args.scenario,
        controller=args.controller,
        processes=args.processes,
        duration_s=args.duration,
        firmware=args.firmware,
        kills=kills,
        measure=tuple(getattr(args, "measure_defs", ())),
        prescaler=getattr(args, "prescaler", None) or 1,
    )
    req.scenario_obj()  # one line now if the scenario or controller cannot run
    return req


def _do_live(args: argparse.Namespace) -> int:
    require_bokeh()
    args.measure_defs = run_measure_of(args)  # the page's lock-step runs measure them
    req = request_of(args)
    bench = LiveBench(args.out, measure=req.measure, prescaler=req.prescaler, remote=True)
    bench.request = req
    first: list[threading.Thread] = []
    status: list[int] = []

    def then() -> None:
        if args.start:
            run = bench.start(req)
            thread = threading.Thread(
                target=lambda: status.append(_report_end(run)), name="live-end", daemon=True
            )
            first.append(thread)
            thread.start()

    alive = serve(bench, args.live_port, udp_port=args.udp, then=then)
    if not alive and not first:
        raise UnavailableError("the live view's process ended; the bench stopped after its run")
    if not alive:
        print("live: the view's process ended; the bench stopped after its run", file=sys.stderr)
    if not first:
        return 0
    first[0].join(timeout=FINAL_WAIT_S)  # serve() closed the bench: the run stops, is written
    return status[0] if status else 130


def _report_end(run: runs.LiveRun, *, summary: bool = False) -> int:
    """Once ``run`` has ended (its outputs written): its summary if asked, one line saying so,
    and its exit status, its verdict's (130 if it was stopped before its experiment's end, 2
    if it broke). A run stopped while it wrote its outputs had a whole experiment: its
    verdict stands. ``live --start``'s first run and ``run --live``'s run alike."""
    while not run.join(timeout=1.0):
        pass
    result = run.result
    if result is None:
        print(f"error: {run.error}", file=sys.stderr)
    elif summary:
        print_summary(result.metrics)
    verdict = result.metrics.get("verdict") if result is not None else None
    print(f"live: the run has ended ({verdict or run.state}); the page stays up until Ctrl-C",
          file=sys.stderr, flush=True)  # fmt: skip
    if result is None:
        return 130 if run.state == "stopped" else 2
    return 130 if result.metrics.get("interrupted") else verdict_status(result.metrics)


def run_live(args: argparse.Namespace, out: Path, kills: tuple[tuple[str, float], ...]) -> int:
    """``pneubench run --live``: the run started at once with the page, into ``out``.

    When the run ends its summary is printed and the page stays up (its final metrics)
    until Ctrl-C; the exit status is the run's (:func:`_report_end`).
    """
    require_bokeh()
    req = request_of(args, kills)
    bench = LiveBench(out.parent, measure=req.measure, prescaler=req.prescaler, remote=True)
    bench.request = req
    status = {"code": 0}
    reporter: list[threading.Thread] = []

    def then() -> None:
        run = bench.start(req, out_dir=out)

        def report() -> None:
            run.join()
            bench.wait(30.0)
            status["code"] = _report_end(run, summary=not args.quiet)

        thread = threading.Thread(target=report, name="live-report", daemon=True)
        reporter.append(thread)
        thread.start()

    # a view that died: the run's status all the same (its results are whole)
    serve(bench, args.live_port, udp_port=args.udp, then=then)
    for thread in reporter:  # stopped by Ctrl-C: the run was written, its status follows
        thread.join(timeout=60.0)
    return status["code"]

"""``pneubench run``: the closed loop on a CAN bus, logged, measured and plotted."""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from firmware_model.measurements import MeasDef
from host.analysis.judge import check_declared
from host.analysis.summary import print_summary
from host.analysis.trace import DEFAULT_TRACE, check_trace_path
from host.base.errors import UsageError
from host.base.options import add_options, from_options, given
from host.bench.lockstep import BenchOptions, BenchResult, RunInterrupted, run
from host.bench.processes import ProcessOptions, run_processes
from host.commands import (
    DURATION,
    UNIX_TIME,
    HelpFormatter,
    add_firmware_option,
    add_scenario_options,
    check_firmware,
    scenario_label,
    verdict_status,
)
from host.commands.live import add_live_options, run_live
from host.commands.measure import add_run_measure_options, run_measure_of
from host.gains import load as load_gains
from host.gains.rules import learning_warning
from host.interfaces.busopts import add_bus_options, add_can_arguments, bus_kwargs
from host.live.session import RunRequest
from host.nodes.cli import add_sched_options, sched_of
from host.nodes.sched import SchedRequest
from host.scenarios.scenario import initial_params, load
from host.studies.evaluation import refusal
from host.studies.learn import trial_length_problem
from sim_bridge import compiled
from sim_bridge.compiled import CompileUnavailable
from sim_bridge.plant import DEFAULT_METHOD

PROGRESS_MIN_TICKS = 3000
"""Lock-step runs shorter than this (30 s simulated) finish too fast to need a bar."""


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a scenario on the bench (plant, firmware, host on one bus)",
        description="Run a scenario: the plant, firmware and host nodes on one CAN bus. "
        "Writes the trace, metrics.json and plots to --out and prints a summary.",
        epilog=(
            "examples:\n"
            "  pneubench run\n"
            "  pneubench run --scenario paper-disturbance --controller pid\n"
            "  pneubench run --processes --kill firmware@8\n"
            "  pneubench run --firmware qemu                 # the C on an emulated Cortex-M4\n"
            "  pneubench run --firmware-interface slcan --firmware-channel /dev/ttyACM0\n"
            "  pneubench run --measure ilc_memory,pid_integrator,law_output\n"
            "  pneubench run --scenario my.toml --trace trace.asc --out runs/mine"
        ),
        formatter_class=HelpFormatter,
    )
    _add_scenario_and_output_options(p)
    add_firmware_option(p, emulated=True)
    add_can_arguments(p, prefix="firmware", title="an external firmware's own CAN link (lock-step)")
    _add_bench_options(p)
    _add_process_options(p.add_argument_group("one process per node (real time)"))
    _add_report_and_live_options(p)
    p.set_defaults(func=_do_run)


def _add_scenario_and_output_options(p: argparse.ArgumentParser) -> None:
    """What runs (scenario, controller, duration) and what it writes (--out, the trace, the
    plant's code that makes it)."""
    add_scenario_options(p)
    p.add_argument(
        "--duration",
        type=DURATION,
        default=None,
        metavar="S",
        help="override the scenario's duration (seconds of simulated time)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output directory (default runs/SCENARIO-CONTROLLER)",
    )
    p.add_argument(
        "--trace",
        default=DEFAULT_TRACE,
        metavar="FILE",
        help="trace file name in --out; its suffix picks the format "
        "(.blf, .asc, .log candump, .csv, .trc, .mf4)",
    )
    p.add_argument(
        "--no-trace",
        action="store_true",
        help="write no trace: metrics from the frames in memory (sweeps, tuning); in-process only",
    )
    add_options(p, BenchOptions, "plant")


def _add_bench_options(p: argparse.ArgumentParser) -> None:
    """The in-process bench: its clock, the firmware's XCP, measurement, NVM, boot set, epoch."""
    p.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        default=None,
        help="lock-step simulated time (default; realtime with --processes) or "
        "100 Hz on the wall clock",
    )
    add_options(p, BenchOptions, "xcp")
    add_run_measure_options(p)
    add_options(p, BenchOptions, "nvm_path")
    p.add_argument(
        "--gains",
        type=Path,
        default=None,
        metavar="FILE",
        help="start the firmware with a saved set (`gains save`, `tune`'s best-gains.json) "
        "instead of the scenario's [gains]",
    )
    p.add_argument(
        "--epoch",
        type=UNIX_TIME,
        default=None,
        metavar="UNIX_S",
        help="lock-step: the Unix time the trace's timestamps count from (default: the run's "
        "start, whole seconds; the same scenario with the same --epoch gives a byte-identical "
        "trace, --epoch 0 the 1970-based times of simulated time alone)",
    )


def _add_process_options(g: argparse._ArgumentGroup) -> None:
    """``--processes`` and what only a run of one process per node takes."""
    g.add_argument(
        "--processes",
        action="store_true",
        help="run every node as its own process on the wall clock, on the bus the "
        "options or python-can's configuration name, else on a bus server it starts",
    )
    add_options(g, ProcessOptions, "trigger")
    g.add_argument(
        "--kill",
        action="append",
        default=[],
        metavar="NODE@S",
        help="SIGKILL node plant|firmware|host|measure at scenario time S (repeatable): "
        "the others must detect the silence (measure: the DAQ master of --measure, whose "
        "samples up to the kill are recovered from its journal)",
    )
    add_options(g, ProcessOptions, "startup_s")
    add_sched_options(g)
    add_options(g, ProcessOptions, "time_scale")


def _add_report_and_live_options(p: argparse.ArgumentParser) -> None:
    """Plots, quiet, the live page's options and the python-can bus options."""
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.add_argument(
        "--live",
        action="store_true",
        help="watch the run on the live page (pneubench live) and calibrate it from there; "
        "the page stays up after the run until Ctrl-C",
    )
    add_live_options(p, prefix="live-")
    add_bus_options(p)


LIVE_ONLY_DEFAULTS = ("clock", "nvm", "gains", "epoch")
"""Options `run --live` does not take (the page's run has its own clock, boot set and epoch)."""


def _live(args: argparse.Namespace, out: Path, kills: list[tuple[str, float]]) -> int:
    drop = [f"--{n.replace('_', '-')}" for n in LIVE_ONLY_DEFAULTS if getattr(args, n) is not None]
    drop += ["--startup-s"] if given(args, "startup_s") else []
    drop += ["--no-trace"] if args.no_trace else []
    drop += ["--trace"] if args.trace != DEFAULT_TRACE else []
    drop += ["--trigger"] if args.trigger != ProcessOptions.trigger else []
    drop += ["bus options"] if bus_kwargs(args) or firmware_bus(args) else []
    drop += ["--xcp"] if args.xcp else []
    drop += ["--plant"] if args.plant != BenchOptions.plant else []
    drop += ["--time-scale"] if args.time_scale != ProcessOptions.time_scale else []
    if drop:
        raise UsageError(f"--live runs the page's bench: drop {', '.join(drop)}")
    args.measure_defs = _measure(args)  # checked here, one line; plotted on the page
    return run_live(args, out, tuple(kills))


def _do_run(args: argparse.Namespace) -> int:
    scenario = _scenario_of(args)
    mode = "processes" if args.processes else args.clock or "lockstep"
    out = args.out or Path("runs") / default_run_name(
        scenario_label(args.scenario, scenario), scenario.controller, mode
    )
    _check_out_and_trace(args, out)
    if args.live:
        return _live(args, out, [_parse_kill(item) for item in args.kill])
    kills = _check_bench_options(args)
    opts = _bench_options(args, scenario, out, _plant_of(args, scenario))
    for line in opts.warnings:
        print(f"warning: {line}", file=sys.stderr)
    result, status = _run_shown(args, _runner(args, kills), opts)
    _say_outputs(args, result)
    if status:
        print("interrupted: what was written is marked so", file=sys.stderr)
        return status
    return verdict_status(result.metrics, say=args.quiet)


def _scenario_of(args: argparse.Namespace) -> Any:
    """The scenario the options name, its expectations checked, with --controller and --gains."""
    scenario = load(args.scenario, duration_s=args.duration)
    check_declared(scenario.expect)
    if args.controller:
        scenario = scenario.replace(controller=args.controller)
    if args.gains is not None:
        scenario = _with_gains(scenario, args.gains)
    return scenario


def _check_out_and_trace(args: argparse.Namespace, out: Path) -> None:
    """UsageError unless --trace is a file name of a known format and --out can be a folder."""
    trace_name = Path(args.trace)
    if trace_name.name != args.trace:
        raise UsageError(f"--trace takes a file name inside --out, got {args.trace!r}")
    check_trace_path(trace_name)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")


def _check_bench_options(args: argparse.Namespace) -> list[tuple[str, float]]:
    """UsageError (one line) for options that do not fit together, before anything runs;
    sets ``args.clock`` to the run's clock; the --kill list parsed."""
    if args.processes and args.clock == "lockstep":
        raise UsageError("--processes runs on the wall clock; --clock lockstep is in-process only")
    args.clock = args.clock or ("realtime" if args.processes else "lockstep")
    if not args.processes and (args.kill or args.trigger != ProcessOptions.trigger):
        raise UsageError("--kill and --trigger apply to --processes runs only")
    asked = (args.sched, args.rt_priority) != (SchedRequest.policy, SchedRequest.priority)
    asked = asked or bool(args.cpus)
    if not args.processes and asked:
        raise UsageError("--sched, --rt-priority and --cpus apply to --processes runs only")
    if args.processes and (args.no_trace or args.plant != BenchOptions.plant):
        raise UsageError("--no-trace and --plant apply to in-process runs only")
    if args.no_trace and args.trace != DEFAULT_TRACE:
        raise UsageError("--no-trace writes no trace: drop --trace")
    kills = [_parse_kill(item) for item in args.kill]
    if args.speed != RunRequest.speed or args.udp is not None:
        raise UsageError("--speed and --udp are the live page's: add --live")
    check_firmware(args.firmware)
    if given(args, "time_scale") and not args.processes:
        raise UsageError("--time-scale applies to --processes runs only")
    return kills


def _plant_of(args: argparse.Namespace, scenario: Any) -> str:
    """--plant, with auto for an in-process run resolved now: pure Python where the compiled
    plant would not pay (or its cache is broken, said on stderr)."""
    plant = str(args.plant)
    if plant == "auto" and not args.processes:
        choice, note = compiled.choose(DEFAULT_METHOD, ticks=scenario.n_ticks)
        plant = "auto" if choice == "compiled" else "pure"  # auto: a broken cache falls back
        if note:
            print(f"plant: pure Python ({note})", file=sys.stderr)
    return plant


def _bench_options(args: argparse.Namespace, scenario: Any, out: Path, plant: str) -> BenchOptions:
    return from_options(
        BenchOptions,
        args,
        scenario=scenario,
        out_dir=out,
        trace_name=None if args.no_trace else args.trace,
        clock=args.clock,
        bus_kwargs=bus_kwargs(args),
        plots=not args.no_plots,
        epoch_s=float(math.floor(time.time())) if args.epoch is None else args.epoch,
        plant=plant,
        firmware=args.firmware,
        firmware_bus=firmware_bus(args),
        warnings=tuple(_warnings(scenario)),
        measure=_measure(args),
    )


def _runner(
    args: argparse.Namespace, kills: list[tuple[str, float]]
) -> Callable[[BenchOptions], BenchResult]:
    """The lock-step bench, or with --processes one process per node with its options."""
    if not args.processes:
        return run
    popts = from_options(
        ProcessOptions,
        args,
        kills=kills,
        config_context=args.config_context,
        announce_bus=not args.quiet,
        sched=sched_of(args),
    )
    return functools.partial(run_processes, popts=popts)


def _run_shown(
    args: argparse.Namespace, runner: Callable[[BenchOptions], BenchResult], opts: BenchOptions
) -> tuple[Any, int]:
    """:func:`_run_once`, under a progress bar unless --quiet or the run is too short for one."""
    scenario = opts.scenario
    show_bar = not args.quiet and (
        args.clock == "realtime" or args.processes or scenario.n_ticks >= PROGRESS_MIN_TICKS
    )
    if not show_bar:
        return _run_once(runner, opts)
    # deferred: rich (and its import time) only where a bar is shown
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} ticks"),
        TimeRemainingColumn(),
        transient=True,
    ) as bar:
        task = bar.add_task(f"{scenario.name}", total=scenario.n_ticks)
        opts.progress = lambda done, total: bar.update(task, completed=done)
        return _run_once(runner, opts)


def _say_outputs(args: argparse.Namespace, result: BenchResult) -> None:
    """The plant's fallback note, and unless --quiet the summary and the files written."""
    if result.plant_note:
        print(f"plant: pure Python ({result.plant_note})", file=sys.stderr)
    if not args.quiet:
        print_summary(result.metrics)
        trace = f"trace {result.trace_path}" if result.trace_path is not None else "no trace"
        print(
            f"{trace}  metrics {result.metrics_path}{_measured(result)}  "
            + "  ".join(f"plot {p}" for p in result.plot_paths),
            file=sys.stderr,
        )


def firmware_bus(args: argparse.Namespace) -> dict[str, object] | None:
    """python-can configuration of the external firmware's link (``--firmware-interface``,
    ``--firmware-channel``, ...), or None.  An slcan link on a socket (the emulated MCU) gets
    ``sleep_after_open=0`` unless given: the 2 s wait of python-can's slcan is for a USB
    adapter that resets when opened."""
    config: dict[str, object] = {}
    for key in ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing"):
        if f"firmware_{key}" in args:
            config[key] = getattr(args, f"firmware_{key}")
    config.update(getattr(args, "firmware_bus_kwargs", {}))
    if not config:
        return None
    if "interface" not in config or "channel" not in config:
        raise UsageError("an external firmware needs --firmware-interface and --firmware-channel")
    if config["interface"] == "slcan" and str(config["channel"]).startswith("socket://"):
        config.setdefault("sleep_after_open", 0)
    return config


def _with_gains(scenario: Any, path: Path) -> Any:
    """The scenario started with a saved set; the firmware's own validation must pass it."""

    gains = load_gains(path)
    why = refusal({**scenario.gains, **gains})
    if why is not None:
        raise UsageError(f"{path}: the firmware would refuse this set: {why}")
    return scenario.replace(gains={**scenario.gains, **gains})


def default_run_name(scenario: str, controller: str, mode: str) -> str:
    """``paper-tracking-ilc`` in lock-step, ``...-realtime`` / ``...-processes`` otherwise,
    so runs on different clocks never overwrite each other's output."""
    base = f"{scenario}-{controller}"
    return base if mode == "lockstep" else f"{base}-{mode}"


def _run_once(runner: Callable[[Any], Any], opts: Any) -> tuple[Any, int]:
    """The result, and 130 if the run was interrupted (its outputs are written and marked)."""

    try:
        return runner(opts), 0
    except RunInterrupted as stopped:
        return stopped.result, 130
    except CompileUnavailable as exc:  # --plant compiled where numba cannot run
        raise UsageError(
            f"--plant compiled: {exc}; --plant auto or pure runs the pure plant"
        ) from None


def _warnings(scenario: Any) -> list[str]:
    """What the user should know before trusting this run's numbers."""

    out = []
    if scenario.controller == "learning_ilc" and len(scenario.trial_starts) < 2:
        out.append(
            f"the learning ILC learns from one trial to the next, and {scenario.name} has one "
            "trial: it runs on its stabilising feedback alone and learns nothing (set trial_s "
            "or repeat, or see the repetitive-cycle scenario)"
        )
    elif scenario.controller == "learning_ilc" and trial_length_problem(scenario):
        out.append(f"{trial_length_problem(scenario)}; it learns a misaligned trial")
    if scenario.controller == "learning_ilc":
        warning = learning_warning(initial_params(scenario))
        if warning is not None:
            out.append(f"{warning}: every trial is frozen")
    return out


def _parse_kill(item: str) -> tuple[str, float]:
    """``firmware@5`` -> ``("firmware", 5.0)``."""
    name, sep, t = item.partition("@")
    try:
        if not sep:
            raise ValueError
        return name.strip(), float(t)
    except ValueError:
        raise UsageError(f"--kill expects NODE@SECONDS (e.g. firmware@5), got {item!r}") from None


def _measure(args: argparse.Namespace) -> tuple[MeasDef, ...]:
    return run_measure_of(args, no_trace=args.no_trace)


def _measured(result: BenchResult) -> str:
    path = result.files.measurement_path
    return f"  measurement {path}" if path is not None else ""

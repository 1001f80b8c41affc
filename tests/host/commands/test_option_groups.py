"""The option groups built from the settings dataclasses (:mod:`host.base.options`): each command's
options have the dataclass's defaults, types and choices (written once, on the field), the
dataclass built from a command line without them is its default, and a value refused on the
command line is refused in the same one line as before the groups were built from the
dataclasses (the lines below were recorded on the hand-written parsers)."""

from __future__ import annotations

import argparse
import math

import pytest

from host.base.options import add_options, from_options, given, options
from host.bench.lockstep import BenchOptions
from host.bench.processes import ProcessOptions
from host.commands.cli import build_parser, main
from host.design.experiment import Experiment, Setup
from host.live.session import RunRequest
from host.nodes.mcu_program import McuNodeOptions
from host.nodes.sched import SchedRequest
from host.studies.learn import LearnOptions
from host.studies.tune import TuneSettings, Weights

PARSER = build_parser()


def _command(name: str) -> argparse.ArgumentParser:
    sub = next(a for a in PARSER._actions if isinstance(a, argparse._SubParsersAction))
    parser = sub.choices[name]
    assert isinstance(parser, argparse.ArgumentParser)
    return parser


GROUPS: list[tuple[type, str, tuple[str, ...]]] = [
    (TuneSettings, "tune", ()),
    (Weights, "tune", ()),
    (SchedRequest, "run", ()),
    (SchedRequest, "learn", ()),
    (SchedRequest, "firmware", ()),
    (SchedRequest, "plant", ()),
    (SchedRequest, "host", ()),
    (SchedRequest, "bus-server", ()),
    (ProcessOptions, "run", ("trigger", "startup_s", "time_scale")),
    (ProcessOptions, "learn", ("trigger",)),
    (LearnOptions, "learn", ()),
    (BenchOptions, "run", ("plant", "xcp", "nvm_path", "measure_prescaler")),
    (BenchOptions, "live", ("measure_prescaler",)),
    (Experiment, "identify", ()),
    (Setup, "identify", ()),
    (McuNodeOptions, "firmware", ()),
    (RunRequest, "live", ()),
    (RunRequest, "run", ()),
]


@pytest.mark.parametrize(
    ("cls", "command", "names"), GROUPS, ids=[f"{c.__name__}-{cmd}" for c, cmd, _ in GROUPS]
)
def test_the_parser_has_the_dataclass_defaults_types_and_choices(
    cls: type, command: str, names: tuple[str, ...]
) -> None:
    by_flag = {s: a for a in _command(command)._actions for s in a.option_strings}
    declared = options(cls, names)
    assert declared, cls
    for field in declared:
        action = by_flag[field.opt.flag]
        assert action.default == field.default, (field.opt.flag, action.default, field.default)
        assert action.type == field.opt.type, field.opt.flag
        assert action.help == field.opt.help, field.opt.flag
        choices = None if action.choices is None else tuple(action.choices)
        assert choices == (None if field.opt.choices is None else tuple(field.opt.choices))
        assert action.dest == field.opt.dest


@pytest.mark.parametrize(
    ("cls", "command"),
    [(TuneSettings, "tune"), (Weights, "tune"), (SchedRequest, "run"), (ProcessOptions, "run"),
     (Experiment, "identify"), (Setup, "identify")],
)  # fmt: skip
def test_a_command_line_without_the_options_builds_the_default(cls: type, command: str) -> None:
    args = PARSER.parse_args([command])
    built, default = from_options(cls, args), cls()
    assert all(getattr(built, f.name) == getattr(default, f.name) for f in options(cls))


def test_typed_values_reach_the_dataclass_and_given_says_what_was_typed() -> None:
    args = PARSER.parse_args(["tune", "--budget", "7", "--w-unclean", "2", "--tol", "0.01"])
    assert from_options(TuneSettings, args) == TuneSettings(budget=7)
    assert from_options(Weights, args).unclean == 2.0
    assert given(args, "tol") and given(args, "budget")  # --tol at its default is typed too
    assert not given(args, "popsize")
    args = PARSER.parse_args(["run", "--processes", "--cpus", "0-1", "--sched", "rr"])
    assert from_options(SchedRequest, args) == SchedRequest("rr", cpus=frozenset({0, 1}))
    popts = from_options(ProcessOptions, args, kills=[("firmware", 1.0)])
    assert popts.kills == [("firmware", 1.0)] and popts.startup_s == 1.0


@pytest.mark.parametrize(
    ("cls", "field", "value"),
    [
        (TuneSettings, "budget", 0),
        (TuneSettings, "tol", math.nan),
        (TuneSettings, "popsize", 1),
        (Weights, "unclean", -1.0),
        (Weights, "overshoot_limit_pct", math.inf),
        (ProcessOptions, "startup_s", 0.0),
        (ProcessOptions, "time_scale", 0.5),
        (ProcessOptions, "trigger", "sometimes"),
    ],
)
def test_a_dataclass_built_in_code_is_held_to_its_options_bounds(
    cls: type, field: str, value: object
) -> None:
    with pytest.raises(ValueError, match=field) as refused:
        cls(**{field: value})
    assert "\n" not in str(refused.value)


def test_an_unknown_field_name_is_a_programming_error() -> None:
    with pytest.raises(TypeError, match="nope"):
        add_options(argparse.ArgumentParser(), TuneSettings, "nope")


REFUSED = [
    (["run", "--startup-s", "0"], "error: pneubench run: argument --startup-s: expected a number in (0, 600] s, got '0'"),  # noqa: E501
    (["run", "--time-scale", "0.5"], "error: pneubench run: argument --time-scale: expected a number in [1, 100], got '0.5'"),  # noqa: E501
    (["run", "--rt-priority", "100"], "error: pneubench run: argument --rt-priority: expected a whole number in [1, 99], got '100'"),  # noqa: E501
    (["run", "--sched", "x"], "error: pneubench run: argument --sched: invalid choice: 'x' (choose from 'fifo', 'rr', 'nice', 'off')"),  # noqa: E501
    (["run", "--trigger", "x"], "error: pneubench run: argument --trigger: invalid choice: 'x' (choose from 'timer', 'frame')"),  # noqa: E501
    (["run", "--kill", "firmware"], "error: --kill and --trigger apply to --processes runs only"),
    (["run", "--cpus", "x"], "error: --sched, --rt-priority and --cpus apply to --processes runs only"),  # noqa: E501
    (["run", "--time-scale", "1"], "error: --time-scale applies to --processes runs only"),
    (["run", "--live", "--startup-s", "1"], "error: --live runs the page's bench: drop --startup-s"),  # noqa: E501
    (["run", "--processes", "--cpus", "x", "--duration", "0.1"], "error: not a CPU list: 'x' (e.g. 0 or 0-1 or 0,2)"),  # noqa: E501
    (["run", "--prescaler", "2"], "error: --prescaler applies to --measure"),
    (["run", "--plant", "x"], "error: pneubench run: argument --plant: invalid choice: 'x' (choose from 'pure', 'compiled', 'auto')"),  # noqa: E501
    (["run", "--prescaler", "0"], "error: pneubench run: argument --prescaler: expected a whole number in [1, 255], got '0'"),  # noqa: E501
    (["run", "--processes", "--plant", "pure"], "error: --no-trace and --plant apply to in-process runs only"),  # noqa: E501
    (["live", "--prescaler", "300"], "error: pneubench live: argument --prescaler: expected a whole number in [1, 255], got '300'"),  # noqa: E501
    (["run", "--live", "--xcp"], "error: --live runs the page's bench: drop --xcp"),
    (["run", "--live", "--nvm", "x.nvm"], "error: --live runs the page's bench: drop --nvm"),
    (["tune", "--budget", "0"], "error: pneubench tune: argument --budget: expected a whole number in [1, 1000000], got '0'"),  # noqa: E501
    (["tune", "--popsize", "1"], "error: pneubench tune: argument --popsize: expected a whole number in [2, 1000], got '1'"),  # noqa: E501
    (["tune", "--tol", "2"], "error: pneubench tune: argument --tol: expected a number in [0, 1], got '2'"),  # noqa: E501
    (["tune", "--patience", "-1"], "error: pneubench tune: argument --patience: expected a whole number in [0, 10000], got '-1'"),  # noqa: E501
    (["tune", "--min-improvement", "1.5"], "error: pneubench tune: argument --min-improvement: expected a number in [0, 1], got '1.5'"),  # noqa: E501
    (["tune", "--w-unclean", "-1"], "error: pneubench tune: argument --w-unclean: expected a number in [0, 1000000000], got '-1'"),  # noqa: E501
    (["tune", "--overshoot-limit", "nan"], "error: pneubench tune: argument --overshoot-limit: expected a number in [0, 1000] %, got 'nan'"),  # noqa: E501
    (["learn", "--trials", "0"], "error: pneubench learn: argument --trials: expected a whole number in [1, 10000], got '0'"),  # noqa: E501
    (["learn", "--payload", "-1"], "error: pneubench learn: argument --payload: expected a number in [0, 1000] kg, got '-1'"),  # noqa: E501
    (["learn", "--rt-priority", "0"], "error: pneubench learn: argument --rt-priority: expected a whole number in [1, 99], got '0'"),  # noqa: E501
    (["learn", "--trigger", "frame"], "error: --trigger, --sched and --cpus apply to --processes runs only"),  # noqa: E501
    (["learn", "--processes", "--cpus", "x"], "error: not a CPU list: 'x' (e.g. 0 or 0-1 or 0,2)"),
    (["firmware", "--cpus", "zz", "--duration", "0.01"], "error: not a CPU list: 'zz' (e.g. 0 or 0-1 or 0,2)"),  # noqa: E501
    (["identify", "--periods", "1"], "error: --periods must be >= 2 (coherence needs averages), got 1"),  # noqa: E501
    (["identify", "--signal", "x"], "error: pneubench identify: argument --signal: invalid choice: 'x' (choose from 'sweep', 'multisine')"),  # noqa: E501
    (["identify", "--position", "0.3"], "error: pneubench identify: argument --position: expected a number in [0, 0.2] m, got '0.3'"),  # noqa: E501
    (["identify", "--coherence-min", "2"], "error: pneubench identify: argument --coherence-min: expected a number in [0, 1], got '2'"),  # noqa: E501
    (["identify", "--noise-rms-m", "nan"], "error: pneubench identify: argument --noise-rms-m: expected a number in [0, 0.01] m, got 'nan'"),  # noqa: E501
    (["identify", "--controller", "nope"], "error: --controller: unknown 'nope' (known: ilc, pid, learning_ilc, it2_fuzzy, ts_observer)"),  # noqa: E501
    (["identify", "--period", "0"], "error: pneubench identify: argument --period: expected a number in (0, 600] s, got '0'"),  # noqa: E501
    (["firmware", "--port", "70000"], "error: pneubench firmware: argument --port: expected a whole number in [0, 65535], got '70000'"),  # noqa: E501
    (["firmware", "--bridge"], "error: --bridge and --port are the emulated MCU's (--target qemu)"),  # noqa: E501
    (["firmware", "--port", "5"], "error: --bridge and --port are the emulated MCU's (--target qemu)"),  # noqa: E501
    (["live", "--speed", "2x"], "error: pneubench live: argument --speed: invalid choice: '2x' (choose from '1x', '10x', 'max')"),  # noqa: E501
    (["run", "--speed", "10x"], "error: --speed and --udp are the live page's: add --live"),
    (["live", "--processes", "--speed", "10x"], "error: --processes runs in real time: --speed applies to lock-step only"),  # noqa: E501
    (["plant", "--rt-priority", "0"], "error: pneubench plant: argument --rt-priority: expected a whole number in [1, 99], got '0'"),  # noqa: E501
    (["host", "--sched", "bad"], "error: pneubench host: argument --sched: invalid choice: 'bad' (choose from 'fifo', 'rr', 'nice', 'off')"),  # noqa: E501
]  # fmt: skip


@pytest.mark.parametrize(("argv", "line"), REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_a_refused_value_gives_the_same_one_line(
    argv: list[str], line: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [line]

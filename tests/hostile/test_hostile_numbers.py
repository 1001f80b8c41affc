"""Every number a user can give, given the worst: a one-line refusal, or a run that ends.

Issue 22 found nodes that ran forever on ``--duration nan``, tracebacks on ``--epoch
inf``, a 0.5 s run that took 90 s on a damping of 1e12.  Here every numeric option of
every command (found by walking the parsers, not listed by hand) and every numeric field
of a scenario and of its ``[plant]``, ``[gains]``, ``[[gain_change]]`` and ``[[fault]]``
tables is given NaN, +-inf, 0, a negative number and 1e308.  Each must be refused in one
line naming it, or be accepted within its stated range and, for a scenario, make a run
that ends within a deadline.  The whole grid runs in the unit tier at parse level; the
accepted scenarios run on the bench under Hypothesis (a small budget in the ``dev``
profile) and all of them in the slow tier.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import math
import signal
from collections.abc import Iterator
from dataclasses import fields
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model.params import PARAMS
from host.base.argtypes import Number, Numbers
from host.base.errors import PneubenchError, UsageError
from host.bench.lockstep import BenchOptions, simulate
from host.commands.cli import build_parser
from host.gains.units import short_name
from host.scenarios.scenario import ScenarioError, parse
from sim_bridge.params import PlantParams

HOSTILE = (math.nan, math.inf, -math.inf, 0.0, -1.0, 1e308)
HOSTILE_TEXT = ("nan", "inf", "-inf", "0", "-1", "1e308", "1e99999999", "0x10", "")
RUN_DEADLINE_S = 60.0
"""Wall time a 10-period run may take (it takes a few tens of ms; only a hang reaches it)."""

# -- the command line ---------------------------------------------------------------------------


def _options(
    parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser, argparse.Action]]:
    """(command path, its parser, action) of every option with a ``type``, subcommands too."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _options(sub, (*path, name))
        elif action.option_strings and action.type is not None:
            yield path, parser, action


PARSER = build_parser()
ALL_OPTIONS = list(_options(PARSER))
NUMERIC = [(p, parser, a) for p, parser, a in ALL_OPTIONS if isinstance(a.type, Number | Numbers)]


def _positionals(parser: argparse.ArgumentParser) -> list[str]:
    """Placeholder values for a parser's required positionals (parsing only looks at them)."""
    out: list[str] = []
    for action in parser._actions:
        if action.option_strings or isinstance(action, argparse._SubParsersAction):
            continue
        if action.choices:
            out.append(sorted(action.choices)[0])
        elif action.nargs not in ("?", "*"):
            out.append("ilc_m0=1" if action.metavar == "NAME=VALUE" else "x")
    return out


def _parse(argv: list[str]) -> tuple[int, str, argparse.Namespace | None]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            ns = PARSER.parse_args(argv)
        except SystemExit as exc:  # --help, --version
            return int(exc.code or 0), err.getvalue(), None
        except UsageError as exc:  # what the CLI prints, exit status 2
            return 2, f"error: {exc}\n", None
    return 0, err.getvalue(), ns


def test_every_numeric_option_is_a_bounded_number() -> None:
    """No option parses a number with a bare ``float`` or ``int``: NaN, infinities and
    out-of-range values would pass."""
    bare = [(p, a.option_strings) for p, _, a in ALL_OPTIONS if a.type in (float, int)]
    assert bare == []
    assert len(NUMERIC) > 60  # run, the nodes, gains, tune, sweep, identify, design ...


def _check_option(
    path: tuple[str, ...], parser: argparse.ArgumentParser, action: Any, text: str
) -> None:
    option = action.option_strings[-1]
    n = action.nargs if isinstance(action.nargs, int) else 1
    # an optional value (nargs "?", e.g. --udp [PORT]) is given as --opt=VALUE, as a user
    # gives one that starts with "-"
    given = [f"{option}={text}"] if action.nargs == "?" else [option, *([text] * n)]
    argv = [*path, *_positionals(parser), *given]
    if path[:1] == ("gains",):  # options before the NAME=VALUE positionals
        argv = [*path, option, *([text] * n), *_positionals(parser)]
    code, err, ns = _parse(argv)
    if code:
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1, err
        assert lines[0].startswith("error: pneubench") and option in lines[0], lines[0]
        return
    value = getattr(ns, action.dest)
    items = value if isinstance(value, list) else [value]
    number = action.type.item if isinstance(action.type, Numbers) else action.type
    for x in items:
        assert math.isfinite(x), (argv, x)
        assert number.lo is None or x >= number.lo, (argv, x)
        assert number.hi is None or x <= number.hi, (argv, x)


@pytest.mark.parametrize(
    ("path", "parser", "action"),
    NUMERIC,
    ids=[f"{' '.join(p)} {a.option_strings[-1]}" for p, _, a in NUMERIC],
)
def test_a_hostile_number_is_refused_in_one_line_or_in_range(
    path: tuple[str, ...], parser: argparse.ArgumentParser, action: Any
) -> None:
    for text in HOSTILE_TEXT:
        _check_option(path, parser, action, text)


@given(
    option=st.sampled_from(NUMERIC),
    text=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        st.integers(min_value=-(2**80), max_value=2**80).map(str),
        st.text(alphabet="0123456789eE+-.xn_ai", max_size=30),
    ),
)
def test_any_number_text_is_refused_in_one_line_or_in_range(
    option: tuple[tuple[str, ...], argparse.ArgumentParser, Any], text: str
) -> None:
    if text.startswith("-") and not text[1:2].isdigit() and text[1:2] != ".":
        text = " " + text  # argparse would take "-inf", "-e" for an option: spell it as a value
    _check_option(*option, text)


# -- scenario and plant fields ----------------------------------------------------------------

BASE: dict[str, Any] = {
    "name": "fields",
    "controller": "ilc",
    "duration_s": 0.1,
    "start_m": 0.1,
    "repeat": 1,
    "trial_s": 0.1,
    "seed": 0,
    "payload": [[0.0, 10.0], [0.05, 12.0]],
    "reference": [
        {"hold": 0.1, "for_s": 0.03},
        {"ramp_to": 0.11, "for_s": 0.03},
        {"sine": {"offset": 0.1, "amplitude": 0.01, "freq_hz": 1.0}, "for_s": 0.04},
    ],
    "plant": {"orientation": "horizontal", "initial_position_m": 0.1},
    "gains": {},
    "gain_change": [{"t": 0.05, "gains": {"ilc_m0": 50.0}}],
    "fault": [
        {"name": "drop", "p": 0.1, "burst": 1, "from": 0.0, "to": 0.1},
        {"name": "delay", "p": 0.1, "periods": 2},
        {"name": "bitflip", "p": 0.1, "bits": 1},
        {"name": "replay", "p": 0.1, "age": 3},
        {"name": "malformed", "rate": 1},
        {"name": "silent", "node": "plant", "at": 1, "for": 0.02},
    ],
}
"""A 10-period scenario that uses every kind of numeric field once."""

PLANT_NUMBERS = [f.name for f in fields(PlantParams) if f.type in ("float", float)]
FIELDS: list[tuple[Any, ...]] = [
    ("duration_s",), ("start_m",), ("repeat",), ("trial_s",), ("seed",),
    ("payload", 1, 0), ("payload", 1, 1),
    ("reference", 0, "hold"), ("reference", 0, "for_s"), ("reference", 1, "ramp_to"),
    ("reference", 2, "sine", "offset"), ("reference", 2, "sine", "amplitude"),
    ("reference", 2, "sine", "freq_hz"),
    ("gain_change", 0, "t"), ("gain_change", 0, "gains", "ilc_m0"),
    ("fault", 0, "p"), ("fault", 0, "burst"), ("fault", 0, "from"), ("fault", 0, "to"),
    ("fault", 1, "periods"), ("fault", 2, "bits"), ("fault", 3, "age"), ("fault", 4, "rate"),
    ("fault", 5, "at"), ("fault", 5, "for"),
    *(("plant", name) for name in PLANT_NUMBERS),
    *(("gains", short_name(p)) for p in PARAMS),
]  # fmt: skip


def _with(path: tuple[Any, ...], value: float) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


class _Deadline(Exception):
    pass


@contextlib.contextmanager
def _deadline(seconds: float) -> Iterator[None]:
    def expired(signum: int, frame: Any) -> None:
        raise _Deadline(f"the run did not end within {seconds:g} s")

    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def _scenario(path: tuple[Any, ...], value: float) -> Any:
    """The scenario with that field set, or None if it was refused in one line naming it."""
    try:
        return parse(_with(path, value), source="fields.toml")
    except ScenarioError as exc:
        text = str(exc)
        assert "\n" not in text and text.startswith("fields.toml"), text
        assert str(path[-1]) in text or path[0] in text, (path, text)
        return None


def _runs_to_its_end(sc: Any) -> None:
    opts = BenchOptions(scenario=sc, out_dir=Path("unused"), trace_name=None, plant="pure")
    with _deadline(RUN_DEADLINE_S):
        try:
            res = simulate(opts)
        except PneubenchError as exc:  # the bench may refuse too: in one line
            assert "\n" not in str(exc), str(exc)
            return
    assert res.metrics["sim_time_s"] == pytest.approx(sc.duration_s)


def test_the_fields_cover_every_plant_parameter_and_gain() -> None:
    numeric_plant = {
        f.name for f in fields(PlantParams) if not isinstance(getattr(PlantParams(), f.name), str)
    }
    assert set(PLANT_NUMBERS) == numeric_plant
    assert parse(BASE, source="fields.toml").n_ticks == 10


@pytest.mark.parametrize("path", FIELDS, ids=[".".join(map(str, p)) for p in FIELDS])
def test_a_hostile_field_is_refused_in_one_line_or_accepted(path: tuple[Any, ...]) -> None:
    for value in HOSTILE:
        sc = _scenario(path, value)
        if sc is not None:
            assert sc.n_ticks <= 10  # nothing accepted makes the run longer than it asked


@given(path=st.sampled_from(FIELDS), value=st.sampled_from(HOSTILE) | st.floats())
def test_an_accepted_hostile_field_makes_a_run_that_ends(
    path: tuple[Any, ...], value: float
) -> None:
    sc = _scenario(path, value)
    if sc is not None:
        _runs_to_its_end(sc)


@pytest.mark.slow
@pytest.mark.parametrize("path", FIELDS, ids=[".".join(map(str, p)) for p in FIELDS])
def test_every_accepted_hostile_field_makes_a_run_that_ends(path: tuple[Any, ...]) -> None:
    for value in HOSTILE:
        sc = _scenario(path, value)
        if sc is not None:
            _runs_to_its_end(sc)

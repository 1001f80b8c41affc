"""Command-line options declared on the settings dataclasses they fill.

A settings dataclass (what a bench run, a study or a node takes) declares with each field a
command line sets that field's option, :func:`option`: its flag, help, argparse ``type`` (a
bounded :class:`~host.base.argtypes.Number`), choices, metavar.  The field's default is the
option's, written once, and argparse's ArgumentDefaultsHelpFormatter prints it
(:class:`host.commands.HelpFormatter`).  :func:`add_options` adds a dataclass's options to a
parser (as a group) or to a group; :func:`from_options` builds the dataclass from the parsed
namespace, and the dataclass's own ``__post_init__`` checks it (:func:`check_options`: each
value within its option's bounds or choices): what it refuses, a ValueError, is the CLI's one line
(:class:`~host.base.errors.UsageError`).  :func:`given` says whether an option was typed at all.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, TypeVar

from host.base.argtypes import Number
from host.base.errors import UsageError

T = TypeVar("T")

OPTION = "pneubench.option"
"""The key of a field's :class:`Opt` in its ``metadata``."""
GIVEN = "_options_given"
"""The namespace attribute that holds the destinations of the options typed."""


@dataclasses.dataclass(frozen=True)
class Opt:
    """One field's option.  ``flag``: ``--name`` (its destination, ``name``, may differ from
    the field's); ``switch``: a flag without a value (``store_true``, a bool field);
    ``parse``: turns the typed text into the field's value when the dataclass is built
    (ValueError: refused, in its own words), for a value argparse keeps as typed."""

    flag: str
    help: str
    type: Callable[[str], object] | None = None
    choices: Sequence[str] | None = None
    metavar: str | None = None
    switch: bool = False
    parse: Callable[[str], object] | None = None

    @property
    def dest(self) -> str:
        return self.flag.removeprefix("--").replace("-", "_")


def option(
    default: T,
    flag: str,
    help: str,
    *,
    type: Callable[[str], object] | None = None,
    choices: Sequence[str] | None = None,
    metavar: str | None = None,
    parse: Callable[[str], object] | None = None,
) -> T:
    """A dataclass field with its option (see :class:`Opt`); a bool default (False) is a
    switch, which typing sets."""
    if default is True:
        raise TypeError(f"{flag}: a switch is off by default")
    opt = Opt(flag, help, type, choices, metavar, isinstance(default, bool), parse)
    field: T = dataclasses.field(default=default, metadata={OPTION: opt})
    return field


class Declared(NamedTuple):
    """A field that has an option: its name, default and option."""

    name: str
    default: object
    opt: Opt


def options(cls: type, names: Sequence[str] = ()) -> list[Declared]:
    """``cls``'s fields that have an option: ``names`` in that order, else all of them in the
    dataclass's order."""
    found = {
        f.name: Declared(f.name, f.default, f.metadata[OPTION])
        for f in dataclasses.fields(cls)
        if OPTION in f.metadata
    }
    missing = [n for n in names if n not in found]
    if missing:
        raise TypeError(f"{cls.__name__} has no option for {', '.join(missing)}")
    return [found[n] for n in names] if names else list(found.values())


class _Store(argparse.Action):
    """argparse's ``store`` (or with ``nargs=0`` its ``store_true``), noting what was typed."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: object,
        option_string: str | None = None,
    ) -> None:
        setattr(namespace, self.dest, True if self.nargs == 0 else values)
        typed: frozenset[str] = getattr(namespace, GIVEN, frozenset())
        setattr(namespace, GIVEN, typed | {self.dest})


def add_options(
    p: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *names: str,
    title: str | None = None,
) -> argparse.ArgumentParser | argparse._ArgumentGroup:
    """Add ``cls``'s options (``names``, else all) at the fields' defaults: into a group of
    their own titled ``title`` on a parser, else into ``p`` itself.  Returns where they went."""
    g = p.add_argument_group(title) if title and isinstance(p, argparse.ArgumentParser) else p
    for f in options(cls, names):
        opt = f.opt
        kwargs: dict[str, Any] = {"nargs": 0} if opt.switch else {"type": opt.type}
        if opt.choices is not None:
            kwargs["choices"] = opt.choices
        if opt.metavar is not None:
            kwargs["metavar"] = opt.metavar
        g.add_argument(opt.flag, action=_Store, default=f.default, help=opt.help, **kwargs)
    return g


def given(args: argparse.Namespace, dest: str) -> bool:
    """Whether the option of destination ``dest`` was typed (an option :func:`add_options`
    added), even at its default's value."""
    return dest in getattr(args, GIVEN, ())


def from_options(cls: type[T], args: argparse.Namespace, **fixed: object) -> T:
    """``cls`` from the options parsed into ``args`` (those ``args`` has; the others at their
    defaults) and ``fixed``; UsageError (one line, the dataclass's own words) if it refuses."""
    values: dict[str, object] = {}
    try:
        for f in options(cls):
            opt = f.opt
            if f.name in fixed or not hasattr(args, opt.dest):
                continue
            value = getattr(args, opt.dest)
            parse = opt.parse if opt.parse is not None and value is not None else None
            values[f.name] = parse(value) if parse is not None else value
        return cls(**values, **fixed)
    except ValueError as exc:  # a parse or the dataclass's own check
        raise UsageError(str(exc)) from None


def check_options(obj: object) -> None:
    """ValueError (one line, naming the field) for a value of ``obj`` outside its option's
    choices or :class:`~host.base.argtypes.Number`: a dataclass built in code is held to the
    command line's bounds (``__post_init__`` calls this)."""
    for f in options(type(obj)):
        opt, number = f.opt, f.opt.type
        value = getattr(obj, f.name)
        if opt.choices is not None and value not in opt.choices:
            raise ValueError(f"{f.name} must be one of {', '.join(opt.choices)}, got {value!r}")
        if not isinstance(number, Number) or value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{f.name} must be {number.describe()}, got {value!r}")
        if not (math.isfinite(value) and number.admits(value)):
            raise ValueError(f"{f.name} must be {number.describe()}, got {value!r}")

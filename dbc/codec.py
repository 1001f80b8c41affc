"""Frame encode and decode through bit layouts precomputed from the database.

:class:`FrameCodec` reads one message's signals (start bit, length, sign,
scale, offset, range, value table) once and generates a specialised Python
function for each direction, as ``collections.namedtuple`` does: the hot
path is a handful of shifts and masks, no per-call lookup of the layout.
The result is bit-exact with cantools (tests/dbc/test_dbc_codec.py checks random
values of every signal in both directions):

- physical -> raw is cantools' rule for the signal's conversion:
  ``round((value - offset) / scale)`` with Python's round-half-to-even, and
  for integer scale and offset cantools' exact ``divmod`` shortcut (for a
  float the plain quotient: exactly what the shortcut gives, as the quotient
  of an exact multiple is exact);
- raw -> physical is ``raw * scale + offset`` (the raw integer itself when
  scale is 1 and offset 0);
- ``strict=True`` rejects what cantools' strict encode rejects: a missing or
  unknown signal, a non-number, a raw value that does not fit its field, and
  a value outside the signal's [minimum, maximum] by more than
  ``|scale| * 1e-6`` (a raw value named in the value table is allowed);
- raw values are masked to their field width on packing (two's complement
  for signed fields) and sign-extended on unpacking.

Hot path: :meth:`FrameCodec.packer` and :meth:`FrameCodec.unpacker` generate
a function for the signals a node writes or reads, in the order it names
them (positional arguments, a tuple back: no dict per frame); strict encode
is generated too (its checks unrolled per signal), and explains a refusal
through the one readable check, :meth:`FrameCodec.check`.

Supported: little-endian integer signals without multiplexing (every frame
of this bench); any other layout raises ``NotImplementedError`` at build.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from functools import cache
from typing import Any

import numpy as np

import dbc


class EncodeError(ValueError):
    """A value the frame cannot carry (strict encode): names the signal and the range."""


def _is_int(x: float) -> bool:
    return isinstance(x, int) or float(x).is_integer()


class _Field:
    """One signal's layout and conversion, read from cantools once."""

    __slots__ = (
        "name",
        "start",
        "length",
        "signed",
        "mask",
        "scale",
        "offset",
        "kind",
        "minimum",
        "maximum",
        "tolerance",
        "choices",
    )

    def __init__(self, sig: Any) -> None:
        if (
            sig.byte_order != "little_endian"
            or sig.is_float
            or sig.is_multiplexer
            or sig.multiplexer_ids
        ):
            raise NotImplementedError(
                f"signal {sig.name}: only little-endian integer signals "
                "without multiplexing are supported"
            )
        self.name = str(sig.name)
        self.start = int(sig.start)
        self.length = int(sig.length)
        self.signed = bool(sig.is_signed)
        self.mask = (1 << self.length) - 1
        self.scale = sig.scale
        self.offset = sig.offset
        if sig.scale == 1 and sig.offset == 0:
            self.kind = "identity"
        elif _is_int(sig.scale) and _is_int(sig.offset):
            self.kind = "integer"
            self.scale, self.offset = int(sig.scale), int(sig.offset)
        else:
            self.kind = "linear"
        self.minimum = sig.minimum
        self.maximum = sig.maximum
        self.tolerance = abs(sig.scale) * 1e-6
        self.choices = frozenset(int(v) for v in (sig.choices or {}))

    def to_raw_expr(self, v: str) -> str:
        """Python expression: physical value ``v`` -> raw (cantools' numeric_scaled_to_raw)."""
        if self.kind == "identity":
            return f"round({v})"
        if self.kind == "integer":  # a float: the quotient (exact when divmod's would be)
            return (
                f"(round(({v} - {self.offset!r}) / {self.scale!r}) if {v}.__class__ is float "
                f"else _int_raw({v}, {self.offset!r}, {self.scale!r}))"
            )
        return f"round(({v} - {self.offset!r}) / {self.scale!r})"

    def column_expr(self, w: str) -> str:
        """numpy expression: the physical values of this signal from a ``uint64`` word array."""
        raw = f"(({w} >> _np.uint64({self.start})) & _np.uint64({self.mask:#x}))"
        if self.length < 64 or self.signed:  # a 64-bit unsigned field stays uint64
            raw = f"{raw}.astype(_np.int64)"  # a 64-bit signed one is its two's complement
        if self.signed and self.length < 64:
            raw = f"_signed({raw}, {self.length})"
        return raw if self.kind == "identity" else f"({raw} * {self.scale!r} + {self.offset!r})"

    def float_raw_expr(self, v: str) -> str:
        """Python expression: physical value ``v``, taken as a float -> raw (:meth:`to_raw_expr`'s
        rule for a float, in plain arithmetic)."""
        if self.kind == "identity":
            return f"round(float({v}))"
        return f"round((float({v}) - {self.offset!r}) / {self.scale!r})"

    def to_phys_expr(self, raw: str) -> str:
        """Python expression: raw -> physical value (cantools' raw_to_scaled)."""
        if self.kind == "identity":
            return raw
        return f"{raw} * {self.scale!r} + {self.offset!r}"

    def strict_lines(self, v: str, raw: str) -> list[str]:
        """Statements: ``raw`` = the raw value of ``v``, or ``return None`` where
        :meth:`FrameCodec.check` would refuse ``v`` (the same tests, in its order)."""
        lo, hi = (-(1 << (self.length - 1)), (1 << (self.length - 1)) - 1) if self.signed else (
            0, self.mask)  # fmt: skip
        lines = [
            f"if {v}.__class__ is bool or not isinstance({v}, _NUMBER): return None",
            f"{raw} = {self.to_raw_expr(v)}",
            f"if not {lo} <= {raw} <= {hi}: return None",
        ]
        bounds = []
        if self.minimum is not None:
            bounds.append(f"{v} < {self.minimum - self.tolerance!r}")
        if self.maximum is not None:
            bounds.append(f"{v} > {self.maximum + self.tolerance!r}")
        if bounds:
            cond = " or ".join(bounds)
            if self.choices:
                cond = f"({cond}) and {raw} not in {sorted(self.choices)!r}"
            lines.append(f"if {cond}: return None")
        return lines

    def unpack_expr(self, word: str) -> str:
        expr = f"(({word} >> {self.start}) & {self.mask:#x})"
        if self.signed:
            half = 1 << (self.length - 1)
            expr = f"(((({word} >> {self.start}) + {half:#x}) & {self.mask:#x}) - {half:#x})"
        return expr


def _signed(raw: Any, length: int) -> Any:
    """Two's complement of ``length``-bit raw values (an int64 array), sign-extended."""
    return raw - ((raw >> (length - 1)) << length)


def _int_raw(value: float, offset: int, scale: int) -> int:
    """cantools' raw value for an integer scale and offset (exact when it divides)."""
    raw = value - offset
    quotient, remainder = divmod(raw, scale)
    return round(quotient) if remainder == 0 else round(raw / scale)


class FrameCodec:
    """Encode and decode one message of the database.

    Parameters
    ----------
    message : cantools Message
        The message (``dbc.load().get_message_by_name(...)``).

    Attributes: ``name``, ``frame_id``, ``length``, ``signals`` (names in the
    DBC's order).
    """

    def __init__(self, message: Any) -> None:
        self.name = str(message.name)
        self.frame_id = int(message.frame_id)
        self.length = int(message.length)
        self._fields = [_Field(s) for s in message.signals]
        self.signals = tuple(f.name for f in self._fields)
        self._by_name = {f.name: f for f in self._fields}
        self._hot: dict[tuple[str, tuple[str, ...]], Callable[..., Any]] = {}
        ns = self._compile(self._source())
        self.encode_raw: Callable[[Mapping[str, int]], bytes] = ns["encode_raw"]
        self._encode_lax: Callable[[Mapping[str, float]], bytes] = ns["encode_lax"]
        self._encode_strict: Callable[[Mapping[str, float]], bytes | None] = ns["encode_strict"]
        self.decode_raw: Callable[[bytes | bytearray], dict[str, int]] = ns["decode_raw"]
        self.decode: Callable[[bytes | bytearray], dict[str, float | int]] = ns["decode"]
        self.encode_raw.__doc__ = "Pack raw integers by signal name (masked to their widths)."
        self.decode_raw.__doc__ = "Raw integers by signal name from the first ``length`` bytes."
        self.decode.__doc__ = "Physical values by signal name (numbers, not value-table names)."

    @staticmethod
    def _compile(source: str) -> dict[str, Any]:
        ns: dict[str, Any] = {"_int_raw": _int_raw, "_NUMBER": (int, float)}
        exec(source, ns)  # noqa: S102 - code generated from the database's layout
        return ns

    def _source(self) -> str:
        n = self.length
        pack = " | ".join(f"((v[{f.name!r}] & {f.mask:#x}) << {f.start})" for f in self._fields)
        pack_phys = " | ".join(
            f"(({f.to_raw_expr(f'v[{f.name!r}]')} & {f.mask:#x}) << {f.start})"
            for f in self._fields
        )
        raw_items = ", ".join(f"{f.name!r}: {f.unpack_expr('w')}" for f in self._fields)
        phys_items = ", ".join(
            f"{f.name!r}: {f.to_phys_expr(f.unpack_expr('w'))}" for f in self._fields
        )
        strict = [f"    if len(v) != {len(self._fields)}: return None", "    try:"]
        strict += [f"        x{i} = v[{f.name!r}]" for i, f in enumerate(self._fields)]
        strict += ["    except KeyError:", "        return None"]
        for i, f in enumerate(self._fields):
            strict += [f"    {line}" for line in f.strict_lines(f"x{i}", f"r{i}")]
        pack_checked = " | ".join(
            f"((r{i} & {f.mask:#x}) << {f.start})" for i, f in enumerate(self._fields)
        )
        strict.append(f"    return ({pack_checked or '0'}).to_bytes({n}, 'little')")
        return "\n".join(
            (
                "def encode_raw(v):",
                f"    return ({pack or '0'}).to_bytes({n}, 'little')",
                "def encode_strict(v):",
                *strict,
                "def encode_lax(v):",
                f"    return ({pack_phys or '0'}).to_bytes({n}, 'little')",
                "def decode_raw(data):",
                f"    w = int.from_bytes(data[:{n}], 'little')",
                f"    return {{{raw_items}}}",
                "def decode(data):",
                f"    w = int.from_bytes(data[:{n}], 'little')",
                f"    return {{{phys_items}}}",
            )
        )

    def encode(self, values: Mapping[str, float], *, strict: bool = True) -> bytes:
        """Pack physical values by signal name.

        ``strict`` (default): every signal present, numbers only, each within
        its [minimum, maximum] (as cantools' strict encode); raises
        :class:`EncodeError`.  Without it the values are converted and masked
        to their field widths unchecked.
        """
        if not strict:
            return self._encode_lax(values)
        data = self._encode_strict(values)
        if data is None:  # refused: say why
            self.check(values)
            raise AssertionError(f"{self.name}: strict encode refused {values!r}")  # unreachable
        return data

    def packer(self, names: Sequence[str]) -> Callable[..., bytearray]:
        """A function packing the physical values of ``names`` (positional, in that order).

        The other signals are 0 (the E2E fields, filled in afterwards).  No
        range check (as ``encode(strict=False)``): the caller clamps.  Returns
        a new ``bytearray`` of :attr:`length` bytes.
        """
        return self._generated("pack", tuple(names))

    def unpacker(self, names: Sequence[str]) -> Callable[[bytes | bytearray], tuple]:
        """A function returning the physical values of ``names`` from a payload, as a tuple."""
        return self._generated("unpack", tuple(names))

    def _generated(self, kind: str, names: tuple[str, ...]) -> Callable[..., Any]:
        key = (kind, names)
        f = self._hot.get(key)
        if f is None:
            unknown = [n for n in names if n not in self._by_name]
            if unknown or len(set(names)) != len(names):
                raise KeyError(f"{self.name}: unknown or repeated signals in {list(names)}")
            fields = [self._by_name[n] for n in names]
            args = ", ".join(f"a{i}" for i in range(len(fields)))
            if kind == "pack":
                body = " | ".join(
                    f"(({fl.to_raw_expr(f'a{i}')} & {fl.mask:#x}) << {fl.start})"
                    for i, fl in enumerate(fields)
                )
                src = (
                    f"def pack({args}):\n"
                    f"    return bytearray(({body or '0'}).to_bytes({self.length}, 'little'))"
                )
            else:
                items = "".join(f"{fl.to_phys_expr(fl.unpack_expr('w'))}, " for fl in fields)
                src = (
                    f"def unpack(data):\n"
                    f"    w = int.from_bytes(data[:{self.length}], 'little')\n"
                    f"    return ({items})"
                )
            f = self._compile(src)[kind]
            self._hot[key] = f
        return f

    def array_packer_source(self, fn_name: str, names: Sequence[str]) -> str:
        """Source of :meth:`packer` for a compiled loop: ``fn_name(out, at, a0, a1, ...)``.

        Writes the frame's :attr:`length` bytes into the byte array ``out`` from
        index ``at``, the other signals 0 (as :meth:`packer`).  Plain integer
        arithmetic on a 64-bit word (numba compiles it; Python runs it too):
        each argument is converted as a float would be by :meth:`packer`
        (``round`` of ``(value - offset) / scale``, half to even; an integer
        argument is taken as that float, exact below 2**53).
        """
        fields = self._named(names)
        args = ", ".join(f"a{i}" for i in range(len(fields)))
        terms = " | ".join(
            f"(({fl.float_raw_expr(f'a{i}')} & {fl.mask:#x}) << {fl.start})"
            for i, fl in enumerate(fields)
        )
        return "\n".join(
            (
                f"def {fn_name}(out, at, {args}):",
                f"    w = {terms or '0'}",
                f"    for i in range({self.length}):",
                "        out[at + i] = (w >> (8 * i)) & 0xFF",
            )
        )

    def array_unpacker_source(self, fn_name: str, names: Sequence[str]) -> str:
        """Source of :meth:`unpacker` for a compiled loop: ``fn_name(data, at)`` -> a tuple.

        Reads the frame from the byte array ``data`` at index ``at``; the
        values are :meth:`unpacker`'s (the same shifts, masks and scaling).
        """
        fields = self._named(names)
        items = "".join(f"{fl.to_phys_expr(fl.unpack_expr('w'))}, " for fl in fields)
        return "\n".join(
            (
                f"def {fn_name}(data, at):",
                "    w = 0",
                f"    for i in range({self.length}):",
                "        w |= int(data[at + i]) << (8 * i)",
                f"    return ({items})",
            )
        )

    def column_unpacker(self, names: Sequence[str]) -> Callable[[Any], tuple[Any, ...]]:
        """:meth:`unpacker` over many frames at once: ``f(words)`` -> one array per signal.

        ``words``: each frame's first 8 bytes as a little-endian ``uint64`` array
        (the frames zero-padded to 8 bytes).  Each signal's array holds what
        :meth:`unpacker` gives frame by frame: int64 raw values where the
        signal has no scaling (or an integer one; uint64 for a 64-bit unsigned
        one), float64 ``raw * scale + offset`` otherwise, the same IEEE operations.
        """
        key = ("column", tuple(names))
        f = self._hot.get(key)
        if f is None:
            fields = self._named(names)
            items = "".join(f"{fl.column_expr('w')}, " for fl in fields)
            src = f"def unpack(w):\n    return ({items})"
            ns: dict[str, Any] = {"_np": np, "_signed": _signed}
            exec(src, ns)  # noqa: S102 - code generated from the database's layout
            f = ns["unpack"]
            self._hot[key] = f
        return f

    def _named(self, names: Sequence[str]) -> list[_Field]:
        unknown = [n for n in names if n not in self._by_name]
        if unknown or len(set(names)) != len(names):
            raise KeyError(f"{self.name}: unknown or repeated signals in {list(names)}")
        return [self._by_name[n] for n in names]

    def check(self, values: Mapping[str, float]) -> None:
        """Raise :class:`EncodeError` for what cantools' strict encode refuses."""
        missing = [s for s in self.signals if s not in values]
        unknown = [s for s in values if s not in self._by_name]
        if missing or unknown:
            what = f"missing {missing}" if missing else f"unknown {unknown}"
            raise EncodeError(f"{self.name}: signals {what}")
        for f in self._fields:
            v = values[f.name]
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise EncodeError(f"{self.name}.{f.name}: expected a number, got {v!r}")
            raw = _raw_of(f, v)
            lo, hi = (
                (-(1 << (f.length - 1)), (1 << (f.length - 1)) - 1) if f.signed else (0, f.mask)
            )
            if not lo <= raw <= hi:
                raise EncodeError(
                    f"{self.name}.{f.name}: {v} does not fit its {f.length}-bit field"
                )
            if f.choices and raw in f.choices:
                continue
            if f.minimum is not None and v < f.minimum - f.tolerance:
                raise EncodeError(f"{self.name}.{f.name}: {v} is below its minimum {f.minimum}")
            if f.maximum is not None and v > f.maximum + f.tolerance:
                raise EncodeError(f"{self.name}.{f.name}: {v} is above its maximum {f.maximum}")

    def in_range(self, name: str, value: float) -> bool:
        """True if a physical value lies within the signal's [minimum, maximum]."""
        lo, hi = self.range_bounds(name)
        return lo <= value <= hi

    def range_bounds(self, name: str) -> tuple[float, float]:
        """What :meth:`in_range` accepts: [minimum, maximum] widened by ``|scale| * 1e-6``.

        -inf or inf where the DBC gives no bound (a compiled loop checks against these).
        """
        f = self._by_name[name]
        lo = -math.inf if f.minimum is None else f.minimum - f.tolerance
        hi = math.inf if f.maximum is None else f.maximum + f.tolerance
        return lo, hi

    def limits(self, name: str) -> tuple[float, float]:
        """The signal's physical [minimum, maximum] as the DBC gives them."""
        f = self._by_name[name]
        return f.minimum, f.maximum

    def beyond_maximum(self, name: str) -> tuple[int, int] | None:
        """Raw values an unsigned signal's field carries above its DBC maximum, or None.

        What a faulty sender could put on the bus that a receiver's range check
        must refuse (the fault layer's ``out-of-range``).
        """
        f = self._by_name[name]
        if f.signed or f.maximum is None:
            return None
        top = _raw_of(f, f.maximum)
        return (top + 1, f.mask) if top < f.mask else None


def _raw_of(f: _Field, v: float) -> int:
    if f.kind == "identity":
        return round(v)
    if f.kind == "integer":
        return _int_raw(v, f.offset, f.scale)
    return round((v - f.offset) / f.scale)


@cache
def codec(frame_id: int) -> FrameCodec:
    """The codec of a frame of the database, built once per process."""
    return FrameCodec(dbc.load().get_message_by_frame_id(frame_id))

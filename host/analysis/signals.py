"""Signals by their DBC names: every sample of one signal in a run's frames, in physical units.

A user names a signal as the DBC writes it, ``RodPosition`` or
``PLANT_FEEDBACK.RodPosition`` (the message's name first where two messages share a
signal name); :func:`resolve` checks the name against the database the first time it is
used and refuses an unknown one in one line that names the nearest ones.
:func:`samples` decodes that signal from every frame of its message (frames whose E2E
check fails are not used: a receiving node refuses them), with each frame's time from
tick 0, through the codec generated from the DBC (:mod:`dbc.codec`).
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import dbc
from dbc import e2e
from dbc.codec import codec
from host.analysis.trace import Record
from host.base.errors import InputError


@dataclass(frozen=True)
class SignalRef:
    """One signal of one message, as the DBC defines it."""

    message: str
    signal: str
    frame_id: int
    unit: str
    minimum: float | None
    maximum: float | None
    choices: tuple[tuple[int, str], ...] = ()
    """The value table (raw value, name), for enum signals such as NodeState."""
    bits: tuple[str, ...] = ()
    """The names of a bit-field signal's bits, bit 0 first (the DBC's ``BitNames``)."""

    @property
    def name(self) -> str:
        return f"{self.message}.{self.signal}"

    def value_of(self, text: str) -> int:
        """The raw value of a value-table name (``"SAFE"``); InputError naming the choices."""
        for raw, label in self.choices:
            if label == text:
                return raw
        names = ", ".join(label for _, label in self.choices) or "none"
        raise InputError(f"{self.name} has no value {text!r} (its values: {names})")

    def mask_of(self, text: str) -> int:
        """The mask of bit names (``"LEARNING_FROZEN"``, ``"FB_TIMEOUT|SP_TIMEOUT"``)."""
        mask = 0
        for name in (n.strip() for n in text.split("|")):
            if name not in self.bits:
                names = ", ".join(self.bits) or "none: not a bit field"
                raise InputError(f"{self.name} has no bit {name!r} (its bits: {names})")
            mask |= 1 << self.bits.index(name)
        return mask


@cache
def _table() -> tuple[dict[str, SignalRef], dict[str, list[SignalRef]]]:
    """Every signal by ``MESSAGE.Signal``, and by bare signal name (a list: names may repeat)."""
    full: dict[str, SignalRef] = {}
    bare: dict[str, list[SignalRef]] = {}
    for msg in dbc.load().messages:
        for sig in msg.signals:
            choices = tuple(
                sorted((int(raw), str(label)) for raw, label in (sig.choices or {}).items())
            )
            attrs = sig.dbc.attributes if sig.dbc is not None else {}
            bits = tuple(str(attrs["BitNames"].value).split()) if "BitNames" in attrs else ()
            ref = SignalRef(
                str(msg.name),
                str(sig.name),
                int(msg.frame_id),
                str(sig.unit or ""),
                None if sig.minimum is None else float(sig.minimum),
                None if sig.maximum is None else float(sig.maximum),
                choices,
                bits,
            )
            full[ref.name] = ref
            bare.setdefault(ref.signal, []).append(ref)
    return full, bare


def resolve(name: str) -> SignalRef:
    """The signal ``name`` (``Signal`` or ``MESSAGE.Signal``); InputError naming the nearest."""
    full, bare = _table()
    text = name.strip()
    if text in full:
        return full[text]
    if text in bare:
        refs = bare[text]
        if len(refs) == 1:
            return refs[0]
        raise InputError(
            f"signal {text!r} is in several messages: name one of {', '.join(r.name for r in refs)}"
        )
    near = difflib.get_close_matches(text, [*bare, *full], n=4, cutoff=0.5)
    hint = f"; did you mean {', '.join(near)}?" if near else ""
    raise InputError(f"the DBC has no signal {text!r}{hint}")


def message_id(name: str) -> int:
    """The frame id of the message ``name``; InputError naming the nearest."""
    names = {str(m.name): int(m.frame_id) for m in dbc.load().messages}
    if name in names:
        return names[name]
    near = difflib.get_close_matches(name, list(names), n=4, cutoff=0.5)
    hint = f"; did you mean {', '.join(near)}?" if near else ""
    raise InputError(f"the DBC has no message {name!r}{hint}")


@dataclass(frozen=True)
class Samples:
    """One signal over a run: times in s from tick 0, physical values, in frame order."""

    ref: SignalRef
    t_s: tuple[float, ...]
    values: tuple[float, ...]

    def between(self, start_s: float, end_s: float) -> Samples:
        """The samples with ``start_s <= t < end_s`` (a small tolerance for float times)."""
        eps = 1e-9
        keep = [i for i, t in enumerate(self.t_s) if start_s - eps <= t < end_s - eps]
        return Samples(
            self.ref, tuple(self.t_s[i] for i in keep), tuple(self.values[i] for i in keep)
        )


def samples(records: Sequence[Record], ref: SignalRef, *, t0: float) -> Samples:
    """Every sample of ``ref`` in ``records`` (E2E-checked frames of its length only)."""
    c = codec(ref.frame_id)
    unpack = c.unpacker((ref.signal,))  # generated once per signal set, cached
    protected = ref.frame_id in dbc.PROTECTED_FRAME_IDS
    data_id = dbc.e2e_data_id(ref.frame_id) if protected else 0
    t_out: list[float] = []
    v_out: list[float] = []
    for rec in records:
        if rec.can_id != ref.frame_id or len(rec.data) != c.length:
            continue
        if protected and not e2e.check(data_id, rec.data):
            continue
        t_out.append(round(rec.t_s - t0, 9))
        v_out.append(float(unpack(rec.data)[0]))
    return Samples(ref, tuple(t_out), tuple(v_out))


def frame_times(records: Sequence[Record], frame_id: int, *, t0: float) -> list[float]:
    """The time from tick 0 of every frame with ``frame_id`` (whatever its content)."""
    return [round(r.t_s - t0, 9) for r in records if r.can_id == frame_id]

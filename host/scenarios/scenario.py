"""Scenarios: the data a bench run is made of.

A scenario is a TOML file: the reference profile, the payload profile, the
plant's assumptions (orientation, initial chamber pressures, ...), the
controller and its gains, and any gain changes pushed during the run.
Shipped scenarios live in ``host/scenarios/*.toml`` and are named by their
file stem (``paper-tracking``); any other path to a ``.toml`` file works too.

Format (every time in seconds, every position in metres)::

    name = "paper-tracking"
    description = "..."
    duration_s = 20.0
    controller = "ilc"            # ilc | pid | learning_ilc | it2_fuzzy | ts_observer
    start_m = 0.0                 # reference value before the first segment (ramps start here)
    repeat = 1                    # play the segment list this many times
    trial_s = 4.0                 # learning ILC: trial length (default: one cycle)
    payload = [[0.0, 10.0], [6.0, 15.0]]   # piecewise constant [t, kg]

    [[reference]]                 # segments, played in order
    hold = 0.1                    # hold a value ...
    for_s = 5.0
    [[reference]]
    ramp_to = 0.15                # ... ramp linearly from the previous value ...
    for_s = 1.0
    [[reference]]
    sine = { offset = 0.1, amplitude = 0.02, freq_hz = 0.5 }   # ... or a sine
    for_s = 4.0

    [plant]                       # sim_bridge PlantParams overrides
    orientation = "vertical"

    [gains]                       # firmware parameters at start, physical units
    ilc_m0 = 60.0                 # (table names or short names without _q16/_mv/_um)

    [[gain_change]]               # pushed over XCP during the run
    t = 10.0
    gains = { ilc_m0 = 40.0 }

    seed = 7                      # of the faults' random streams (default 0)
    [[fault]]                     # a fault on a node's bus (host/interfaces/faultspec.py)
    name = "drop"
    p = 0.1
    ids = [0x100]
    [expect]                      # what the run must show (docs/expectations.md); the
    clean = true                  # verdict and the exit status follow it.  Default: clean
    settle_within_m = 0.002       # (no SAFE entry, refused change, silent node, lost data);
    [[expect.band]]               # `expect = "clean"` is short for clean alone
    signal = "RodPosition"
    lo = 0.098
    hi = 0.102
    from_s = 6.0
    to_s = 9.0
    [expect.learning]
    rms_reduction = 10.0
    final_rms_m = 0.001

A profile is sampled at the 100 Hz ticks ``t_k = k * 0.01``; a hold
segment of ``for_s`` covers ``round(for_s / 0.01)`` samples.

Bounds (a file is data from anywhere): ``name`` is a plain name (letters,
digits, ``.``, ``_``, ``-``; it names the default output directory
``runs/NAME-CONTROLLER``); ``duration_s``, each ``for_s``, the whole profile
(``repeat`` times the cycle) and ``trial_s`` lie between one period and
:data:`MAX_DURATION_S`; the file is at most :data:`MAX_FILE_BYTES`.  Each
check fails before anything of that size is built.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, TypedDict, Unpack

from dbc import PERIOD_S
from dbc.enums import CONTROLLER_NAMES as CONTROLLERS
from firmware_model.calibration import validate
from firmware_model.params import Params
from host.base.errors import InputError
from host.base.jsonfile import FileTooLarge, read_bounded, write_json
from host.gains.units import format_physical, resolve, to_raw
from host.interfaces.faultspec import FaultSpec, FaultSpecError, from_mapping
from sim_bridge.params import PlantParamError, PlantParams

__all__ = [
    "CONTROLLERS",
    "PERIOD_S",
    "Band",
    "Expectations",
    "GainChange",
    "LearningGoal",
    "Scenario",
    "ScenarioError",
    "freeze",
    "initial_params",
    "load",
    "loads",
    "parse",
    "shipped_names",
    "trial_samples",
    "with_trials",
]

POSITION_MIN_M = 0.0
POSITION_MAX_M = 0.2
MAX_DURATION_S = 3600.0
"""Longest run a scenario may ask for (1 h: 360,000 ticks); also the longest trace analysed."""
MAX_TICKS = round(MAX_DURATION_S / PERIOD_S)
STEP_MIN_M = 0.005
"""A setpoint jump of at least this between two ticks is a step (metrics.json's ``steps``)."""
MAX_FILE_BYTES = 1 << 20
"""Largest scenario file read (a TOML scenario is a few hundred bytes)."""
MAX_FROZEN_BYTES = 64 << 20
"""Largest frozen (resolved) scenario read: it lists every tick's setpoint."""
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


class ScenarioError(InputError):
    """A scenario file that cannot be used; the message names the field."""


@dataclass(frozen=True)
class Band:
    """``signal`` (a DBC signal name) within ``[lo, hi]`` (its unit) over ``[from_s, to_s)``."""

    signal: str
    lo: float
    hi: float
    from_s: float = 0.0
    to_s: float | None = None
    """None: to the end of the run."""
    name: str = ""
    """What the band means, in the user's words (default: the band as written)."""


@dataclass(frozen=True)
class LearningGoal:
    """Over the trials marked by SETPOINT.TrialStart (metrics.json's ``trials``)."""

    rms_reduction: float | None = None
    """Trial 0's RMS error over the best later trial's RMS error, at least this."""
    final_rms_m: float | None = None
    """The last trial's RMS error at most this (m)."""


@dataclass(frozen=True)
class Expectations:
    """What a run of the scenario must show (``expect``); its verdict is judged on these alone.

    Everything else the run shows is a note beside the verdict.  A scenario that
    declares nothing is judged on ``clean`` alone: no run is called good that had a
    SAFE entry, a refused change, a silent node or lost data, unless its scenario says
    ``clean = false`` (a fault test, judged on what it declares instead).
    """

    clean: bool = True
    """No problem event (:data:`host.analysis.events.PROBLEMS`)."""
    settle_within_m: float | None = None
    """After every setpoint step the position enters ``target +- this`` and stays (1 s, or
    half the step if shorter): metrics.json's per-step rule, at this width."""
    bands: tuple[Band, ...] = ()
    learning: LearningGoal | None = None
    declared: bool = False
    """The scenario had an ``expect`` key (False: the default, clean alone)."""

    def to_toml_dict(self) -> dict[str, object]:
        """The ``[expect]`` table that :func:`parse` reads back as these expectations."""
        out: dict[str, object] = {"clean": self.clean}
        if self.settle_within_m is not None:
            out["settle_within_m"] = self.settle_within_m
        if self.bands:
            out["band"] = [
                {k: v for k, v in vars(b).items() if v is not None and v != ""} for b in self.bands
            ]
        if self.learning is not None:
            out["learning"] = {k: v for k, v in vars(self.learning).items() if v is not None}
        return out


@dataclass(frozen=True)
class GainChange:
    t_s: float
    gains: dict[str, int]
    """Raw values by table name, pushed over XCP at ``t_s``."""


class ScenarioChanges(TypedDict, total=False):
    """The fields :meth:`Scenario.replace` may change, with their types."""

    name: str
    description: str
    duration_s: float
    controller: str
    reference: tuple[float, ...]
    trial_starts: tuple[int, ...]
    payload: tuple[tuple[float, float], ...]
    plant: dict[str, Any]
    gains: dict[str, int]
    gain_changes: tuple[GainChange, ...]
    source: str
    faults: tuple[FaultSpec, ...]
    seed: int
    expect: Expectations


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    controller: str
    reference: tuple[float, ...]
    """Setpoint at each tick, metres (length = number of ticks)."""
    trial_starts: tuple[int, ...]
    """Tick indices at which a trial of the repetitive reference starts."""
    payload: tuple[tuple[float, float], ...]
    plant: dict[str, Any]
    gains: dict[str, int]
    """Starting parameter values, raw, by table name."""
    gain_changes: tuple[GainChange, ...] = field(default=())
    source: str = ""
    faults: tuple[FaultSpec, ...] = field(default=())
    """Faults injected on the nodes' bus connections (``[[fault]]``)."""
    seed: int = 0
    """Seed of the faults' random streams."""
    expect: Expectations = field(default_factory=Expectations)
    """What a run must show: the verdict is judged on these (``[expect]``)."""

    @property
    def n_ticks(self) -> int:
        return len(self.reference)

    def payload_at(self, t_s: float) -> float:
        kg = self.payload[0][1]
        for t0, value in self.payload:
            if t_s + 1e-9 >= t0:
                kg = value
            else:
                break
        return kg

    def replace(self, **changes: Unpack[ScenarioChanges]) -> Scenario:
        from dataclasses import replace

        return replace(self, **changes)


def shipped_names() -> list[str]:
    pkg = resources.files("host.scenarios")
    return sorted(p.name[:-5] for p in pkg.iterdir() if p.name.endswith(".toml"))


def load(name_or_path: str, *, duration_s: float | None = None) -> Scenario:
    """Load a shipped scenario by name or a TOML file by path.

    Raises
    ------
    ScenarioError
        One line naming the file and the offending field.
    """
    path = Path(name_or_path)
    if path.suffix == ".json":
        return _load_frozen(path, duration_s)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ScenarioError(f"scenario file not found: {path}")
        text = _read_capped(path, MAX_FILE_BYTES)
        source = str(path)
    else:
        res = resources.files("host.scenarios").joinpath(f"{name_or_path}.toml")
        if not res.is_file():
            raise ScenarioError(
                f"unknown scenario {name_or_path!r} (shipped: {', '.join(shipped_names())})"
            )
        text = res.read_bytes()
        source = name_or_path
    return loads(text, source=source, duration_s=duration_s)


def loads(text: bytes, *, source: str = "<scenario>", duration_s: float | None = None) -> Scenario:
    """A scenario from the bytes of a TOML file (ScenarioError, one line, if it is none)."""
    if len(text) > MAX_FILE_BYTES:
        raise ScenarioError(f"{source}: larger than {MAX_FILE_BYTES} bytes: not a scenario")
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:  # TOMLDecodeError, or an int of 4301 digits
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{source}: not a scenario: values nested too deeply") from None
    return parse(data, source=source, duration_s=duration_s)


def _read_capped(path: Path, limit: int) -> bytes:
    """The file's bytes; ScenarioError if it is missing, not a regular file or too large."""

    try:
        return read_bounded(path, limit)
    except FileNotFoundError:
        raise ScenarioError(f"scenario file not found: {path}") from None
    except FileTooLarge as exc:
        raise ScenarioError(f"{exc}: not a scenario") from None
    except OSError as exc:
        text = str(exc) if exc.strerror is None else f"{path}: {exc.strerror}"
        raise ScenarioError(text) from None


def _ticks(seconds: float, where: str) -> int:
    """Whole periods in ``seconds``, between one and MAX_TICKS; ScenarioError naming ``where``."""
    if seconds > MAX_DURATION_S + PERIOD_S:  # before any rounding: 1e308 s has no tick count
        raise ScenarioError(f"{where}: longer than {MAX_DURATION_S:g} s, got {seconds:g} s")
    n = round(seconds / PERIOD_S)
    if n < 1:
        raise ScenarioError(f"{where}: shorter than one 10 ms period, got {seconds:g} s")
    if n > MAX_TICKS:
        raise ScenarioError(f"{where}: longer than {MAX_DURATION_S:g} s, got {seconds:g} s")
    return n


def _num(
    data: Mapping[str, Any],
    key: str,
    where: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    positive: bool = False,
) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{where}.{key}: expected a finite number, got {value!r}")
    value = float(value)
    if positive and value <= 0:
        raise ScenarioError(f"{where}.{key}: must be > 0, got {value}")
    if lo is not None and value < lo:
        raise ScenarioError(f"{where}.{key}: must be >= {lo}, got {value}")
    if hi is not None and value > hi:
        raise ScenarioError(f"{where}.{key}: must be <= {hi}, got {value}")
    return value


def _position(data: Mapping[str, Any], key: str, where: str) -> float:
    return _num(data, key, where, lo=POSITION_MIN_M, hi=POSITION_MAX_M)


_TOP_KEYS = {
    "name",
    "description",
    "duration_s",
    "controller",
    "reference",
    "repeat",
    "start_m",
    "trial_s",
    "payload",
    "plant",
    "gains",
    "gain_change",
    "fault",
    "seed",
    "expect",
}
_SEG_KINDS = ("hold", "ramp_to", "sine")


def _segments(segs: Any, src: str, start: float) -> list[float]:
    if not isinstance(segs, list) or not segs:
        raise ScenarioError(f"{src}: reference: expected a non-empty list of segments")
    out: list[float] = []
    prev = start
    for i, seg in enumerate(segs):
        where = f"{src}: reference[{i}]"
        if not isinstance(seg, dict):
            raise ScenarioError(f"{where}: expected a table")
        kinds = [k for k in _SEG_KINDS if k in seg]
        unknown = set(seg) - set(_SEG_KINDS) - {"for_s"}
        if unknown:
            raise ScenarioError(f"{where}: unknown field {sorted(unknown)[0]!r}")
        if len(kinds) != 1:
            raise ScenarioError(f"{where}: needs exactly one of {', '.join(_SEG_KINDS)}")
        if "for_s" not in seg:
            raise ScenarioError(f"{where}.for_s: missing")
        n = _ticks(_num(seg, "for_s", where, positive=True), f"{where}.for_s")
        if len(out) + n > MAX_TICKS:
            raise ScenarioError(
                f"{where}.for_s: the reference would last longer than {MAX_DURATION_S:g} s"
            )
        kind = kinds[0]
        if kind == "hold":
            value = _position(seg, "hold", where)
            out.extend([value] * n)
        elif kind == "ramp_to":
            value = _position(seg, "ramp_to", where)
            out.extend(prev + (value - prev) * (k + 1) / n for k in range(n))
        else:
            sine = seg["sine"]
            if not isinstance(sine, dict):
                raise ScenarioError(f"{where}.sine: expected a table")
            bad = set(sine) - {"offset", "amplitude", "freq_hz"}
            if bad or len(sine) != 3:
                raise ScenarioError(f"{where}.sine: needs exactly offset, amplitude, freq_hz")
            off = _position(sine, "offset", f"{where}.sine")
            amp = _num(sine, "amplitude", f"{where}.sine", lo=0.0)
            f = _num(sine, "freq_hz", f"{where}.sine", positive=True, hi=50.0)
            if off - amp < POSITION_MIN_M or off + amp > POSITION_MAX_M:
                raise ScenarioError(f"{where}.sine: offset +- amplitude leaves [0, 0.2] m")
            out.extend(off + amp * math.sin(2 * math.pi * f * k * PERIOD_S) for k in range(n))
        prev = out[-1]
    return out


def parse(
    data: Mapping[str, object], *, source: str = "<scenario>", duration_s: float | None = None
) -> Scenario:
    src = source
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ScenarioError(f"{src}: unknown field {sorted(unknown)[0]!r}")
    for key in ("name", "reference"):
        if key not in data:
            raise ScenarioError(f"{src}: {key}: missing")
    name, description, controller = _header(data, src)
    profile, trial_n = _profile(data, src)
    n = _length(data, src, duration_s, len(profile))
    # Past the profile's end the last value holds.
    reference = tuple(profile[k] if k < len(profile) else profile[-1] for k in range(n))
    payload = _payload(data.get("payload", [[0.0, 10.0]]), src)
    plant = data.get("plant", {})
    if not isinstance(plant, dict):
        raise ScenarioError(f"{src}: plant: expected a table")
    _check_plant(plant, src)
    gains = _gains(data.get("gains", {}), f"{src}: gains")
    _check_commit(gains, f"{src}: gains")
    changes = _gain_changes(data.get("gain_change", []), src, n)
    expect = _own_expectations(data, src, profile)
    faults = _faults(data.get("fault", []), src)
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ScenarioError(f"{src}: seed: expected an integer, got {seed!r}")

    return Scenario(
        name=name,
        description=description,
        duration_s=n * PERIOD_S,
        controller=controller,
        reference=reference,
        trial_starts=tuple(range(0, n, trial_n)),
        payload=payload,
        plant=plant,
        gains=gains,
        gain_changes=changes,
        source=src,
        faults=faults,
        seed=seed,
        expect=expect,
    )


def _header(data: Mapping[str, Any], src: str) -> tuple[str, str, str]:
    """The scenario's name, description and controller."""
    name = data["name"]
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise ScenarioError(
            f"{src}: name: expected a plain name (letters, digits, '.', '_', '-'; it names "
            f"the output directory), got {name!r}"
        )
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{src}: description: expected a string")
    controller = data.get("controller", "ilc")
    if not isinstance(controller, str) or controller not in CONTROLLERS:
        raise ScenarioError(
            f"{src}: controller: {controller!r} is not one of {', '.join(CONTROLLERS)}"
        )
    return name, description, controller


def _profile(data: Mapping[str, Any], src: str) -> tuple[list[float], int]:
    """The reference's cycle repeated ``repeat`` times, and a trial's length in ticks."""
    repeat = data.get("repeat", 1)
    if isinstance(repeat, bool) or not isinstance(repeat, int) or not 1 <= repeat <= 10000:
        raise ScenarioError(f"{src}: repeat: expected an integer in [1, 10000], got {repeat!r}")
    start = _position(data, "start_m", src) if "start_m" in data else 0.0
    cycle = _segments(data["reference"], src, start)
    if len(cycle) * repeat > MAX_TICKS:
        raise ScenarioError(
            f"{src}: repeat: {repeat} cycles of {len(cycle) * PERIOD_S:g} s last longer "
            f"than {MAX_DURATION_S:g} s"
        )
    trial_n = len(cycle)
    if "trial_s" in data:
        trial_n = _ticks(_num(data, "trial_s", src, positive=True), f"{src}: trial_s")
    return cycle * repeat, trial_n


def _length(data: Mapping[str, Any], src: str, duration_s: float | None, profile_n: int) -> int:
    """The run's length in ticks: ``--duration``, else the scenario's duration_s, else the
    profile's."""
    if duration_s is not None:
        if not math.isfinite(duration_s) or duration_s <= 0:
            raise ScenarioError(f"--duration must be > 0 s, got {duration_s}")
        return _ticks(duration_s, "--duration")
    if "duration_s" in data:
        return _ticks(_num(data, "duration_s", src, positive=True), f"{src}: duration_s")
    return profile_n


def _payload(payload_raw: Any, src: str) -> tuple[tuple[float, float], ...]:
    """The payload's [t, kg] steps: times increasing from 0."""
    if not isinstance(payload_raw, list) or not payload_raw:
        raise ScenarioError(f"{src}: payload: expected a non-empty list of [t, kg] pairs")
    payload: list[tuple[float, float]] = []
    for i, item in enumerate(payload_raw):
        if not (isinstance(item, list) and len(item) == 2):
            raise ScenarioError(f"{src}: payload[{i}]: expected [t, kg]")
        pair = {"t": item[0], "kg": item[1]}
        t = _num(pair, "t", f"{src}: payload[{i}]", lo=0.0)
        kg = _num(pair, "kg", f"{src}: payload[{i}]", lo=0.0, hi=1000.0)
        if payload and t <= payload[-1][0]:
            raise ScenarioError(f"{src}: payload[{i}].t: times must increase")
        payload.append((t, kg))
    if payload[0][0] != 0.0:
        raise ScenarioError(f"{src}: payload[0].t: the first entry must be at t = 0")
    return tuple(payload)


def _gain_changes(raw_changes: Any, src: str, n: int) -> tuple[GainChange, ...]:
    """The [[gain_change]] tables, each within the run's ``n`` ticks, in time order."""
    changes: list[GainChange] = []
    if not isinstance(raw_changes, list):
        raise ScenarioError(f"{src}: gain_change: expected a list of tables")
    for i, ch in enumerate(raw_changes):
        where = f"{src}: gain_change[{i}]"
        if not isinstance(ch, dict) or set(ch) != {"t", "gains"}:
            raise ScenarioError(f"{where}: needs exactly t and gains")
        t = _num(ch, "t", where, lo=0.0, hi=n * PERIOD_S)
        changes.append(GainChange(t, _gains(ch["gains"], f"{where}.gains")))
    changes.sort(key=lambda c: c.t_s)
    return tuple(changes)


def _own_expectations(data: Mapping[str, Any], src: str, profile: list[float]) -> Expectations:
    """The [expect] table, bounded by the scenario's own length and reference (not
    ``--duration``'s)."""
    own_n = len(profile)
    if "duration_s" in data:
        own_n = _ticks(_num(data, "duration_s", src, positive=True), f"{src}: duration_s")
    own_reference = [profile[min(k, len(profile) - 1)] for k in range(own_n)]
    expect = expectations(data.get("expect"), f"{src}: expect", duration_s=own_n * PERIOD_S)
    if expect.settle_within_m is not None and not _has_step(own_reference):
        raise ScenarioError(
            f"{src}: expect.settle_within_m: the reference has no setpoint step "
            f"(a jump of {STEP_MIN_M * 1e3:g} mm or more between two ticks) to settle after"
        )
    return expect


_EXPECT_KEYS = {"clean", "settle_within_m", "band", "learning"}
_BAND_KEYS = {"signal", "lo", "hi", "from_s", "to_s", "name"}
_LEARNING_KEYS = {"rms_reduction", "final_rms_m"}


def expectations(value: object, where: str, *, duration_s: float | None = None) -> Expectations:
    """``expect`` as written (absent, ``"clean"`` or a table) -> :class:`Expectations`.

    ScenarioError (one line naming the field) for anything else; a band's window must
    start before ``duration_s`` (the scenario's own length) when given.
    """
    if value is None:
        return Expectations()
    if value == "clean":
        return Expectations(clean=True, declared=True)
    if not isinstance(value, dict):
        raise ScenarioError(f'{where}: expected "clean" or a table [expect], got {value!r}')
    unknown = set(value) - _EXPECT_KEYS
    if unknown:
        known = ", ".join(sorted(_EXPECT_KEYS))
        raise ScenarioError(f"{where}: unknown field {sorted(unknown)[0]!r} (known: {known})")
    clean = value.get("clean", True)
    if not isinstance(clean, bool):
        raise ScenarioError(f"{where}.clean: expected true or false, got {clean!r}")
    settle = None
    if "settle_within_m" in value:
        settle = _num(value, "settle_within_m", where, positive=True, hi=POSITION_MAX_M)
    bands = value.get("band", [])
    if not isinstance(bands, list):
        raise ScenarioError(f"{where}.band: expected a list of tables ([[expect.band]])")
    learning = None
    if "learning" in value:
        learning = _learning_goal(value["learning"], f"{where}.learning")
    return Expectations(
        clean=clean,
        settle_within_m=settle,
        bands=tuple(_band(b, f"{where}.band[{i}]", duration_s) for i, b in enumerate(bands)),
        learning=learning,
        declared=True,
    )


def _band(table: Any, where: str, duration_s: float | None) -> Band:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: expected a table")
    unknown = set(table) - _BAND_KEYS
    if unknown:
        raise ScenarioError(f"{where}: unknown field {sorted(unknown)[0]!r}")
    for key in ("signal", "lo", "hi"):
        if key not in table:
            raise ScenarioError(f"{where}.{key}: missing")
    signal, name = table["signal"], table.get("name", "")
    if not isinstance(signal, str) or not signal:
        raise ScenarioError(f"{where}.signal: expected a DBC signal name, got {signal!r}")
    if not isinstance(name, str):
        raise ScenarioError(f"{where}.name: expected a string")
    lo, hi = _num(table, "lo", where), _num(table, "hi", where)
    if lo > hi:
        raise ScenarioError(f"{where}: lo must be <= hi, got {lo:g} > {hi:g}")
    start = _num(table, "from_s", where, lo=0.0, hi=MAX_DURATION_S) if "from_s" in table else 0.0
    end = None
    if "to_s" in table:
        end = _num(table, "to_s", where, lo=0.0, hi=MAX_DURATION_S)
        if end <= start:
            raise ScenarioError(f"{where}.to_s: must be > from_s ({start:g}), got {end:g}")
    if duration_s is not None and start >= duration_s:
        raise ScenarioError(
            f"{where}.from_s: {start:g} s is not before the run's end ({duration_s:g} s)"
        )
    return Band(signal, lo, hi, start, end, name)


def _learning_goal(table: Any, where: str) -> LearningGoal:
    if not isinstance(table, dict) or not table:
        raise ScenarioError(
            f"{where}: expected a table with {' and/or '.join(sorted(_LEARNING_KEYS))}"
        )
    unknown = set(table) - _LEARNING_KEYS
    if unknown:
        raise ScenarioError(f"{where}: unknown field {sorted(unknown)[0]!r}")
    reduction = final = None
    if "rms_reduction" in table:
        reduction = _num(table, "rms_reduction", where, lo=1.0, hi=1e6)
    if "final_rms_m" in table:
        final = _num(table, "final_rms_m", where, positive=True, hi=POSITION_MAX_M)
    return LearningGoal(reduction, final)


def _has_step(reference: list[float]) -> bool:
    return any(abs(b - a) >= STEP_MIN_M for a, b in zip(reference, reference[1:], strict=False))


def _faults(tables: Any, src: str) -> tuple[FaultSpec, ...]:
    """``[[fault]]`` tables: ``name`` and the fault's parameters (host/interfaces/faultspec.py)."""

    if not isinstance(tables, list):
        raise ScenarioError(f"{src}: fault: expected a list of tables ([[fault]])")
    out = []
    for i, table in enumerate(tables):
        where = f"{src}: fault[{i}]"
        if not isinstance(table, dict) or not isinstance(table.get("name"), str):
            raise ScenarioError(f"{where}: a table with a name (the fault)")
        values = {k: v for k, v in table.items() if k != "name"}
        try:
            out.append(from_mapping(table["name"], values, where=where))
        except FaultSpecError as exc:
            raise ScenarioError(str(exc)) from None
    return tuple(out)


def _check_commit(gains: dict[str, int], where: str) -> None:
    """A starting set must pass the firmware's own commit validation (eqs. 52, 57)."""

    rejection = validate(Params(**gains))
    if rejection is not None:
        raise ScenarioError(f"{where}: the firmware would reject this set: {rejection}")


def _check_plant(plant: dict[str, Any], src: str) -> None:
    plant_params(plant, where=f"{src}: plant")


def plant_params(plant: Mapping[str, object], *, where: str = "plant") -> PlantParams:
    """The plant's parameters from a scenario's ``[plant]`` table or ``--set`` overrides;
    :class:`ScenarioError` (one line, ``where`` first) for a name or value the plant refuses."""
    try:
        return PlantParams.from_mapping(dict(plant))
    except PlantParamError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def _gains(gains: Any, where: str) -> dict[str, int]:
    """Parameter name (table or short name) = physical value -> raw values by table name."""

    if not isinstance(gains, dict):
        raise ScenarioError(f"{where}: expected a table of parameter = value")
    out: dict[str, int] = {}
    for key in gains:
        try:
            defn = resolve(key)
        except KeyError:
            raise ScenarioError(f"{where}.{key}: unknown parameter") from None
        value = gains[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{where}.{key}: expected a number, got {value!r}")
        try:
            raw = to_raw(defn, value)
        except ValueError as exc:
            raise ScenarioError(f"{where}.{key}: {exc}") from None
        if not defn.min_raw <= raw <= defn.max_raw:
            lo = format_physical(defn, defn.min_raw)
            hi = format_physical(defn, defn.max_raw)
            raise ScenarioError(f"{where}.{key}: {value} outside [{lo}, {hi}] {defn.unit}")
        out[defn.name] = raw
    return out


def identity(scenario: Scenario) -> dict[str, object]:
    """Every field that defines the experiment, as plain data (what :func:`scenario_hash` hashes).

    Description, source path and ``expect`` are left out: they do not change
    what the nodes do.
    """
    return {
        "name": scenario.name,
        "duration_s": scenario.duration_s,
        "controller": scenario.controller,
        "reference": list(scenario.reference),
        "trial_starts": list(scenario.trial_starts),
        "payload": [list(p) for p in scenario.payload],
        "plant": scenario.plant,
        "gains": scenario.gains,
        "gain_changes": [{"t_s": c.t_s, "gains": c.gains} for c in scenario.gain_changes],
    }


def scenario_hash(scenario: Scenario) -> int:
    """CRC-32 (zlib) of :func:`identity` as canonical JSON: EXPERIMENT_INFO's ScenarioHash."""
    text = json.dumps(identity(scenario), sort_keys=True, separators=(",", ":"))
    return zlib.crc32(text.encode("utf-8"))


def freeze(scenario: Scenario, path: Path) -> Path:
    """Write the scenario as resolved (every override applied) to a JSON file, atomically.

    ``run --processes`` hands this file to each node, so that they all run
    exactly the scenario the run was given; :func:`load` reads it back.
    """

    data = {
        "frozen_scenario": 1,
        **identity(scenario),
        "description": scenario.description,
        "source": scenario.source,
        "expect": scenario.expect.to_toml_dict() if scenario.expect.declared else None,
    }
    write_json(path, data, indent=None)
    return path


def _load_frozen(path: Path, duration_s: float | None) -> Scenario:
    try:
        d = json.loads(_read_capped(path, MAX_FROZEN_BYTES))
        if d.get("frozen_scenario") != 1:
            raise KeyError("frozen_scenario")
        sc = Scenario(
            name=str(d["name"]),
            description=str(d["description"]),
            duration_s=float(d["duration_s"]),
            controller=str(d["controller"]),
            reference=tuple(float(v) for v in d["reference"]),
            trial_starts=tuple(int(v) for v in d["trial_starts"]),
            payload=tuple((float(a), float(b)) for a, b in d["payload"]),
            plant=dict(d["plant"]),
            gains={str(k): int(v) for k, v in d["gains"].items()},
            gain_changes=tuple(
                GainChange(float(c["t_s"]), {str(k): int(v) for k, v in c["gains"].items()})
                for c in d["gain_changes"]
            ),
            source=str(d["source"]),
            expect=expectations(d.get("expect"), f"{path}: expect"),
        )
    except ScenarioError:
        raise
    except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
        raise ScenarioError(f"{path}: not a scenario written by pneubench ({exc})") from None
    if duration_s is not None:
        raise ScenarioError(f"{path}: a frozen scenario's duration cannot be changed")
    return sc


def trial_samples(scenario: Scenario) -> int:
    """Samples in one trial: the spacing of ``trial_starts`` (the whole run if it has one)."""
    starts = scenario.trial_starts
    return starts[1] - starts[0] if len(starts) > 1 else scenario.n_ticks


def with_trials(scenario: Scenario, trials: int) -> Scenario:
    """The scenario's first trial (the cycle it repeats) played ``trials`` times, one trial each.

    Payload profile, plant, gains and ``expect`` are kept; gain changes after
    the new end are dropped.  ValueError if ``trials < 1``.
    """
    if trials < 1:
        raise ScenarioError(f"the number of trials must be >= 1, got {trials}")
    start = scenario.trial_starts[0]
    cycle = scenario.reference[start : start + trial_samples(scenario)]
    duration = len(cycle) * trials * PERIOD_S
    return scenario.replace(
        reference=cycle * trials,
        trial_starts=tuple(range(0, len(cycle) * trials, len(cycle))),
        duration_s=round(duration, 9),
        gain_changes=tuple(c for c in scenario.gain_changes if c.t_s < duration),
    )


def initial_params(scenario: Scenario) -> Params:
    """The firmware parameter set a scenario starts with (raw values)."""
    return Params(**scenario.gains)

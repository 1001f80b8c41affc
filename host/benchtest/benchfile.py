"""The bench file: the device under test, its bus, the plant and the clock, in TOML.

The same test files run against every bench file; this is how a firmware team goes from
its model to its C build to its hardware.  A bench file (every key optional but
``[device].firmware``; the defaults in brackets)::

    name = "c-build"                 # [the file's stem] shown in the reports
    description = "..."

    [device]
    firmware = "c"                   # model | c | process | external | qemu
    node = "my_fw.model:MyNode"      # model/c: build the node with this class instead
                                     # ("module:attr" or "file.py:attr", beside this file)
    implementation = "python"        # process: the program's firmware code, python | c
    command = ["./my-fw-sim"]        # process: a program of your own (speaks --step)
    ready_timeout_s = 30.0           # process: [30] the program says "ready" by then
    answer_timeout_s = 2.0           # external: [2] its first CONTROLLER_STATUS by then
    reply_timeout_s = 0.5            # external, lock-step: [0.5] its reply to each feedback

    [plant]
    run = "bench"                    # bench | process | none (a rig with its own plant)
    orientation = "vertical"         # any other key: the plant's parameters (a scenario's
                                     # [plant]); [paper-tracking's: vertical, 10 kg, at rest]

    [clock]
    mode = "lockstep"                # lockstep | realtime

    [bus]                            # external: the python-can configuration of the device's
    interface = "socketcan"          # bus, as can.Bus() takes it (interface, channel,
    channel = "can0"                 # bitrate, config_context = a ~/.canrc section, any
    bitrate = 500000                 # other keyword); [python-can's own configuration]

    [gains]                          # the firmware's starting set, physical units (written
    ilc_m0 = 60.0                    # to its NVM image before each test boots it); [the
                                     # parameter table's defaults]

:func:`load` refuses, in one line naming the file and the key, an unknown key (with the
nearest), a wrong type, an interface python-can does not have, a combination that cannot
run (a plant of the bench's own on a rig, lock-step on a device nothing can step) and a
starting set the firmware would refuse.  Nothing is started here.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.util
import math
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import can

from firmware_model.calibration import validate
from firmware_model.params import Params
from host.base.errors import InputError
from host.base.jsonfile import FileTooLarge, read_bounded
from host.gains.units import resolve as resolve_param
from host.gains.units import to_raw
from host.scenarios.scenario import load as load_scenario
from host.scenarios.scenario import plant_params

FIRMWARES = ("model", "c", "process", "external", "qemu")
PLANTS = ("bench", "process", "none")
CLOCKS = ("lockstep", "realtime")
SIMULATED = ("model", "c", "process", "qemu")
"""Firmwares that run on this machine: their missed deadlines are the bench's, never theirs."""
MAX_FILE_BYTES = 1 << 16
SHIPPED_PACKAGE = "host.benchtest.benches"

_TOP = ("name", "description", "device", "plant", "clock", "bus", "gains")
_DEVICE = (
    "firmware",
    "node",
    "implementation",
    "command",
    "ready_timeout_s",
    "answer_timeout_s",
    "reply_timeout_s",
)
_CLOCK = ("mode",)


class BenchFileError(InputError):
    """A bench file that cannot be used; one line naming the file and the key."""


@dataclass(frozen=True)
class DeviceSpec:
    """The device under test (``[device]``)."""

    firmware: str = "model"
    node: str | None = None
    """model/c: ``module:attr`` or ``file.py:attr`` building the node (the model's signature)."""
    implementation: str = "python"
    command: tuple[str, ...] | None = None
    ready_timeout_s: float = 30.0
    answer_timeout_s: float = 2.0
    reply_timeout_s: float = 0.5


@dataclass(frozen=True)
class BenchSpec:
    """A bench file, checked (:func:`load`)."""

    name: str
    path: Path | None
    description: str = ""
    device: DeviceSpec = field(default_factory=DeviceSpec)
    plant: str = "bench"
    plant_params: dict[str, Any] = field(default_factory=dict)
    clock: str = "lockstep"
    bus: dict[str, Any] = field(default_factory=dict)
    gains: dict[str, int] = field(default_factory=dict)
    """The starting set, raw by table name (only the parameters the file sets)."""

    @property
    def realtime(self) -> bool:
        return self.clock == "realtime"

    @property
    def simulated(self) -> bool:
        """The firmware runs on this machine (its overruns are the bench's)."""
        return self.device.firmware in SIMULATED

    @property
    def base_dir(self) -> Path:
        return self.path.parent if self.path is not None else Path.cwd()

    def node_factory(self) -> Callable[..., object] | None:
        """The node class a model/c device is built with (None: the implementation's own)."""
        if self.device.node is None:
            return None
        return load_object(self.device.node, self.base_dir, where=f"{self.label}: [device].node")

    @property
    def label(self) -> str:
        return str(self.path) if self.path is not None else self.name


def shipped() -> list[str]:
    """The bench files shipped with pneubench (names usable for ``--bench``)."""
    pkg = resources.files(SHIPPED_PACKAGE)
    return sorted(p.name[:-5] for p in pkg.iterdir() if p.name.endswith(".toml"))


def load(name_or_path: str | Path) -> BenchSpec:
    """A bench file by path, or a shipped one by name (``model``, ``c``, ``process``)."""
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        res = resources.files(SHIPPED_PACKAGE).joinpath(f"{name_or_path}.toml")
        if not res.is_file():
            raise BenchFileError(
                f"no bench file {str(name_or_path)!r} (a path, or one of {', '.join(shipped())})"
            )
        with resources.as_file(res) as real:
            return loads(real.read_bytes(), path=real)
    try:
        text = read_bounded(path, MAX_FILE_BYTES)
    except FileNotFoundError:
        raise BenchFileError(f"bench file not found: {path}") from None
    except FileTooLarge as exc:
        raise BenchFileError(f"{exc}: not a bench file") from None
    except OSError as exc:
        raise BenchFileError(f"{path}: {exc.strerror or exc}") from None
    return loads(text, path=path)


def loads(text: bytes, *, path: Path | None = None) -> BenchSpec:
    """A bench file from its bytes (BenchFileError, one line, if it is none)."""
    src = str(path) if path is not None else "<bench file>"
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise BenchFileError(f"{src}: not valid TOML: {exc}") from None
    _known(data, _TOP, src, "")
    device = _device(_table(data, "device", src), src)
    plant_t = dict(_table(data, "plant", src))
    plant = _choice(plant_t.pop("run", "bench"), PLANTS, f"{src}: [plant].run")
    params = _plant_params(plant_t, src)
    clock_t = _table(data, "clock", src)
    _known(clock_t, _CLOCK, src, "[clock]")
    clock = _choice(clock_t.get("mode", "lockstep"), CLOCKS, f"{src}: [clock].mode")
    bus = _bus(_table(data, "bus", src), device.firmware, src)
    gains = _gains(_table(data, "gains", src), device.firmware, src)
    name = _str(data.get("name", path.stem if path is not None else "bench"), f"{src}: name")
    spec = BenchSpec(
        name=name,
        path=path,
        description=_str(data.get("description", ""), f"{src}: description"),
        device=device,
        plant=plant,
        plant_params=params,
        clock=clock,
        bus=bus,
        gains=gains,
    )
    _combination(spec, src)
    spec.node_factory()  # imported now: a wrong name fails before any test runs
    return spec


# -- tables ------------------------------------------------------------------------------
def _table(data: dict[str, Any], key: str, src: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise BenchFileError(f"{src}: [{key}]: expected a table, got {value!r}")
    return value


def _known(table: dict[str, Any], keys: tuple[str, ...], src: str, where: str) -> None:
    for key in table:
        if key not in keys:
            near = difflib.get_close_matches(key, keys, n=1, cutoff=0.6)
            hint = f"; did you mean {near[0]!r}?" if near else f" (known: {', '.join(keys)})"
            at = f"{where}: " if where else ""
            raise BenchFileError(f"{src}: {at}unknown key {key!r}{hint}")


def _str(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise BenchFileError(f"{where}: expected a string, got {value!r}")
    return value


def _choice(value: Any, choices: tuple[str, ...], where: str) -> str:
    if not isinstance(value, str) or value not in choices:
        raise BenchFileError(f"{where}: one of {', '.join(choices)}, got {value!r}")
    return value


def _seconds(table: dict[str, Any], key: str, default: float, where: str) -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise BenchFileError(f"{where}.{key}: expected a number of seconds, got {value!r}")
    if not 0 < value <= 600:
        raise BenchFileError(f"{where}.{key}: must be in (0, 600] s, got {value!r}")
    return float(value)


def _device(t: dict[str, Any], src: str) -> DeviceSpec:
    where = f"{src}: [device]"
    _known(t, _DEVICE, src, "[device]")
    if "firmware" not in t:
        raise BenchFileError(f"{where}.firmware: missing (one of {', '.join(FIRMWARES)})")
    firmware = _choice(t["firmware"], FIRMWARES, f"{where}.firmware")
    node = t.get("node")
    if node is not None:
        node = _str(node, f"{where}.node")
        if firmware not in ("model", "c"):
            raise BenchFileError(f"{where}.node: only for firmware = model or c")
    impl = _choice(t.get("implementation", "python"), ("python", "c"), f"{where}.implementation")
    command = t.get("command")
    if command is not None:
        if (
            not isinstance(command, list)
            or not command
            or not all(isinstance(a, str) and a for a in command)
        ):
            raise BenchFileError(f"{where}.command: expected a list of strings, got {command!r}")
        if firmware != "process":
            raise BenchFileError(f"{where}.command: only for firmware = process")
        command = tuple(command)
    return DeviceSpec(
        firmware=firmware,
        node=node,
        implementation=impl,
        command=command,
        ready_timeout_s=_seconds(t, "ready_timeout_s", 30.0, where),
        answer_timeout_s=_seconds(t, "answer_timeout_s", 2.0, where),
        reply_timeout_s=_seconds(t, "reply_timeout_s", 0.5, where),
    )


def _plant_params(t: dict[str, Any], src: str) -> dict[str, Any]:
    params = dict(t) if t else dict(load_scenario("paper-tracking").plant)
    try:
        plant_params(params, where=f"{src}: [plant]")  # the plant's own checks, its words
    except InputError as exc:
        raise BenchFileError(str(exc)) from None
    return params


def _bus(t: dict[str, Any], firmware: str, src: str) -> dict[str, Any]:
    where = f"{src}: [bus]"
    if t and firmware != "external":
        raise BenchFileError(
            f"{where}: only for firmware = external (a model, c or process firmware gets a "
            "private bus of its own per test)"
        )
    bus = dict(t)
    if "bustype" in bus:
        raise BenchFileError(f"{where}.bustype: python-can calls it interface")
    context = bus.get("config_context")
    if context is not None and not isinstance(context, str):
        raise BenchFileError(f"{where}.config_context: expected a section name, got {context!r}")
    interface = bus.get("interface")
    if interface is None and firmware == "external":
        given = {k: v for k, v in bus.items() if k != "config_context"}
        try:
            interface = can.util.load_config(config=given, context=context).get("interface")
        except can.CanInterfaceNotImplementedError:
            interface = None
        if interface is None:
            raise BenchFileError(
                f"{where}.interface: missing, and python-can's configuration (CAN_INTERFACE, "
                f"~/.canrc{f' [{context}]' if context else ''}) names none"
            )
    if interface is not None:
        if not isinstance(interface, str):
            raise BenchFileError(f"{where}.interface: expected a name, got {interface!r}")
        known = sorted(can.interfaces.VALID_INTERFACES)
        if interface not in known:
            near = difflib.get_close_matches(interface, known, n=2, cutoff=0.6)
            hint = f"; did you mean {' or '.join(near)}?" if near else ""
            raise BenchFileError(f"{where}.interface: python-can has no {interface!r}{hint}")
    if "bitrate" in bus and (
        isinstance(bus["bitrate"], bool)
        or not isinstance(bus["bitrate"], int)
        or bus["bitrate"] <= 0
    ):
        raise BenchFileError(f"{where}.bitrate: expected bits per second, got {bus['bitrate']!r}")
    return bus


def _gains(t: dict[str, Any], firmware: str, src: str) -> dict[str, int]:
    where = f"{src}: [gains]"
    if t and firmware == "external":
        raise BenchFileError(f"{where}: an external device boots from its own NVM")
    out: dict[str, int] = {}
    for key, value in t.items():
        try:
            p = resolve_param(key)
        except InputError as exc:
            raise BenchFileError(f"{where}.{key}: {exc}") from None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BenchFileError(f"{where}.{key}: expected a number, got {value!r}")
        try:
            raw = to_raw(p, value)
        except InputError as exc:
            raise BenchFileError(f"{where}.{key}: {exc}") from None
        out[p.name] = raw
    rejection = validate(Params(**out)) if out else None
    if rejection is not None:
        raise BenchFileError(f"{where}: the firmware would refuse this set: {rejection}")
    return out


def _combination(spec: BenchSpec, src: str) -> None:
    fw = spec.device.firmware
    if spec.plant == "none" and fw != "external":
        raise BenchFileError(
            f"{src}: [plant].run = none is a rig's own plant, for firmware = external only"
        )
    if spec.plant == "process" and fw == "external" and spec.clock == "lockstep":
        raise BenchFileError(
            f"{src}: [plant].run = process with an external device needs [clock].mode = realtime"
        )
    if fw == "qemu" and spec.clock != "lockstep":
        raise BenchFileError(
            f"{src}: [clock].mode = realtime with firmware = qemu: the emulated MCU runs "
            "lock-step on its frame trigger here; for its SysTick, start it with `pneubench "
            "firmware --target qemu` and name its link in a firmware = external bench file"
        )
    if fw == "qemu" and spec.plant != "bench":
        raise BenchFileError(
            f"{src}: [plant].run = {spec.plant} with firmware = qemu: the emulated MCU in "
            "lock-step needs the bench's own plant (run = bench)"
        )
    if fw == "external" and spec.plant == "none" and spec.clock == "lockstep":
        raise BenchFileError(
            f"{src}: [clock].mode = lockstep needs a plant the bench steps; a rig's plant "
            "runs in real time"
        )


def load_object(ref: str, base_dir: Path, *, where: str) -> Callable[..., object]:
    """``module:attr`` (importable) or ``file.py:attr`` (a file beside the bench file)."""
    module_name, sep, attr = ref.rpartition(":")
    if not sep or not module_name or not attr:
        raise BenchFileError(f"{where}: expected 'module:name' or 'file.py:name', got {ref!r}")
    try:
        if module_name.endswith(".py"):
            file = (base_dir / module_name).resolve()
            if not file.is_file():
                raise BenchFileError(f"{where}: no file {file}")
            mod_name = f"pneubench_bench_{file.stem}_{abs(hash(str(file))):x}"
            module = sys.modules.get(mod_name)
            if module is None:
                spec = importlib.util.spec_from_file_location(mod_name, file)
                assert spec is not None and spec.loader is not None
                module = importlib.util.module_from_spec(spec)
                sys.modules[mod_name] = module
                spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
    except BenchFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - a team's module may raise anything on import
        raise BenchFileError(f"{where}: cannot import {module_name}: {exc}") from None
    obj = getattr(module, attr, None)
    if obj is None or not callable(obj):
        raise BenchFileError(f"{where}: {module_name} has no callable {attr!r}")
    return obj

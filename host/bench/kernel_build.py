"""Compiling the kernel's loop (:mod:`host.bench.kernel_loop`) with numba, once per process.

:func:`loop` makes numba copies of the loop and of every function it calls
(:func:`sim_bridge.compiled.jit_copies`): the plant's physics
(:func:`sim_bridge.compiled.functions`), the nodes' own module-level
functions, and the packers generated from the DBC (:mod:`host.bench.kernel_codec`);
binds the DBC's constants, the C structs' offsets and the C firmware's entry
points, and caches the loop's machine code.

The C firmware is called by symbol: ``firmware_c._fwc`` (cffi, API mode) exports
``fw_host_tick`` and the E2E receiver's functions, :func:`_c_functions`
registers their addresses with LLVM (``llvmlite.binding.add_symbol``) and the
loop calls them as ``numba.types.ExternalFunction`` by name.  A function
numba types through its cffi support (``cffi_utils.register_module``) is
called through an address baked into the machine code, which numba then
refuses to cache; by name, the cached code is linked against this process's
module on load.  Pointers cross as integers (:func:`voidptr`); every small
integer and ``bool`` parameter is passed as a 32-bit value, which both the C
compilers' conventions for narrower arguments accept.

Cache: ``pneubench/kernel-<hash>`` beside the plant's (``$NUMBA_CACHE_DIR``
or the user's cache directory), the hash over every source compiled in, the
DBC, the generated codec, the constants bound and numba's version: numba
itself checks only the loop's own file.
"""

from __future__ import annotations

import functools
import hashlib
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import dbc
from dbc import e2e
from dbc.codec import codec
from dbc.enums import NodeState
from dbc.experiment import INFO_EVERY_TICKS
from host.bench import kernel_codec, kernel_loop
from host.nodes import sender
from sim_bridge import compiled, node, plant, sensor, valve
from sim_bridge.node import COMMAND_SIGNALS

SHARED: tuple[tuple[Any, tuple[str, ...]], ...] = (
    (plant, ("period_constants", "period_start", "same_hold")),
    (valve, ("spool_target",)),
    (sensor, ("delayed", "quantised")),
    (node, ("clamp", "valve_watchdog")),
    (sender, ("rearm_step",)),
    (e2e, ("crc_in", "protect_in")),
)
"""The nodes' functions the loop calls, compiled from their own modules."""

LOOP = ("run_ticks", "_record", "_to_firmware", "_bridge_commands", "_plant_step", "_read_sensor")

C_FUNCTIONS = {
    "fw_host_tick": ("uint32", ("voidptr", "voidptr", "voidptr", "uint32", "uint32")),
    "fw_e2e_rx_begin": ("void", ("voidptr", "uint32")),
    "fw_e2e_rx_frame": ("uint8", ("voidptr", "voidptr", "uint32", "voidptr")),
    "fw_e2e_rx_end": ("void", ("voidptr",)),
    "fw_e2e_rx_lost": ("void", ("voidptr",)),
}
"""The C firmware's entry points the loop calls: (return, parameters) as numba types."""


KernelConstant = int | float | tuple[float, ...]
"""A number the loop is compiled with: an identifier, a length, a limit or a pair of them."""


def constants(mod: ModuleType) -> dict[str, KernelConstant]:
    """The DBC's and the C structs' numbers the loop is compiled with (``mod``: ``_fwc``)."""
    ids = {
        "SETPOINT_ID": dbc.SETPOINT_ID,
        "EXPERIMENT_ID": dbc.EXPERIMENT_ID,
        "EXPERIMENT_INFO_ID": dbc.EXPERIMENT_INFO_ID,
        "EXCITATION_ID": dbc.EXCITATION_ID,
        "PLANT_FEEDBACK_ID": dbc.PLANT_FEEDBACK_ID,
        "VALVE_COMMAND_ID": dbc.VALVE_COMMAND_ID,
        "CONTROLLER_STATUS_ID": dbc.CONTROLLER_STATUS_ID,
    }
    short = {
        "SP": dbc.SETPOINT_ID,
        "EXP": dbc.EXPERIMENT_ID,
        "INFO": dbc.EXPERIMENT_INFO_ID,
        "EXC": dbc.EXCITATION_ID,
        "FB": dbc.PLANT_FEEDBACK_ID,
        "ST": dbc.CONTROLLER_STATUS_ID,
    }
    out: dict[str, KernelConstant] = dict(ids)
    for prefix, frame_id in short.items():
        out[f"{prefix}_LEN"] = dbc.frame_length(frame_id)
        out[f"{prefix}_CRC"] = e2e.crc_start(dbc.e2e_data_id(frame_id))
    out["VC_LEN"] = dbc.frame_length(dbc.VALVE_COMMAND_ID)
    fb = codec(dbc.PLANT_FEEDBACK_ID)
    out["VOLTS_LO"], out["VOLTS_HI"] = codec(dbc.VALVE_COMMAND_ID).range_bounds(COMMAND_SIGNALS[0])
    out["POS_LIMITS"] = tuple(float(v) for v in fb.limits("RodPosition"))
    out["PA_LIMITS"] = tuple(float(v) for v in fb.limits("PressureA"))
    out["PB_LIMITS"] = tuple(float(v) for v in fb.limits("PressureB"))
    out["STATE_SAFE"] = int(NodeState.SAFE)
    out["INFO_EVERY"] = INFO_EVERY_TICKS
    out["PERIOD"] = plant.PERIOD_S
    ffi, lib = mod.ffi, mod.lib
    out["REC"] = int(lib.FW_HOST_FRAME_BYTES)
    out["RX_ACCEPTED"] = ffi.offsetof("fw_e2e_rx_t", "accepted")
    out["RX_N_ACCEPTED"] = ffi.offsetof("fw_e2e_rx_t", "n_accepted")
    out["HOST_TX"] = ffi.offsetof("fw_host_driver_t", "tx")
    return out


def _sources() -> list[Path]:
    mods = [*compiled.PHYSICS, compiled, kernel_loop, sys.modules[__name__]]
    mods += [m for m, _ in SHARED] + [kernel_codec, sys.modules["dbc.codec"]]
    return [Path(m.__file__ or "") for m in mods] + [dbc.DBC_PATH]


def cache_dir(bound: Mapping[str, object]) -> Path:
    """``pneubench/kernel-<hash>`` beside the plant's cache (module docstring)."""
    import numba  # deferred: numba is optional

    digest = hashlib.sha256(numba.__version__.encode())
    for path in _sources():
        digest.update(path.read_bytes())
    digest.update(kernel_codec.source().encode())
    digest.update(repr(sorted(bound.items())).encode())
    return compiled.cache_dir().parent / f"kernel-{digest.hexdigest()[:16]}"


def cached(method: str) -> bool:
    """Whether the loop's machine code for ``method`` is in this process's cache (a load, not
    a compile, at the first call); False where the C firmware or numba is missing."""
    from firmware_c import binding  # deferred: the compiled extension

    if not binding.available():
        return False
    try:
        where = cache_dir(constants(binding.require()))
    except ImportError:
        return False
    return any(where.glob(f"**/kernel_loop.run_ticks_{method}-*.nbi"))


def _c_functions(mod: Any) -> dict[str, Any]:
    """The C entry points as numba external functions, their symbols registered with LLVM."""
    import llvmlite.binding as llvm  # deferred: numba's, optional
    from numba import types

    out: dict[str, Any] = {}
    for name, (ret, params) in C_FUNCTIONS.items():
        address = int(mod.ffi.cast("uintptr_t", mod.ffi.addressof(mod.lib, name)))
        llvm.add_symbol(name, address)
        sig = getattr(types, ret)(*(getattr(types, p) for p in params))
        out[name] = types.ExternalFunction(name, sig)
    return out


def _voidptr() -> Any:
    """An intrinsic: an address (an integer) as a ``void *`` for a C call."""
    from llvmlite import ir  # deferred: numba's, optional
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def voidptr(typingctx: object, address: types.Type) -> tuple[object, Callable[..., object]]:
        def codegen(
            context: object, builder: ir.IRBuilder, signature: object, args: Sequence[ir.Value]
        ) -> ir.Value:
            return builder.inttoptr(args[0], ir.IntType(8).as_pointer())

        return types.voidptr(address), codegen

    return voidptr


@functools.cache
def loop(method: str) -> Callable[..., tuple[int, int]]:
    """:func:`host.bench.kernel_loop.run_ticks` compiled for the plant's pair ``method``.

    Compiles at its first call, or loads the cache.  Raises
    :class:`~sim_bridge.compiled.CompileUnavailable` where numba cannot run,
    ValueError where the C firmware is not built.
    """
    from firmware_c import binding  # deferred: the compiled extension

    mod = binding.require()
    physics = compiled.functions(method)  # CompileUnavailable where numba cannot run
    bound = constants(mod)
    where = cache_dir(bound)
    shared = compiled.jit_copies(
        (*SHARED, (kernel_codec, tuple(kernel_codec.CODEC))), method, where, entries=(),
        cached=(),
    )  # fmt: skip
    externals = {**_c_functions(mod), "voidptr": _voidptr()}
    jitted = compiled.jit_copies(
        ((kernel_loop, LOOP),),
        method,
        where,
        entries=("run_ticks",),
        cached=("run_ticks",),
        bound={**bound, **physics, **shared, **externals},
    )
    entry: Callable[..., tuple[int, int]] = jitted["run_ticks"]
    return entry

"""Calibration parameter table: the single source of every tunable value.

Each row names one parameter as it lives in the firmware's calibration
memory: byte offset from :data:`CAL_BASE_ADDR`, C type, physical scaling,
unit, raw limits, raw default and a description.  Everything else is
derived from this table: the :class:`Params` struct the controllers read,
the byte image behind the XCP slave, commit validation of ranges and the
A2L file written by ``pneubench a2l``.

Scaling: ``physical = raw * scale_num / scale_den``.  Gains are Q16.16
(``scale_den = 65536``), voltages are integer millivolts, counts are plain
integers.  The image is little-endian, as on a Cortex-M.

Pure: standard library only, integers only.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING

from firmware_model.fixedpoint import div_round

CAL_BASE_ADDR = 0x2000_1000
"""Address of the first calibration byte, as an MCU linker script would place it."""

Q16_ONE = 1 << 16

_CTYPES: dict[str, tuple[str, int, int]] = {
    # name: (struct code, C min, C max)
    "uint8": ("B", 0, 0xFF),
    "int16": ("h", -0x8000, 0x7FFF),
    "uint16": ("H", 0, 0xFFFF),
    "int32": ("i", -0x8000_0000, 0x7FFF_FFFF),
    "uint32": ("I", 0, 0xFFFF_FFFF),
}


@dataclass(frozen=True, slots=True)
class ParamDef:
    """One calibration parameter."""

    name: str
    offset: int
    ctype: str
    scale_num: int
    scale_den: int
    unit: str
    min_raw: int
    max_raw: int
    default_raw: int
    description: str

    @property
    def size(self) -> int:
        return struct.calcsize("<" + _CTYPES[self.ctype][0])

    @property
    def address(self) -> int:
        return CAL_BASE_ADDR + self.offset

    @property
    def fmt(self) -> str:
        return "<" + _CTYPES[self.ctype][0]


def _q16(x_num: int, x_den: int = 1) -> int:
    """Raw Q16.16 of the rational x_num/x_den, rounded half away from zero."""
    return div_round(x_num * Q16_ONE, x_den)


def _layout(rows: list[tuple[str, str, int, int, str, int, int, int, str]]) -> tuple[ParamDef, ...]:
    """Assign offsets in table order with natural alignment, as a C struct would."""
    out: list[ParamDef] = []
    offset = 0
    for name, ctype, num, den, unit, lo, hi, default, desc in rows:
        size = struct.calcsize("<" + _CTYPES[ctype][0])
        offset = (offset + size - 1) // size * size
        out.append(ParamDef(name, offset, ctype, num, den, unit, lo, hi, default, desc))
        offset += size
    return tuple(out)


# name, ctype, scale_num, scale_den, unit, min_raw, max_raw, default_raw, description
_ROWS: list[tuple[str, str, int, int, str, int, int, int, str]] = [
    (
        "ilc_m0_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        0,
        _q16(20000),
        _q16(60),
        "ILC eq. 58 gain on the current error e[n]",
    ),
    (
        "ilc_m1_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        _q16(-20000),
        _q16(20000),
        _q16(60),
        "ILC eq. 58 gain on the previous error e[n-1]",
    ),
    (
        "ilc_alpha_q16",
        "int32",
        1,
        Q16_ONE,
        "1",
        0,
        Q16_ONE - 1,
        _q16(1, 4),
        "ILC eq. 50 forgetting factor alpha: u <- (1 - alpha) u + ...",
    ),
    (
        "pid_kp_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        0,
        _q16(10000),
        _q16(100),
        "PID eq. 60 proportional gain",
    ),
    (
        "pid_ki_q16",
        "int32",
        1,
        Q16_ONE,
        "V/(m*s)",
        0,
        _q16(10000),
        _q16(10),
        "PID eq. 60 integral gain",
    ),
    (
        "pid_kd_q16",
        "int32",
        1,
        Q16_ONE,
        "V*s/m",
        0,
        _q16(1000),
        _q16(1),
        "PID eq. 60 derivative gain Kd of Kd*s/(Tf*s + 1) (8s/(s+8): Kd = 1, Tf = 1/8)",
    ),
    (
        "pid_tf_q16",
        "int32",
        1,
        Q16_ONE,
        "s",
        _q16(1, 100),
        _q16(10),
        _q16(1, 8),
        "PID eq. 60 derivative filter time constant Tf",
    ),
    (
        "pid_i_limit_mv",
        "int32",
        1,
        1000,
        "V",
        0,
        12000,
        12000,
        "PID integrator limit (anti-windup clamp)",
    ),
    ("u_max_mv", "int32", 1, 1000, "V", 0, 12000, 12000, "Valve command saturation, symmetric"),
    (
        "fb_timeout_periods",
        "uint8",
        1,
        1,
        "periods",
        1,
        50,
        3,
        "Periods without a valid PLANT_FEEDBACK before the node enters SAFE",
    ),
    (
        "reenable_frames",
        "uint8",
        1,
        1,
        "periods",
        1,
        200,
        10,
        "Consecutive periods with valid feedback (and none refused) before SAFE may be left",
    ),
    (
        "max_step_um",
        "int32",
        1,
        1_000_000,
        "m",
        100,
        200_000,
        10_000,
        "Largest plausible rod position change between two feedback frames",
    ),
    (
        "sp_timeout_periods",
        "uint8",
        1,
        1,
        "periods",
        1,
        200,
        10,
        "Periods without a valid SETPOINT before a running node enters SAFE",
    ),
    (
        "lilc_lp_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        _q16(-2000),
        _q16(2000),
        _q16(600),
        "Learning ILC P-type learning gain Lp on e_k[i+lead]",
    ),
    (
        "lilc_ld_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        _q16(-2000),
        _q16(2000),
        0,
        "Learning ILC D-type learning gain Ld on e_k[i+lead] - e_k[i+lead-1]",
    ),
    (
        "lilc_q_q16",
        "int32",
        1,
        Q16_ONE,
        "1",
        0,
        _q16(99, 100),
        _q16(1, 2),
        "Learning ILC zero-phase Q-filter: pole q of v[i] = q v[i-1] + (1 - q) w[i], run "
        "forward then backward over the trial",
    ),
    (
        "lilc_forget_q16",
        "int32",
        1,
        Q16_ONE,
        "1",
        0,
        Q16_ONE - 1,
        0,
        "Learning ILC forgetting factor (eq. 50 alpha): uff <- (1 - f) uff + ...",
    ),
    (
        "lilc_ff_limit_mv",
        "int32",
        1,
        1000,
        "V",
        0,
        12000,
        12000,
        "Learning ILC feedforward saturation, symmetric",
    ),
    (
        "lilc_trial_len",
        "uint16",
        1,
        1,
        "samples",
        2,
        1000,
        400,
        "Learning ILC trial length N (buffer capacity 1000 samples)",
    ),
    (
        "lilc_lead",
        "uint8",
        1,
        1,
        "samples",
        1,
        10,
        6,
        "Learning ILC lead l: uff[i] learns from e_k[i+l]",
    ),
    (
        "lilc_fb_select",
        "uint8",
        1,
        1,
        "enum",
        0,
        1,
        0,
        "Learning ILC stabilising feedback: 0 ILC of eq. 58, 1 PID of eq. 60",
    ),
    (
        "it2_k1_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        _q16(-60),
        _q16(60),
        _q16(58123, 10000),
        "IT2 T-S fuzzy eq. 61, rule 1 gain K1 on the error x[n]",
    ),
    (
        "it2_k2_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        _q16(-60),
        _q16(60),
        _q16(-58122, 10000),
        "IT2 T-S fuzzy eq. 61, rule 2 gain K2 on the error x[n]",
    ),
    (
        "it2_g1_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        _q16(-60),
        _q16(60),
        _q16(91279, 10000),
        "IT2 T-S fuzzy eq. 61, rule 1 memory gain G1 on the previous error x[n-1]",
    ),
    (
        "it2_g2_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        _q16(-60),
        _q16(60),
        _q16(-91278, 10000),
        "IT2 T-S fuzzy eq. 61, rule 2 memory gain G2 on the previous error x[n-1]",
    ),
    (
        "tso_k1_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        _q16(-60),
        _q16(60),
        _q16(537, 100),
        "T-S fuzzy observer-based controller, rule 1 gain on the estimated error",
    ),
    (
        "tso_k2_q16",
        "int32",
        1,
        Q16_ONE,
        "V/m",
        _q16(-60),
        _q16(60),
        _q16(-537, 100),
        "T-S fuzzy observer-based controller, rule 2 gain on the estimated error",
    ),
    (
        "tso_a_q16",
        "int32",
        1,
        Q16_ONE,
        "1",
        0,
        Q16_ONE,
        _q16(99, 100),
        "T-S observer model pole a: e[n+1] = a e[n] - b u[n] (eq. 54: 0.99 at T = 10 ms)",
    ),
    (
        "tso_b_q16",
        "int32",
        1,
        Q16_ONE * 1_000_000,
        "m/V",
        0,
        _q16(5000),
        _q16(995, 10),
        "T-S observer model input gain b, Q16 um/V (eq. 54: P1 = 9.95e-5 m/V)",
    ),
    (
        "tso_l_q16",
        "int32",
        1,
        Q16_ONE,
        "1",
        0,
        Q16_ONE,
        _q16(1, 2),
        "T-S observer correction gain l: e_hat = e_pred + l (e - e_pred); 1 = no observer",
    ),
    (
        "exc_limit_mv",
        "int32",
        1,
        1000,
        "V",
        0,
        12000,
        6000,
        "Largest |EXCITATION voltage| accepted; larger frames are rejected (range)",
    ),
    (
        "exc_timeout_periods",
        "uint8",
        1,
        1,
        "periods",
        1,
        50,
        3,
        "Periods without a valid EXCITATION before the excitation drops to 0 V",
    ),
    (
        "lilc_sat_pct",
        "uint8",
        1,
        1,
        "%",
        0,
        100,
        25,
        "Learning ILC: a trial whose valve command saturated on more than this share of "
        "its samples does not update the stored feedforward",
    ),
]

PARAMS: tuple[ParamDef, ...] = _layout(_ROWS)
PARAM_BY_NAME: dict[str, ParamDef] = {p.name: p for p in PARAMS}
CAL_SIZE: int = max(p.offset + p.size for p in PARAMS)
PADDING_OFFSETS: frozenset[int] = frozenset(range(CAL_SIZE)) - {
    o for p in PARAMS for o in range(p.offset, p.offset + p.size)
}
"""Byte offsets of the struct's alignment padding: no parameter lives there, and the
calibration image keeps them zero (XCP may not write them)."""


class Params:
    """The parameter struct the controllers read: one int attribute per table row."""

    __slots__ = tuple(p.name for p in PARAMS)

    def __init__(self, **raw: int) -> None:
        for p in PARAMS:
            setattr(self, p.name, int(raw.get(p.name, p.default_raw)))
        unknown = set(raw) - set(PARAM_BY_NAME)
        if unknown:
            raise KeyError(f"unknown parameter(s): {', '.join(sorted(unknown))}")

    def as_dict(self) -> dict[str, int]:
        return {p.name: getattr(self, p.name) for p in PARAMS}

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Params) and self.as_dict() == other.as_dict()

    if TYPE_CHECKING:  # the attributes are the table's rows, each a raw int

        def __getattr__(self, name: str) -> int: ...

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={v}" for k, v in self.as_dict().items())
        return f"Params({body})"


def default_params() -> Params:
    return Params()


def range_error(values: Params) -> str | None:
    """Name of the first parameter outside its [min_raw, max_raw], or None."""
    for p in PARAMS:
        v = getattr(values, p.name)
        if not p.min_raw <= v <= p.max_raw:
            return p.name
    return None


def pack_image(values: Params) -> bytearray:
    """Byte image of ``values`` as laid out in calibration memory (padding zero)."""
    img = bytearray(CAL_SIZE)
    for p in PARAMS:
        lo, hi = _CTYPES[p.ctype][1:]
        v = getattr(values, p.name)
        if not lo <= v <= hi:
            raise OverflowError(f"{p.name}={v} does not fit {p.ctype}")
        struct.pack_into(p.fmt, img, p.offset, v)
    return img


def unpack_image(img: bytes | bytearray | memoryview) -> Params:
    """Decode a calibration image; no range check (see :func:`range_error`)."""
    if len(img) < CAL_SIZE:
        raise ValueError(f"calibration image is {len(img)} bytes, needs {CAL_SIZE}")
    raw = {p.name: struct.unpack_from(p.fmt, img, p.offset)[0] for p in PARAMS}
    return Params(**raw)

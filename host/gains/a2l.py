"""A2L (ASAM MCD-2 MC, ASAP2 1.71) description of the firmware's calibration and measurable memory.

Everything comes from the parameter table (:mod:`firmware_model.params`),
the measurement table (:mod:`firmware_model.measurements`) and the slave's
constants (:mod:`firmware_model.xcp_slave`, :mod:`firmware_model.daq`):

* one CHARACTERISTIC (VALUE) per table row at its address, with a
  RAT_FUNC COMPU_METHOD per distinct scaling (``raw = phys * den / num``,
  exact integer coefficients: Q16.16 gains, millivolts, micrometres,
  counts) and physical limits from the raw min/max;
* one RECORD_LAYOUT per C type used;
* one MEASUREMENT per measurement table row (the node's variables and the
  commit status block's fields) at its address, with its scaling to physical
  units and its type's physical limits (any variable can be measured at any
  event; the host's rule puts the timing task's figures on its 1 s event);
* MOD_PAR with three MEMORY_SEGMENTs (calibration, status, measurement); the
  calibration one carries an XCP SEGMENT with two PAGEs (0 active, not
  writable by XCP; 1 working, not used by the ECU) and the CRC-32
  checksum;
* IF_DATA XCP with the protocol layer (MAX_CTO / MAX_DTO, byte order,
  optional commands), the DAQ block (dynamic, MAX_DAQ, the identification
  field, the ODT entry size, the prescaler, the fixed 16-bit timestamp in
  10 ms units, one EVENT per event channel), so that a CANape-style tool can
  set the lists up itself, and XCP_ON_CAN with the DBC's identifiers.

The A2ML block declares exactly the IF_DATA subset written here, with
the keyword structure of the XCP standard's A2ML, so generic parsers can
check the IF_DATA contents.
"""

from __future__ import annotations

from fractions import Fraction

from dbc import XCP_MASTER_ID, XCP_SLAVE_ID
from firmware_model import daq
from firmware_model.calibration import STATUS_SIZE
from firmware_model.measurements import MEAS_BASE_ADDR, MEAS_SIZE, MEASUREMENTS, MeasDef
from firmware_model.params import CAL_BASE_ADDR, CAL_SIZE, PARAMS, ParamDef
from firmware_model.xcp_slave import MAX_CHECKSUM_BLOCK, MAX_CTO, MAX_DTO, STATUS_ADDR, Cmd

PROJECT = "pneubench"
MODULE = "FIRMWARE"
BAUDRATE = 500_000

_A2L_TYPES = {
    "uint8": "UBYTE",
    "int8": "SBYTE",
    "uint16": "UWORD",
    "int16": "SWORD",
    "uint32": "ULONG",
    "int32": "SLONG",
}

_OPTIONAL_CMDS = (
    Cmd.GET_COMM_MODE_INFO,
    Cmd.SET_REQUEST,
    Cmd.GET_SEED,
    Cmd.UNLOCK,
    Cmd.SHORT_UPLOAD,
    Cmd.BUILD_CHECKSUM,
    Cmd.SET_CAL_PAGE,
    Cmd.GET_CAL_PAGE,
    Cmd.GET_PAG_PROCESSOR_INFO,
    Cmd.COPY_CAL_PAGE,
    Cmd.GET_DAQ_LIST_MODE,
    Cmd.GET_DAQ_CLOCK,
    Cmd.GET_DAQ_PROCESSOR_INFO,
    Cmd.GET_DAQ_RESOLUTION_INFO,
    Cmd.GET_DAQ_EVENT_INFO,
    Cmd.FREE_DAQ,
    Cmd.ALLOC_DAQ,
    Cmd.ALLOC_ODT,
    Cmd.ALLOC_ODT_ENTRY,
)

_TYPE_LIMITS = {
    "uint8": (0, 0xFF),
    "int16": (-0x8000, 0x7FFF),
    "uint16": (0, 0xFFFF),
    "int32": (-0x8000_0000, 0x7FFF_FFFF),
    "uint32": (0, 0xFFFF_FFFF),
}

_A2ML = """\
    /begin A2ML
      struct Protocol_Layer {
        uint; uint; uint; uint; uint; uint; uint; uint;
        uchar;
        uint;
        enum { "BYTE_ORDER_MSB_LAST" = 0, "BYTE_ORDER_MSB_FIRST" = 1 };
        enum {
          "ADDRESS_GRANULARITY_BYTE" = 1,
          "ADDRESS_GRANULARITY_WORD" = 2,
          "ADDRESS_GRANULARITY_DWORD" = 4
        };
        taggedstruct {
          ("OPTIONAL_CMD" enum {
            "GET_COMM_MODE_INFO" = 251, "SET_REQUEST" = 249, "GET_SEED" = 248,
            "UNLOCK" = 247, "SHORT_UPLOAD" = 244, "BUILD_CHECKSUM" = 243,
            "SET_CAL_PAGE" = 235, "GET_CAL_PAGE" = 234, "GET_PAG_PROCESSOR_INFO" = 233,
            "COPY_CAL_PAGE" = 228, "GET_DAQ_LIST_MODE" = 223, "GET_DAQ_CLOCK" = 220,
            "GET_DAQ_PROCESSOR_INFO" = 218, "GET_DAQ_RESOLUTION_INFO" = 217,
            "GET_DAQ_EVENT_INFO" = 215, "FREE_DAQ" = 214, "ALLOC_DAQ" = 213,
            "ALLOC_ODT" = 212, "ALLOC_ODT_ENTRY" = 211
          })*;
        };
      };
      struct Event {
        char[101];
        char[9];
        uint;
        enum { "DAQ" = 1, "STIM" = 2, "DAQ_STIM" = 3 };
        uchar;
        uchar;
        uchar;
        uchar;
      };
      struct Daq {
        enum { "STATIC" = 0, "DYNAMIC" = 1 };
        uint;
        uint;
        uchar;
        enum {
          "OPTIMISATION_TYPE_DEFAULT" = 0, "OPTIMISATION_TYPE_ODT_TYPE_16" = 1,
          "OPTIMISATION_TYPE_ODT_TYPE_32" = 2, "OPTIMISATION_TYPE_ODT_TYPE_64" = 3,
          "OPTIMISATION_TYPE_ODT_TYPE_ALIGNMENT" = 4, "OPTIMISATION_TYPE_MAX_ENTRY_SIZE" = 5
        };
        enum {
          "ADDRESS_EXTENSION_FREE" = 0, "ADDRESS_EXTENSION_ODT" = 1, "ADDRESS_EXTENSION_DAQ" = 3
        };
        enum {
          "IDENTIFICATION_FIELD_TYPE_ABSOLUTE" = 0,
          "IDENTIFICATION_FIELD_TYPE_RELATIVE_BYTE" = 1,
          "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD" = 2,
          "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD_ALIGNED" = 3
        };
        enum {
          "GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE" = 1, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_WORD" = 2,
          "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DWORD" = 4, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DLONG" = 8
        };
        uchar;
        enum {
          "NO_OVERLOAD_INDICATION" = 0, "OVERLOAD_INDICATION_PID" = 1,
          "OVERLOAD_INDICATION_EVENT" = 2
        };
        taggedstruct {
          "PRESCALER_SUPPORTED";
          block "TIMESTAMP_SUPPORTED" struct {
            uint;
            enum { "NO_TIME_STAMP" = 0, "SIZE_BYTE" = 1, "SIZE_WORD" = 2, "SIZE_DWORD" = 4 };
            enum {
              "UNIT_1NS" = 0, "UNIT_10NS" = 1, "UNIT_100NS" = 2, "UNIT_1US" = 3,
              "UNIT_10US" = 4, "UNIT_100US" = 5, "UNIT_1MS" = 6, "UNIT_10MS" = 7,
              "UNIT_100MS" = 8, "UNIT_1S" = 9
            };
            taggedstruct { "TIMESTAMP_FIXED"; };
          };
          (block "EVENT" struct Event)*;
        };
      };

      struct Checksum {
        enum { "XCP_CRC_32" = 9 };
        taggedstruct { "MAX_BLOCK_SIZE" ulong; };
      };
      struct Page {
        uchar;
        enum {
          "ECU_ACCESS_NOT_ALLOWED" = 0, "ECU_ACCESS_WITHOUT_XCP_ONLY" = 1,
          "ECU_ACCESS_WITH_XCP_ONLY" = 2, "ECU_ACCESS_DONT_CARE" = 3
        };
        enum {
          "XCP_READ_ACCESS_NOT_ALLOWED" = 0, "XCP_READ_ACCESS_WITHOUT_ECU_ONLY" = 1,
          "XCP_READ_ACCESS_WITH_ECU_ONLY" = 2, "XCP_READ_ACCESS_DONT_CARE" = 3
        };
        enum {
          "XCP_WRITE_ACCESS_NOT_ALLOWED" = 0, "XCP_WRITE_ACCESS_WITHOUT_ECU_ONLY" = 1,
          "XCP_WRITE_ACCESS_WITH_ECU_ONLY" = 2, "XCP_WRITE_ACCESS_DONT_CARE" = 3
        };
        taggedstruct { "INIT_SEGMENT" uchar; };
      };
      struct Segment {
        uchar; uchar; uchar; uchar; uchar;
        taggedstruct {
          block "CHECKSUM" struct Checksum;
          (block "PAGE" struct Page)*;
        };
      };
      struct Pag {
        uchar;
        taggedstruct { "FREEZE_SUPPORTED"; };
      };
      struct CAN_Parameters {
        uint;
        taggedstruct {
          "CAN_ID_BROADCAST" ulong;
          "CAN_ID_MASTER" ulong;
          "CAN_ID_SLAVE" ulong;
          "BAUDRATE" ulong;
          "MAX_DLC_REQUIRED";
        };
      };
      taggedstruct Common_Parameters {
        block "PROTOCOL_LAYER" struct Protocol_Layer;
        block "SEGMENT" struct Segment;
        block "DAQ" struct Daq;
        block "PAG" struct Pag;
      };
      block "IF_DATA" taggedunion if_data {
        "XCP" struct {
          taggedstruct Common_Parameters;
          taggedstruct {
            block "XCP_ON_CAN" struct {
              struct CAN_Parameters;
              taggedstruct Common_Parameters;
            };
          };
        };
      };
    /end A2ML
"""


def _string(text: str) -> str:
    """An A2L string literal (double quotes doubled, ASCII only)."""
    return '"' + text.encode("ascii", "replace").decode("ascii").replace('"', '""') + '"'


def _compu_name(p: ParamDef | MeasDef) -> str:
    f = Fraction(p.scale_num, p.scale_den)
    unit = "".join(c if c.isalnum() else "_" for c in p.unit)
    return f"CM_{f.numerator}_{f.denominator}_{unit}"


def _phys(p: ParamDef | MeasDef, raw: int) -> str:
    x = Fraction(raw * p.scale_num, p.scale_den)
    return str(x.numerator) if x.denominator == 1 else repr(float(x))


def _format(p: ParamDef | MeasDef) -> str:
    den = Fraction(p.scale_num, p.scale_den).denominator
    return '"%12.6"' if den > 1 else '"%8.0"'


def _daq_block() -> list[str]:
    """IF_DATA XCP's DAQ block: the slave's DAQ processor and its event channels."""
    unit = {daq.TIMESTAMP_UNIT_10MS: "UNIT_10MS"}[daq.TIMESTAMP_UNIT_10MS]
    out = [
        "      /begin DAQ",
        f"        DYNAMIC {daq.MAX_DAQ} {len(daq.EVENTS)} 0 OPTIMISATION_TYPE_DEFAULT",
        "        ADDRESS_EXTENSION_DAQ IDENTIFICATION_FIELD_TYPE_ABSOLUTE",
        f"        GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE {daq.MAX_ODT_ENTRY_SIZE}",
        "        NO_OVERLOAD_INDICATION",
        "        PRESCALER_SUPPORTED",
        f"        /begin TIMESTAMP_SUPPORTED {daq.TIMESTAMP_TICKS} SIZE_WORD {unit}"
        " TIMESTAMP_FIXED /end TIMESTAMP_SUPPORTED",
    ]
    for ev in daq.EVENTS:
        out.append(
            f"        /begin EVENT {_string(ev.name)} {_string(ev.short_name)} {ev.number} DAQ"
            f" {daq.EVENT_MAX_LISTS} {ev.cycle} {ev.unit} {ev.priority} /end EVENT"
        )
    out.append("      /end DAQ")
    return out


def _measurement(m: MeasDef) -> list[str]:
    """One MEASUREMENT: type, scaling, the type's physical limits, address, unit."""
    t = _A2L_TYPES[m.ctype]
    lo, hi = _TYPE_LIMITS[m.ctype]
    compu = "CM_IDENTICAL" if m.scale_num == m.scale_den else _compu_name(m)
    return [
        f"    /begin MEASUREMENT {m.name} {_string(m.description)}",
        f"      {t} {compu} 0 0 {_phys(m, lo)} {_phys(m, hi)}",
        f"      ECU_ADDRESS 0x{m.address:08X}",
        f"      PHYS_UNIT {_string(m.unit)}",
        "    /end MEASUREMENT",
    ]


def render() -> str:
    """The A2L text for the current parameter table."""
    lines = [
        *_header(),
        *_mod_par(),
        *_mod_common(),
        *_xcp_if_data(),
        *_compu_methods(),
        *_record_layouts(),
        *_characteristics(),
    ]
    for m in MEASUREMENTS:
        lines.extend(_measurement(m))
    lines += ["  /end MODULE", "/end PROJECT"]
    return "\n".join(lines) + "\n"


def _header() -> list[str]:
    """ASAP2 version, the project, its header, the module's start and its A2ML."""
    lines: list[str] = []
    w = lines.append
    w("ASAP2_VERSION 1 71")
    title = _string("Virtual CAN bench for a pneumatic position controller")
    w(f"/begin PROJECT {PROJECT} {title}")
    w(f"  /begin HEADER {_string('Generated by pneubench a2l from firmware_model.params')}")
    w('    VERSION "1"')
    w(f"    PROJECT_NO {PROJECT.upper()}")
    w("  /end HEADER")
    w(f"  /begin MODULE {MODULE} {_string('Fixed-point position controller firmware model')}")
    lines.extend(_A2ML.rstrip("\n").split("\n"))
    return lines


def _mod_par() -> list[str]:
    """The memory segments: the two calibration pages, the status block, the measured RAM."""
    lines: list[str] = []
    w = lines.append
    w(f"    /begin MOD_PAR {_string('Calibration memory of the firmware model')}")
    w(f"      VERSION {_string('pneubench calibration table')}")
    w(f"      /begin MEMORY_SEGMENT CAL_PAGES {_string('Calibration parameters, two pages')}")
    w(f"        DATA FLASH INTERN 0x{CAL_BASE_ADDR:08X} 0x{CAL_SIZE:X} -1 -1 -1 -1 -1")
    w("        /begin IF_DATA XCP")
    w("          /begin SEGMENT 0 2 0 0 0")
    w(
        f"            /begin CHECKSUM XCP_CRC_32 MAX_BLOCK_SIZE 0x{MAX_CHECKSUM_BLOCK:X}"
        " /end CHECKSUM"
    )
    w(
        "            /begin PAGE 0 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE"
        " XCP_WRITE_ACCESS_NOT_ALLOWED /end PAGE"
    )
    w(
        "            /begin PAGE 1 ECU_ACCESS_NOT_ALLOWED XCP_READ_ACCESS_DONT_CARE"
        " XCP_WRITE_ACCESS_DONT_CARE /end PAGE"
    )
    w("          /end SEGMENT")
    w("        /end IF_DATA")
    w("      /end MEMORY_SEGMENT")
    w(f"      /begin MEMORY_SEGMENT STATUS {_string('Read-only commit status block')}")
    w(f"        DATA RAM INTERN 0x{STATUS_ADDR:08X} 0x{STATUS_SIZE:X} -1 -1 -1 -1 -1")
    w("      /end MEMORY_SEGMENT")
    desc = _string("The node's variables, sampled at the end of the control task (read-only)")
    w(f"      /begin MEMORY_SEGMENT MEAS_RAM {desc}")
    w(f"        VARIABLES RAM INTERN 0x{MEAS_BASE_ADDR:08X} 0x{MEAS_SIZE:X} -1 -1 -1 -1 -1")
    w("      /end MEMORY_SEGMENT")
    w("    /end MOD_PAR")
    return lines


def _mod_common() -> list[str]:
    """Byte order and alignment (Cortex-M style)."""
    lines: list[str] = []
    w = lines.append
    w(f"    /begin MOD_COMMON {_string('Cortex-M style: little-endian, natural alignment')}")
    w("      BYTE_ORDER MSB_LAST")
    w("      ALIGNMENT_BYTE 1")
    w("      ALIGNMENT_WORD 2")
    w("      ALIGNMENT_LONG 4")
    w("    /end MOD_COMMON")
    return lines


def _xcp_if_data() -> list[str]:
    """The XCP protocol layer, its DAQ, its page switching and its CAN transport."""
    lines: list[str] = []
    w = lines.append
    w("    /begin IF_DATA XCP")
    w("      /begin PROTOCOL_LAYER")
    w(f"        0x0100 100 100 100 100 100 100 100 {MAX_CTO} {MAX_DTO}")
    w("        BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE")
    for cmd in _OPTIONAL_CMDS:
        w(f"        OPTIONAL_CMD {cmd.name}")
    w("      /end PROTOCOL_LAYER")
    lines.extend(_daq_block())
    w("      /begin PAG 1 /end PAG")
    w("      /begin XCP_ON_CAN 0x0100")
    w(f"        CAN_ID_MASTER 0x{XCP_MASTER_ID:X}")
    w(f"        CAN_ID_SLAVE 0x{XCP_SLAVE_ID:X}")
    w(f"        BAUDRATE {BAUDRATE}")
    w("      /end XCP_ON_CAN")
    w("    /end IF_DATA")
    return lines


def _compu_methods() -> list[str]:
    """One rational conversion per scale in use, and the identity."""
    lines: list[str] = []
    w = lines.append
    seen: set[str] = set()
    scaled: tuple[ParamDef | MeasDef, ...] = (*PARAMS, *MEASUREMENTS)
    for p in scaled:
        if isinstance(p, MeasDef) and p.scale_num == p.scale_den:
            continue  # counts, states, flags: CM_IDENTICAL
        name = _compu_name(p)
        if name in seen:
            continue
        seen.add(name)
        f = Fraction(p.scale_num, p.scale_den)
        rule = _string(f"raw = phys * {f.denominator} / {f.numerator}")
        w(f"    /begin COMPU_METHOD {name} {rule}")
        w(f"      RAT_FUNC {_format(p)} {_string(p.unit)}")
        w(f"      COEFFS 0 {f.denominator} 0 0 0 {f.numerator}")
        w("    /end COMPU_METHOD")
    w(f"    /begin COMPU_METHOD CM_IDENTICAL {_string('raw = phys')}")
    w('      IDENTICAL "%8.0" ""')
    w("    /end COMPU_METHOD")
    return lines


def _record_layouts() -> list[str]:
    """A record layout per C type of a parameter, and for the 8- and 16-bit types always."""
    lines: list[str] = []
    w = lines.append
    for ctype in sorted({p.ctype for p in PARAMS} | {"uint8", "uint16"}):
        t = _A2L_TYPES[ctype]
        w(f"    /begin RECORD_LAYOUT RL_{t}")
        w(f"      FNC_VALUES 1 {t} COLUMN_DIR DIRECT")
        w("    /end RECORD_LAYOUT")
    return lines


def _characteristics() -> list[str]:
    """One CHARACTERISTIC per calibration parameter."""
    lines: list[str] = []
    w = lines.append
    for p in PARAMS:
        t = _A2L_TYPES[p.ctype]
        w(f"    /begin CHARACTERISTIC {p.name} {_string(p.description)}")
        w(
            f"      VALUE 0x{p.address:08X} RL_{t} 0 {_compu_name(p)}"
            f" {_phys(p, p.min_raw)} {_phys(p, p.max_raw)}"
        )
        w(f"      PHYS_UNIT {_string(p.unit)}")
        w("    /end CHARACTERISTIC")
    return lines

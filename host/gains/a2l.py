"""A2L (ASAM MCD-2 MC, ASAP2 1.71) description of the firmware's calibration memory.

Everything comes from the parameter table (:mod:`firmware_model.params`)
and the slave's constants (:mod:`firmware_model.xcp_slave`):

* one CHARACTERISTIC (VALUE) per table row at its address, with a
  RAT_FUNC COMPU_METHOD per distinct scaling (``raw = phys * den / num``,
  exact integer coefficients: Q16.16 gains, millivolts, micrometres,
  counts) and physical limits from the raw min/max;
* one RECORD_LAYOUT per C type used;
* MEASUREMENTs for the read-only commit status block;
* MOD_PAR with two MEMORY_SEGMENTs (calibration, status); the
  calibration one carries an XCP SEGMENT with two PAGEs (0 active, not
  writable by XCP; 1 working, not used by the ECU) and the CRC-32
  checksum;
* IF_DATA XCP with the protocol layer (MAX_CTO / MAX_DTO, byte order,
  optional commands) and XCP_ON_CAN with the DBC's identifiers.

The A2ML block declares exactly the IF_DATA subset written here, with
the keyword structure of the XCP standard's A2ML, so generic parsers can
check the IF_DATA contents.
"""

from __future__ import annotations

from fractions import Fraction

from dbc import XCP_MASTER_ID, XCP_SLAVE_ID
from firmware_model.calibration import STATUS_SIZE, CommitState, Rule, StoreState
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
)

# (name, offset, A2L type, description, max value)
_STATUS_FIELDS = (
    (
        "xcp_commit_state",
        0,
        "UBYTE",
        "Last commit: 0 idle, 1 pending, 2 applied, 3 rejected",
        max(CommitState),
    ),
    (
        "xcp_commit_rule",
        1,
        "UBYTE",
        "Rule a rejected commit broke: 1 range, 2 rho, 3 sigma, 4 saturation",
        max(Rule),
    ),
    ("xcp_commit_param", 2, "UBYTE", "Table row index of the rejected parameter (255: none)", 255),
    ("xcp_fault_flags", 3, "UBYTE", "Calibration fault bits: bit2 NVM, bit3 commit rejected", 255),
    ("xcp_commits_applied", 4, "UWORD", "Commits applied at a tick boundary (wraps)", 0xFFFF),
    ("xcp_commit_requests", 6, "UWORD", "Commit requests received (wraps)", 0xFFFF),
    (
        "xcp_store_state",
        8,
        "UBYTE",
        "Last NVM store: 0 none, 1 storing, 2 stored, 3 no NVM, 4 failed",
        max(StoreState),
    ),
    ("xcp_stores_done", 9, "UBYTE", "NVM images written (wraps)", 0xFF),
)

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
            "COPY_CAL_PAGE" = 228
          })*;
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


def _compu_name(p: ParamDef) -> str:
    f = Fraction(p.scale_num, p.scale_den)
    unit = "".join(c if c.isalnum() else "_" for c in p.unit)
    return f"CM_{f.numerator}_{f.denominator}_{unit}"


def _phys(p: ParamDef, raw: int) -> str:
    x = Fraction(raw * p.scale_num, p.scale_den)
    return str(x.numerator) if x.denominator == 1 else repr(float(x))


def _format(p: ParamDef) -> str:
    den = Fraction(p.scale_num, p.scale_den).denominator
    return '"%12.6"' if den > 1 else '"%8.0"'


def render() -> str:
    """The A2L text for the current parameter table."""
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
    w("    /end MOD_PAR")

    w(f"    /begin MOD_COMMON {_string('Cortex-M style: little-endian, natural alignment')}")
    w("      BYTE_ORDER MSB_LAST")
    w("      ALIGNMENT_BYTE 1")
    w("      ALIGNMENT_WORD 2")
    w("      ALIGNMENT_LONG 4")
    w("    /end MOD_COMMON")

    w("    /begin IF_DATA XCP")
    w("      /begin PROTOCOL_LAYER")
    w(f"        0x0100 100 100 100 100 100 100 100 {MAX_CTO} {MAX_DTO}")
    w("        BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE")
    for cmd in _OPTIONAL_CMDS:
        w(f"        OPTIONAL_CMD {cmd.name}")
    w("      /end PROTOCOL_LAYER")
    w("      /begin PAG 1 /end PAG")
    w("      /begin XCP_ON_CAN 0x0100")
    w(f"        CAN_ID_MASTER 0x{XCP_MASTER_ID:X}")
    w(f"        CAN_ID_SLAVE 0x{XCP_SLAVE_ID:X}")
    w(f"        BAUDRATE {BAUDRATE}")
    w("      /end XCP_ON_CAN")
    w("    /end IF_DATA")

    seen: set[str] = set()
    for p in PARAMS:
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

    for ctype in sorted({p.ctype for p in PARAMS} | {"uint8", "uint16"}):
        t = _A2L_TYPES[ctype]
        w(f"    /begin RECORD_LAYOUT RL_{t}")
        w(f"      FNC_VALUES 1 {t} COLUMN_DIR DIRECT")
        w("    /end RECORD_LAYOUT")

    for p in PARAMS:
        t = _A2L_TYPES[p.ctype]
        w(f"    /begin CHARACTERISTIC {p.name} {_string(p.description)}")
        w(
            f"      VALUE 0x{p.address:08X} RL_{t} 0 {_compu_name(p)}"
            f" {_phys(p, p.min_raw)} {_phys(p, p.max_raw)}"
        )
        w(f"      PHYS_UNIT {_string(p.unit)}")
        w("    /end CHARACTERISTIC")

    for name, offset, t, desc, hi in _STATUS_FIELDS:
        w(f"    /begin MEASUREMENT {name} {_string(desc)}")
        w(f"      {t} CM_IDENTICAL 0 0 0 {int(hi)}")
        w(f"      ECU_ADDRESS 0x{STATUS_ADDR + offset:08X}")
        w("    /end MEASUREMENT")

    w("  /end MODULE")
    w("/end PROJECT")
    return "\n".join(lines) + "\n"

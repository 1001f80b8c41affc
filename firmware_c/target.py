"""The firmware on a processor: its Cortex-M4 image, and the footprint of that image by module.

:func:`build` cross-compiles the firmware (``src/``, ``generated/``), its runtime
(``mcu/main.c``) and the MPS2 AN386 board (``mcu/mps2_an386/``: start-up, linker
script, the slcan line on UART0, SysTick, semihosting for the NVM page) with
Debian's ``arm-none-eabi-gcc`` for the Cortex-M4 (Thumb-2, no FPU: the firmware has
no floating point), at ``-Os`` with one section per function and the linker
dropping what nothing calls.  No C library is linked: the board's ``libc.c`` has
the five string functions the firmware and gcc's struct copies call, and libgcc
gives the 64-bit division.  (newlib's headers are used for ``string.h``; the
Debian package ``libnewlib-arm-none-eabi`` ships them.)

The build writes into its directory the ELF image, the linker's map file and
``image.json`` (the compiler, the flags, the image's SHA-256 and the addresses
the bench reads from the emulated MCU's memory after a run: the tick probe, the
slcan counters, the stack's bounds).  :func:`image` keeps one build per content
of the sources under the user's cache, so ``pneubench firmware --target qemu``
builds once.

:func:`footprint` reads the map file: every input section the linker kept,
by the object it came from, as code, constants, initialised data and zeroed
data, against the image's regions (the linker script's 256 KiB flash and 64 KiB
RAM, a typical Cortex-M4 part's), and checks the sums against
``arm-none-eabi-size`` of the image.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import firmware_c

TARGETS = ("cortex-m4",)
"""``pneubench firmware-c build --target`` choices."""
DEBIAN_PACKAGES = ("gcc-arm-none-eabi", "binutils-arm-none-eabi", "libnewlib-arm-none-eabi")
CC = "arm-none-eabi-gcc"
TOOLS = (CC, "arm-none-eabi-size", "arm-none-eabi-nm")
BOARD = "mps2-an386"
BOARD_DIR = firmware_c.C_DIR / "mcu" / "mps2_an386"
LINKER_SCRIPT = BOARD_DIR / "mps2_an386.ld"
RUNTIME_SOURCES = [
    firmware_c.C_DIR / "mcu" / "main.c",
    firmware_c.C_DIR / "mcu" / "fw_slcan.c",
    BOARD_DIR / "startup.c",
    BOARD_DIR / "board.c",
    BOARD_DIR / "semihost.c",
]
LIBC_SOURCE = BOARD_DIR / "libc.c"
INCLUDE_DIRS = [
    firmware_c.C_DIR / "include",
    firmware_c.C_DIR / "generated",
    firmware_c.C_DIR / "mcu",
    BOARD_DIR,
]
ARCH_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft"]
OPT_FLAGS = ["-Os", "-g", "-ffunction-sections", "-fdata-sections", "-fstack-usage"]
DEFINES = ["-DFW_BOARD_CRITICAL"]
LINK_FLAGS = ["-nostdlib", "-Wl,--gc-sections"]
CLOCK_HZ = 25_000_000
"""The MPS2 AN386's SYSCLK: the Cortex-M4's clock on the board, and its timers'."""
FLASH_BYTES = 256 * 1024
RAM_BYTES = 64 * 1024
"""The linker script's regions (a typical Cortex-M4 part; the board has 4 MiB of each)."""
ELF_NAME = "firmware.elf"
MAP_NAME = "firmware.map"
MANIFEST_NAME = "image.json"
SYMBOLS = (
    "fw_tick_probe",
    "fw_board_slcan",
    "fw_board_tx_overflows",
    "_stack_bottom",
    "_stack_top",
    "_ebss",
    "_sdata",
)
"""The addresses the bench reads after a run (host/nodes/qemu.py)."""
FIRMWARE_MODULES = frozenset(p.stem for p in firmware_c.FIRMWARE_SOURCES)


class ToolchainMissing(OSError):
    """No ARM cross-compiler here: the message names the Debian packages that bring it."""


class TargetBuildError(OSError):
    """The cross-compiler, the linker or ``size`` refused; the message has its first error."""


def missing_tools() -> list[str]:
    """The cross tools not on the PATH (empty: the build can run)."""
    return [t for t in TOOLS if shutil.which(t) is None]


def require_toolchain() -> None:
    """ToolchainMissing (one line, the packages to install) unless every cross tool is here."""
    missing = missing_tools()
    if missing:
        raise ToolchainMissing(
            f"no ARM cross toolchain ({', '.join(missing)} not found): install Debian's "
            f"{' '.join(DEBIAN_PACKAGES)} (apt-get install {' '.join(DEBIAN_PACKAGES)})"
        )


def _run(argv: list[str]) -> str:
    try:
        r = subprocess.run(argv, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise TargetBuildError(f"{argv[0]}: {exc}") from None
    if r.returncode != 0:
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        first = next((ln for ln in lines if "error" in ln), lines[0] if lines else "")
        raise TargetBuildError(f"{Path(argv[0]).name} failed: {first}")
    return r.stdout


def compiler_version() -> str:
    """``arm-none-eabi-gcc 12.2.1`` (its ``-dumpversion``)."""
    require_toolchain()
    return f"{CC} {_run([CC, '-dumpversion']).strip()}"


def cflags() -> list[str]:
    """Every compile flag of the image (the strict warnings included)."""
    includes = [f"-I{d}" for d in INCLUDE_DIRS]
    return [*ARCH_FLAGS, *firmware_c.STRICT_CFLAGS, *OPT_FLAGS, *DEFINES, *includes]


def sources() -> list[Path]:
    """Every C source of the image, the firmware's first."""
    return [*firmware_c.FIRMWARE_SOURCES, *RUNTIME_SOURCES, LIBC_SOURCE]


def content_hash() -> str:
    """SHA-256 (16 hex digits) of everything the image is made from: sources, headers, the
    linker script, the flags and the compiler's version."""
    h = hashlib.sha256()
    files = sorted({*sources(), LINKER_SCRIPT, *(p for d in INCLUDE_DIRS for p in d.glob("*.h"))})
    for path in files:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    h.update(" ".join([*cflags(), *LINK_FLAGS, compiler_version()]).encode())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class Image:
    """A built image: its files and what the bench needs to know of it."""

    directory: Path
    symbols: dict[str, int]
    """Address of each of :data:`SYMBOLS`."""
    sha256: str
    compiler: str

    @property
    def elf(self) -> Path:
        return self.directory / ELF_NAME

    @property
    def map_file(self) -> Path:
        return self.directory / MAP_NAME

    @property
    def stack_bytes(self) -> int:
        return self.symbols["_stack_top"] - self.symbols["_stack_bottom"]

    @classmethod
    def load(cls, directory: Path) -> Image:
        """The image a build left in ``directory`` (OSError if there is none)."""
        data = json.loads((directory / MANIFEST_NAME).read_text())
        return cls(directory, dict(data["symbols"]), data["sha256"], data["compiler"])


def build(out_dir: Path) -> Image:
    """Compile and link the image into ``out_dir``; ToolchainMissing or TargetBuildError."""
    require_toolchain()
    out_dir.mkdir(parents=True, exist_ok=True)
    flags = cflags()
    objects = []
    for src in sources():
        obj = out_dir / f"{src.stem}.o"
        extra = ["-fno-tree-loop-distribute-patterns"] if src == LIBC_SOURCE else []
        _run([CC, *flags, *extra, "-c", str(src), "-o", str(obj)])
        objects.append(obj)
    elf = out_dir / ELF_NAME
    _run(
        [
            CC,
            *ARCH_FLAGS,
            *LINK_FLAGS,
            "-T",
            str(LINKER_SCRIPT),
            f"-Wl,-Map={out_dir / MAP_NAME}",
            *map(str, objects),
            "-lgcc",
            "-o",
            str(elf),
        ]
    )
    symbols = _symbols(elf)
    image = Image(
        out_dir, symbols, hashlib.sha256(elf.read_bytes()).hexdigest(), compiler_version()
    )
    manifest = {
        "board": BOARD,
        "compiler": image.compiler,
        "cflags": flags,
        "ldflags": [*LINK_FLAGS, "-T", LINKER_SCRIPT.name, "-lgcc"],
        "sha256": image.sha256,
        "symbols": symbols,
    }
    (out_dir / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n")
    return image


def _symbols(elf: Path) -> dict[str, int]:
    out = _run(["arm-none-eabi-nm", str(elf)])
    table = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2] in SYMBOLS:
            table[parts[2]] = int(parts[0], 16)
    missing = [s for s in SYMBOLS if s not in table]
    if missing:
        raise TargetBuildError(f"the image has no symbol {', '.join(missing)}")
    return table


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME")
    return (Path(base) if base else Path.home() / ".cache") / "pneubench"


def image() -> Image:
    """The image of the current sources, built once into the cache
    (``~/.cache/pneubench/cortex-m4-HASH/``) and taken from there after."""
    where = cache_root() / f"cortex-m4-{content_hash()}"
    try:
        return Image.load(where)
    except (OSError, ValueError, KeyError):
        pass
    where.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{where.name}.", dir=where.parent))
    try:
        build(tmp)
        try:
            os.replace(tmp, where)  # another process may have built it first: keep that one
        except OSError:
            pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return Image.load(where)


# ---- footprint from the map file -------------------------------------------------------

KINDS = ("code", "const", "data", "bss")


@dataclass
class ModuleSize:
    """Bytes one object put into the image, by kind."""

    code: int = 0
    const: int = 0
    data: int = 0
    """Initialised data: in RAM, and its initial values in flash too."""
    bss: int = 0

    @property
    def flash(self) -> int:
        return self.code + self.const + self.data

    @property
    def ram(self) -> int:
        return self.data + self.bss


@dataclass
class ImageFootprint:
    """The linked image's flash and RAM, by module, from its map file."""

    modules: dict[str, ModuleSize] = field(default_factory=dict)
    flash_padding: int = 0
    """Alignment fill the linker put between the code's and constants' sections."""
    ram_padding: int = 0
    """Alignment fill among the data, the zeroed data and before the stack."""
    stack_bytes: int = 0
    size_totals: dict[str, int] = field(default_factory=dict)
    """``arm-none-eabi-size`` of the image: text, data, bss (its bss includes the stack)."""

    def group(self, names: frozenset[str] | set[str]) -> ModuleSize:
        total = ModuleSize()
        for name, m in self.modules.items():
            if name in names:
                for kind in KINDS:
                    setattr(total, kind, getattr(total, kind) + getattr(m, kind))
        return total

    @property
    def total(self) -> ModuleSize:
        return self.group(set(self.modules))

    @property
    def flash(self) -> int:
        """Code, constants and the initial values of the data: ``size``'s text + data."""
        return self.size_totals["text"] + self.size_totals["data"]

    @property
    def ram(self) -> int:
        """Data, zeroed data and the stack: ``size``'s data + bss."""
        return self.size_totals["data"] + self.size_totals["bss"]

    def check(self) -> None:
        """TargetBuildError unless the map's sections add up to ``size``'s totals."""
        t = self.total
        mine = {
            "text": t.code + t.const + self.flash_padding,
            "data": t.data,
            "bss": t.bss + self.ram_padding + self.stack_bytes,
        }
        if mine != self.size_totals:
            raise TargetBuildError(
                f"the map file's sections add up to {mine}, arm-none-eabi-size says "
                f"{self.size_totals}"
            )

    def as_dict(self) -> dict[str, object]:
        modules = {n: {**vars(m), "flash": m.flash, "ram": m.ram} for n, m in self.modules.items()}
        return {
            "modules": modules,
            "flash_padding": self.flash_padding,
            "ram_padding": self.ram_padding,
            "stack_bytes": self.stack_bytes,
            "size": self.size_totals,
            "flash_bytes": self.flash,
            "ram_bytes": self.ram,
            "flash_region_bytes": FLASH_BYTES,
            "ram_region_bytes": RAM_BYTES,
        }


_OUTPUT = re.compile(r"^(\.[\w.]+)\s+0x[0-9a-f]+\s+0x([0-9a-f]+)")
_INPUT = re.compile(r"^ (\*fill\*|[.\w]\S*)?\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)(?:\s+(\S+))?\s*$")
_KEPT = {".text": "code", ".ARM.exidx": "code", ".data": "data", ".bss": "bss"}


def _module(path: str) -> str:
    """``libgcc`` for an archive member (``libgcc.a(_udivmoddi4.o)``), else the object's stem."""
    if "(" in path and path.endswith(")"):
        return Path(path.split("(", 1)[0]).stem
    return Path(path).stem


def _kind(output: str, section: str) -> str:
    kind = _KEPT[output]
    if kind == "code" and (section.startswith(".rodata") or section == ".vectors"):
        return "const"
    return kind


def footprint(img: Image) -> ImageFootprint:
    """Flash and RAM of ``img`` by module (its map file), checked against
    ``arm-none-eabi-size``'s totals (TargetBuildError if they differ)."""
    fp = ImageFootprint(stack_bytes=img.stack_bytes)
    body = img.map_file.read_text().split("Linker script and memory map", 1)[-1]
    output: str | None = None
    pending: str | None = None
    for line in body.splitlines():
        m = _OUTPUT.match(line)
        if m or (line[:1] not in ("", " ")):
            output = m.group(1) if m else None
            if output == ".stack" and m is not None:  # its alignment fill, then the stack
                fp.ram_padding += int(m.group(2), 16) - fp.stack_bytes
            pending = None
            continue
        if output not in _KEPT:
            continue
        if re.fullmatch(r"\s\.[\w.]+\s*", line):  # a long section name: its figures follow
            pending = line.strip()
            continue
        mi = _INPUT.match(line)
        if mi is None:
            continue
        name, size, path = mi.group(1) or pending, int(mi.group(3), 16), mi.group(4)
        pending = None
        if size == 0 or name is None:
            continue
        if name == "*fill*":
            if _KEPT[output] == "code":
                fp.flash_padding += size
            else:
                fp.ram_padding += size
            continue
        if path is None:
            continue
        mod = fp.modules.setdefault(_module(path), ModuleSize())
        kind = _kind(output, name)
        setattr(mod, kind, getattr(mod, kind) + size)
    fp.size_totals = _size(img.elf)
    fp.check()
    return fp


def _size(elf: Path) -> dict[str, int]:
    out = _run(["arm-none-eabi-size", str(elf)]).splitlines()
    text, data, bss = (int(v) for v in out[1].split()[:3])
    return {"text": text, "data": data, "bss": bss}

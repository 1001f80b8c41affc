"""Files a crash or a kill never leaves half-written; readers a hostile file cannot hang.

Every file the tool writes whole (metrics.json, a node's stats, a saved gains
set, a frozen scenario, an NVM image, a benchmark's figures) goes through
:func:`write_bytes`: a temporary file beside the target, flushed to disk,
then an atomic rename, so a reader sees the old content or the new, never
half of one.  The file gets the mode a plain ``open(path, "w")`` would give it
(0666 less the user's umask: results are meant to be shared), not the temporary
file's 0600.  :func:`write_json` and :func:`write_text` are the two common cases.
:func:`read_json` returns None for a file that is missing, unreadable or not a
JSON object, which is how a reader treats the stats of a node that never started.

:func:`read_bounded` is how a user's input file is read (a scenario, a saved
gains set, an NVM image): only a regular file (a FIFO or a device would
block the read forever), and never more than the caller's limit.
"""

from __future__ import annotations

import json
import os
import stat
import tempfile
from pathlib import Path

from host.base.errors import InputError, StorageError


def write_bytes(path: Path, data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` atomically; ``fsync`` also flushes it to the disk first.

    The temporary name is unique (writers in several processes may race; the
    last rename wins, whole).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise StorageError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise StorageError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise


def _umask() -> int:
    """The process's umask, read without changing it (Linux: /proc; elsewhere set and reset)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)  # not thread-safe, but only where /proc is missing
    os.umask(mask)
    return mask


def write_text(path: Path, text: str, *, fsync: bool = False) -> None:
    """Write UTF-8 text atomically (see :func:`write_bytes`)."""
    write_bytes(path, text.encode("utf-8"), fsync=fsync)


def write_json(path: Path, data: object, *, indent: int | None = 2) -> None:
    """Write ``data`` as JSON atomically (see :func:`write_bytes`).

    JSON has no NaN or infinity: a value that is one is refused (StorageError naming the
    file), never written as the ``NaN`` token other readers reject.
    """
    try:
        text = json.dumps(data, indent=indent, allow_nan=False)
    except ValueError as exc:
        raise StorageError(f"cannot write {path}: {exc} (a NaN or an infinity)") from None
    write_text(path, text + "\n")


def read_json(path: Path) -> dict[str, object] | None:
    """The JSON object in ``path``, or None if there is none to read."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


class FileTooLarge(InputError):
    """A file larger than its reader's limit; nothing beyond the limit was read."""


def read_bounded(path: Path, limit: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    Raises FileNotFoundError for a missing file, OSError (one line naming the
    file) for anything that is not a regular file or cannot be read, and
    :class:`FileTooLarge` for a file longer than ``limit``.  The file is
    opened non-blocking and checked before the read, so a FIFO never hangs.
    """
    path = Path(path)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise InputError(f"{path}: not a regular file")
        chunks = []
        left = limit + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > limit:
        raise FileTooLarge(f"{path}: larger than {limit} bytes")
    return data

"""One writer per output folder: a command that writes into ``--out`` holds the folder's lock.

Two runs into one folder at once (an ILC and a PID run, both ``--out runs/x``) would each
write a trace and a metrics.json, and what is left could be one run's metrics beside the
other's trace.  So every command that writes a run's files takes an exclusive ``flock``
on the folder itself before it writes anything, and holds it until it has finished; a
second one fails at once, in one line naming the holder where the system says
(:class:`OutputBusy`), having written nothing but the (empty) folder.  The kernel drops
the lock when its holder exits or is killed, so a crashed run never leaves the folder
locked, and the folder holds no lock file.  A process may claim a folder it already
holds (a command, then the run it makes inside): the claim is counted and the lock goes
when the outermost claim ends.  A folder the claim made and that is still empty when it
ends (bad input refused before anything was written) is removed again, with the parents
the claim made: a refusal changes nothing.
"""

from __future__ import annotations

import fcntl
import functools
import inspect
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import ParamSpec, TypeVar

from host.base.errors import StorageError

P = ParamSpec("P")
R = TypeVar("R")

_held: dict[Path, int] = {}
"""Folders this process holds (resolved), and how many claims are open on each."""

PROC_LOCKS = Path("/proc/locks")


class OutputBusy(StorageError):
    """Another pneubench command is writing into this output folder."""


@contextmanager
def claim(out_dir: Path) -> Iterator[Path]:
    """Hold ``out_dir`` (made if missing) for this process; :class:`OutputBusy` if taken.

    Raises
    ------
    OutputBusy
        Another process holds the folder: one line, with its pid and command if known.
    StorageError
        The folder cannot be made or opened.
    """
    out = Path(out_dir)
    made = _missing(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        key = out.resolve()
    except OSError as exc:
        raise StorageError(f"cannot write into {out}: {exc.strerror or exc}") from None
    if key in _held:  # this process holds it already: the claim nests
        _held[key] += 1
        try:
            yield out
        finally:
            _held[key] -= 1
        return
    try:
        fd = os.open(key, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as exc:
        raise StorageError(f"cannot write into {out}: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder(os.fstat(fd))
        os.close(fd)
        raise OutputBusy(
            f"{out} is in use: {holder} is writing into it; wait for it to finish or "
            "choose another --out"
        ) from None
    except BaseException:
        os.close(fd)
        raise
    _held[key] = 1
    try:
        yield out
    finally:
        del _held[key]
        _remove_if_empty(out, made)
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _missing(path: Path) -> list[Path]:
    """``path`` and its ancestors that do not exist yet, deepest first."""
    out = []
    while not path.exists() and path != path.parent:
        out.append(path)
        path = path.parent
    return out


def _remove_if_empty(out: Path, made: list[Path]) -> None:
    """The folders the claim made, deepest first, as long as each is empty."""
    for path in made:
        try:
            path.rmdir()  # only an empty directory goes
        except OSError:
            return


def _holder(st: os.stat_result) -> str:
    """``pid N`` of the flock on this inode, from /proc/locks where the system has it; else
    ``another pneubench command``."""
    inode = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        lines = PROC_LOCKS.read_text().splitlines()
    except OSError:
        lines = []
    for line in lines:
        fields = line.split()
        if "FLOCK" in fields and inode in fields:
            return f"pid {fields[fields.index(inode) - 1]}"
    return "another pneubench command"


def writes_into(where: str) -> Callable[[Callable[P, R]], Callable[P, R]]:
    """Run the decorated function holding the folder its argument ``where`` names: a
    parameter's name, or a dotted path into it (``"opts.out_dir"``)."""
    name, *attrs = where.split(".")

    def wrap(fn: Callable[P, R]) -> Callable[P, R]:
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def holding_fn(*args: P.args, **kwargs: P.kwargs) -> R:
            out = signature.bind(*args, **kwargs).arguments[name]
            for attr in attrs:
                out = getattr(out, attr)
            with claim(Path(out)):
                return fn(*args, **kwargs)

        return holding_fn

    return wrap

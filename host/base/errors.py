"""The error root of the pneubench tool: what a user did or met, told in one line.

Every error a user can cause or meet (a bad option, a malformed scenario, gains
file or trace, a bus that cannot be opened, a firmware that refuses or never
answers, a full disk) is a :class:`PneubenchError`; the command line catches
that root and nothing else, prints ``error: <message>`` and exits with status 2.
Anything else that escapes is a bug and shows its traceback.

Each kind also inherits the built-in exception its callers would expect
(python-control's manner), so ``except ValueError`` around a parser keeps
working.  Errors raised below host/ (the plant's parameter checks, the codec's
range checks, the C toolchain) are turned into one of these where host/ calls
them with a user's input.
"""

from __future__ import annotations


class PneubenchError(Exception):
    """Root of every error the CLI reports as one line (exit status 2)."""


class UsageError(PneubenchError, ValueError):
    """Options that do not go together, or a value an option cannot take."""


class InputError(PneubenchError, ValueError):
    """A file or value given by the user is malformed (a scenario, gains file, trace, fault)."""


class BusError(PneubenchError, OSError):
    """A CAN bus could not be opened or used (wrong interface, refused connection, bus-off)."""


class DeviceError(PneubenchError, OSError):
    """The device on the bus did not answer as it must (no answer by a deadline, busy, refused)."""


class BenchError(PneubenchError, RuntimeError):
    """The bench could not do what was asked (a node did not start, a plant diverged)."""


class StorageError(PneubenchError, OSError):
    """A result could not be written or read whole (disk full, permissions, a locked folder)."""


class UnavailableError(PneubenchError, RuntimeError):
    """A part that is optional here is missing (the C build, numba, a toolchain, a VM)."""

"""The bottom of host/, imported by every room and importing none of them.

- :mod:`host.base.errors`: the error root, :class:`~host.base.errors.PneubenchError`, and
  its subclasses by kind; the CLI catches it, anything else is a bug;
- :mod:`host.base.jsonfile`: JSON files read with a bound and written atomically (a crash
  never leaves one half-written);
- :mod:`host.base.argtypes`: every number on the command line, bounded and finite;
- :mod:`host.base.options`: option groups built from settings dataclasses;
- :mod:`host.base.outdir`: the output folders a command writes into.
"""

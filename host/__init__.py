"""pneubench host: the PC side of the bench.

Runs the bench, pushes gains to the firmware, logs CAN traces in the
standard formats, and analyses, plots and reports.  The command line entry
point is :func:`host.commands.cli.main` (the ``pneubench`` command).
"""

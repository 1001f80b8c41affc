"""``python -m host``: the pneubench command line (:func:`host.commands.cli.main`)."""

import sys

from host.commands.cli import main

sys.exit(main())

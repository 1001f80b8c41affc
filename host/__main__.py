"""``python -m host``: the pneubench command line (:func:`host.cli.main`)."""

import sys

from host.cli import main

sys.exit(main())

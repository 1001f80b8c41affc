"""One module per ``pneubench`` subcommand.

Each module exposes ``add_subparser(subparsers)``, which registers its
subcommand and sets ``func`` on the parsed namespace to a private
``_do_<cmd>(args) -> int`` (the cantools CLI layout).  :data:`COMMANDS`
lists the modules in the order ``pneubench --help`` shows them.
"""

COMMANDS: tuple[str, ...] = (
    "run",
    "report",
    "plant",
    "firmware",
    "host",
    "log",
    "bus-server",
    "gains",
    "a2l",
)

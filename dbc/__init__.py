"""The pneubench CAN database.

``pneubench.dbc`` is the only place frame layout, scaling, ranges and cycle
times are written down.  :func:`load` returns it as a cantools database,
loaded in strict mode (overlapping or out-of-frame signals are errors).
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # cantools is imported lazily: firmware code never needs it
    import cantools.database

DBC_PATH: Path = Path(str(resources.files(__package__).joinpath("pneubench.dbc")))

PLANT_FEEDBACK_ID = 0x100
VALVE_COMMAND_ID = 0x110
SETPOINT_ID = 0x120
CONTROLLER_STATUS_ID = 0x130
CONTROLLER_TIMING_ID = 0x131
XCP_MASTER_ID = 0x7F0
XCP_SLAVE_ID = 0x7F1


@lru_cache(maxsize=1)
def load() -> cantools.database.can.Database:
    """Return the database, parsed once per process (strict mode)."""
    import cantools

    db = cantools.database.load_file(str(DBC_PATH), database_format="dbc", strict=True)
    return db  # type: ignore[return-value]

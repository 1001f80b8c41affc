"""The host's side of calibration and measurement: names and units, the XCP client, saved sets.

- :mod:`host.gains.units`: table names and short names, physical <-> raw
  values (``ilc_m0=60`` -> ``{"ilc_m0_q16": 3932160}``);
- :mod:`host.gains.rules`: a rejected commit explained with its figures;
- :mod:`host.gains.client`: the pyxcp session with a firmware (read, stage a
  commit, confirm it, push, store);
- :mod:`host.gains.files`: the JSON format of ``gains save`` / ``gains load``;
- :mod:`host.gains.daq`: the DAQ master (pyxcp's DaqList and DAQ processor) measuring
  the firmware's internal variables, and their names;
- :mod:`host.gains.a2l`: the A2L of the calibration and measurable memory.

The parameter table itself is the firmware's (:mod:`firmware_model.params`).
"""

from host.gains.client import (
    CommitStatus,
    GainsClient,
    GainsRejected,
    PushResult,
    StagedCommit,
    StoreError,
    VerifyError,
    XcpCommError,
    _pyxcp_config,
    push,
    read_active,
)
from host.gains.files import load, save, to_json
from host.gains.rules import explain
from host.gains.units import format_physical, merged, parse_assignments, physical, resolve, to_raw

__all__ = [
    "CommitStatus",
    "GainsClient",
    "GainsRejected",
    "PushResult",
    "StagedCommit",
    "StoreError",
    "VerifyError",
    "XcpCommError",
    "_pyxcp_config",
    "explain",
    "format_physical",
    "load",
    "merged",
    "parse_assignments",
    "physical",
    "push",
    "read_active",
    "resolve",
    "save",
    "to_json",
    "to_raw",
]

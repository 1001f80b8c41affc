"""A trace's decoded signals as columns, one row per 10 ms tick: CSV, MATLAB .mat, Parquet.

What users of other tools expect from a CAN trace: the physical signals, by name and unit,
on one time base.  :func:`columns` decodes them from any trace the bench reads (every
suffix of :mod:`host.analysis.trace`), through the DBC (:mod:`host.analysis.signals`: only
E2E-checked frames): tick ``k`` of the run (``t_s = k * 10 ms`` from tick 0, as the metrics
count it) holds the value of that tick's frame, NaN where the tick had none.  The columns
(:data:`COLUMNS`) are the setpoint, the rod position, the valve command, both chamber
pressures, the firmware's state, fault flags and tracking error, and the payload.

:func:`write` picks the format by the output's suffix: ``.csv`` (a header of names with
their units in them, one row per tick; ``state_name`` beside ``state``), ``.mat``
(scipy.io.savemat, MATLAB 5 format: one double column vector per signal, a ``units``
struct and the NodeState value table as a cell array), ``.parquet`` (pyarrow: float64
columns with each column's unit and DBC signal in its field metadata; pyarrow is the
``parquet`` extra).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import dbc
from dbc import PERIOD_S
from host.analysis import metrics
from host.analysis.signals import resolve, samples
from host.analysis.trace import Record
from host.base.errors import InputError, StorageError, UnavailableError

COLUMNS: tuple[tuple[str, str, str], ...] = (
    # column, DBC signal, unit
    ("setpoint_m", "SETPOINT.PositionSetpoint", "m"),
    ("position_m", "PLANT_FEEDBACK.RodPosition", "m"),
    ("valve_v", "VALVE_COMMAND.ValveVoltage", "V"),
    ("pressure_a_pa", "PLANT_FEEDBACK.PressureA", "Pa"),
    ("pressure_b_pa", "PLANT_FEEDBACK.PressureB", "Pa"),
    ("state", "CONTROLLER_STATUS.NodeState", ""),
    ("fault_flags", "CONTROLLER_STATUS.FaultFlags", ""),
    ("tracking_error_m", "CONTROLLER_STATUS.TrackingError", "m"),
    ("payload_kg", "EXPERIMENT.PayloadMass", "kg"),
)
"""Each exported column: its name (unit in it), the DBC signal it decodes, its unit."""
FORMATS = (".csv", ".mat", ".parquet")


class Table:
    """The decoded columns of one trace: ``t_s`` and each of :data:`COLUMNS`, one per tick."""

    def __init__(self, data: dict[str, np.ndarray], state_names: dict[int, str]) -> None:
        self.data = data
        self.state_names = state_names

    @property
    def rows(self) -> int:
        return len(self.data["t_s"])

    def units(self) -> dict[str, str]:
        return {"t_s": "s", **{name: unit for name, _, unit in COLUMNS}}


def columns(records: Sequence[Record]) -> Table:
    """The trace's signals on its tick grid (tick 0 as the metrics find it)."""
    records = list(records)
    if not records:
        raise InputError("the trace holds no frames")
    metrics.check_timestamps(records)
    t0, n = metrics.experiment_window(records)
    if n is None:
        n = max(round((r.t_s - t0) / PERIOD_S) for r in records) + 1
    n = max(int(n), 1)
    data: dict[str, np.ndarray] = {"t_s": np.round(np.arange(n) * PERIOD_S, 9)}
    for name, signal, _ in COLUMNS:
        ref = resolve(signal)
        got = samples(records, ref, t0=t0)
        scale = dbc.load().get_message_by_name(ref.message).get_signal_by_name(ref.signal).scale
        places = max(0, math.ceil(-math.log10(scale))) if scale < 1 else 0
        col = np.full(n, math.nan)
        for t, v in zip(got.t_s, got.values, strict=True):
            k = round(t / PERIOD_S)
            if 0 <= k < n:
                col[k] = v
        data[name] = np.round(col, places)  # the signal's resolution, not the float's noise
    state = resolve("CONTROLLER_STATUS.NodeState")
    return Table(data, dict(state.choices))


def write(table: Table, path: Path) -> Path:
    """``table`` to ``path`` in the format its suffix names (:data:`FORMATS`)."""
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise InputError(f"{path}: export writes {', '.join(FORMATS)}, not {suffix or '(none)'!r}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if suffix == ".csv":
            _csv(table, path)
        elif suffix == ".mat":
            _mat(table, path)
        else:
            _parquet(table, path)
    except OSError as exc:
        raise StorageError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def _csv(table: Table, path: Path) -> None:
    names = list(table.data)
    states = table.data["state"]
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow([*names, "state_name"])
        for i in range(table.rows):
            row = [_cell(table.data[n][i]) for n in names]
            s = states[i]
            row.append("" if math.isnan(s) else table.state_names.get(int(s), str(int(s))))
            out.writerow(row)


def _cell(x: float) -> str:
    return "" if math.isnan(x) else repr(float(x))


def _mat(table: Table, path: Path) -> None:
    from scipy.io import savemat  # deferred: scipy.io loads in ~0.2 s, only for .mat

    values = {name: col.reshape(-1, 1) for name, col in table.data.items()}
    names = np.empty((len(table.state_names), 1), dtype=object)
    for i, (raw, label) in enumerate(sorted(table.state_names.items())):
        names[i, 0] = f"{raw} {label}"
    savemat(
        path,
        {**values, "units": table.units(), "state_names": names},
        do_compression=True,
        oned_as="column",
    )


def _parquet(table: Table, path: Path) -> None:
    try:
        import pyarrow as pa  # deferred: an optional extra (pip install '.[parquet]')
        import pyarrow.parquet as pq  # deferred: as above
    except ImportError:
        raise UnavailableError(
            f"{path}: Parquet needs pyarrow: pip install pyarrow (or the parquet extra: "
            "pip install '.[parquet]' in a pneubench checkout)"
        ) from None
    signals = {"t_s": "tick k * 10 ms from tick 0", **{n: s for n, s, _ in COLUMNS}}
    units = table.units()
    fields = [
        pa.field(name, pa.float64(), metadata={"unit": units[name], "signal": signals[name]})
        for name in table.data
    ]
    arrays = [pa.array(col, from_pandas=True) for col in table.data.values()]  # NaN: null
    pq.write_table(pa.Table.from_arrays(arrays, schema=pa.schema(fields)), path)

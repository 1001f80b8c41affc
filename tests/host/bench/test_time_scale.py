"""A slowed clock (``--time-scale F``) and what a node takes from its bus, on every bus.

``run --processes --time-scale F`` runs every node's 10 ms grid F times slower on the wall
clock (the socketcan VM's real-time tests need it); its metrics stay in scenario time, and
``pneubench report --time-scale F`` reads its trace the same way.  The acceptance filters,
error-frame counts and receive stamps of :mod:`host.interfaces.canbus` are checked here on
the in-process buses; tests/host/interfaces/test_socketcan.py checks them on vcan0.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

import dbc
from host.analysis import metrics, results
from host.analysis.trace import Record, open_record_writer, read
from host.bench.lockstep import BenchOptions, run
from host.bench.processes import _experiment_of, _scenario_time, _window
from host.commands.cli import main
from host.interfaces.canbus import acceptance_filters, error_classes
from host.nodes import NodeLoop
from host.nodes.realtime import GridClock
from host.scenarios.scenario import load


def test_a_scaled_grid_stretches_periods_phases_and_the_overrun_tolerance() -> None:
    t = [100.0]
    clock = GridClock(-0.003, time_scale=4, wall=lambda: t[0], mono=lambda: t[0])
    assert clock.period_s == pytest.approx(0.04) and clock.phase_s == pytest.approx(-0.012)
    assert clock.deadline(10) == pytest.approx(0.4 - 0.012)
    assert clock.overrun_tolerance_s == pytest.approx(0.008)
    assert clock.scenario_s(0.4) == pytest.approx(0.1)
    assert clock.index_after(0.4 - 0.012) == 11


@pytest.mark.parametrize("bad", [0.5, 0.0, -2.0, 1000.0])
def test_a_time_scale_out_of_range_is_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="--time-scale must be between 1"):
        GridClock(time_scale=bad)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--time-scale", "4"], "--processes runs only"),
        (["--processes", "--time-scale", "0.5"], "argument --time-scale"),
    ],
)
def test_bad_time_scale_options_are_one_line(tmp_path: Path, capsys, args, message) -> None:
    assert main(["run", "--out", str(tmp_path / "x"), "--quiet", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x" / "metrics.json").exists()


def test_a_process_runs_frames_come_back_in_scenario_time() -> None:
    epoch, scale = 1000.0, 4.0
    wall = [Record(epoch + 0.04 * k + 0.001, dbc.PLANT_FEEDBACK_ID, b"") for k in range(-2, 6)]
    got = _window(_scenario_time(wall, epoch, scale), 0.05)
    assert [round(r.t_s, 6) for r in got] == [0.00025, 0.01025, 0.02025, 0.03025, 0.04025]


@pytest.fixture(scope="module")
def traces(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 3 s lock-step trace, and the same frames with every span stretched four times."""
    tmp = tmp_path_factory.mktemp("scaled")
    run(BenchOptions(load("paper-tracking", duration_s=3.0), tmp, plots=False, epoch_s=1000.0))
    records = read(tmp / "trace.blf")
    stretched = tmp / "slow.log"
    writer = open_record_writer(stretched)
    for r in records:
        writer.write(Record(1000.0 + (r.t_s - 1000.0) * 4, r.can_id, r.data))
    writer.stop()
    return {"real": tmp / "trace.blf", "slow": stretched, "tmp": tmp}


def _report(trace: Path, out: Path, *extra: str) -> int:
    return main(["report", str(trace), "--out", str(out), "--quiet", "--no-plots", *extra])


def test_report_of_a_slowed_trace_with_its_time_scale_gives_the_real_time_metrics(
    traces, tmp_path
) -> None:
    assert _report(traces["real"], tmp_path / "real") == 0
    assert _report(traces["slow"], tmp_path / "slow", "--time-scale", "4") == 0
    real, slow = (json.loads((tmp_path / n / "metrics.json").read_text()) for n in ("real", "slow"))
    for key in ("rise_time_s", "overshoot_pct", "settling_time_s", "within_2mm", "sim_time_s"):
        assert slow[key] == pytest.approx(real[key], abs=1e-9), key
    assert slow["ticks_missing"] == real["ticks_missing"] and slow["time_scale"] == 4


def test_report_of_a_slowed_trace_without_its_time_scale_is_refused(traces, tmp_path, capsys):
    assert _report(traces["slow"], tmp_path / "r") == 2
    err = capsys.readouterr().err.strip()
    assert "--time-scale 4" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r" / "metrics.json").exists()


def _as_run_on_a_busy_bus(records: list[Record], epoch: float) -> tuple[list[Record], float]:
    """The lock-step frames (tick k at k x 10 ms) re-stamped from ``epoch`` as a process run
    puts them on the bus: the host's 1 ms before the sample, the plant's 1-3 ms after
    (jittered), the firmware's 3.5 ms after; with a 3 s pre-roll of the plant's samples at
    3.5 ms (the nodes start at other phases)."""
    host_ids = {dbc.SETPOINT_ID, dbc.EXPERIMENT_ID, dbc.EXPERIMENT_INFO_ID}
    out = []
    for r in records:
        k = round(r.t_s / dbc.PERIOD_S)  # the lock-step trace's frames are stamped at tick k
        t_k = epoch + k * dbc.PERIOD_S
        if r.can_id in host_ids:
            t = t_k - 0.001
        elif r.can_id == dbc.PLANT_FEEDBACK_ID:
            t = t_k + 0.001 + 0.002 * ((k * 0.618034) % 1.0)
        else:
            t = t_k + 0.0035
        out.append(Record(t, r.can_id, r.data))
    first_fb = next(r for r in records if r.can_id == dbc.PLANT_FEEDBACK_ID)
    pre = [
        Record(epoch + k * dbc.PERIOD_S + 0.0035, dbc.PLANT_FEEDBACK_ID, first_fb.data)
        for k in range(-300, 0)
    ]
    return sorted(pre + out, key=lambda r: r.t_s), epoch


def test_a_process_runs_metrics_are_those_the_report_of_its_trace_gives(traces, tmp_path):
    """The run anchors tick 0 on the whole trace, as the report does: on the scenario's frames
    alone (the pre-roll left out) the anchor moved, and SETPOINTs near a tick's edge fell into
    other ticks than the report's (CI's VM: 83 SETPOINTs missing for the run, 79 for its
    candump log's report)."""
    trace, epoch = _as_run_on_a_busy_bus(read(traces["real"]), 1000.0)
    sc = load("paper-tracking", duration_s=3.0)
    scenario = _window(_scenario_time(trace, epoch), sc.duration_s)
    t_alone = metrics.experiment_window(scenario)[0]
    t_whole = metrics.experiment_window(_scenario_time(trace, epoch))[0]
    assert t_whole - t_alone > 0.0003  # the pre-roll moves the anchor: the case in hand
    edge = (t_alone + t_whole) / 2 - 0.005  # between the two anchors' tick edges
    moved = {50, 120, 160, 200}
    for i, r in enumerate(trace):
        k = round((r.t_s + 0.001 - epoch) / dbc.PERIOD_S)
        if r.can_id == dbc.SETPOINT_ID and k in moved:
            trace[i] = Record(epoch + k * dbc.PERIOD_S + edge, r.can_id, r.data)
    path = tmp_path / "trace.blf"
    writer = open_record_writer(path)
    for r in trace:
        writer.write(r)
    writer.stop()
    assert _report(path, tmp_path / "report") in (0, 1)
    reported = json.loads((tmp_path / "report" / "metrics.json").read_text())
    scenario = _window(_scenario_time(trace, epoch), sc.duration_s)
    judged, t0 = _experiment_of(_scenario_time(read(path), epoch), scenario)
    m, _ = results.assemble(
        sc, judged, clock="realtime", processes=True, wall_s=None, nodes=None, t0=t0
    )
    assert reported["ticks_missing"]["setpoint"] == len(moved)  # each one fell a tick early
    assert m["ticks_missing"] == reported["ticks_missing"]
    assert m["ise_m2s"] == reported["ise_m2s"] and m["sim_time_s"] == reported["sim_time_s"]
    alone, _ = results.assemble(
        sc, scenario, clock="realtime", processes=True, wall_s=None, nodes=None, t0=None
    )
    assert alone["ticks_missing"] != reported["ticks_missing"]  # what the run said before


# -- what a node takes from its bus, on the in-process buses --------------------------------


class _Seen(NodeLoop):
    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus, GridClock())
        self.seen: list[int] = []

    def on_frame(self, msg: can.Message, t: float) -> None:
        self.seen.append(msg.arbitration_id)


def test_a_nodes_acceptance_filter_passes_the_same_frames_on_every_bus(interface, buses):
    tx, _ = buses
    rx = can.Bus(
        interface=interface, channel="bridge-test", can_filters=acceptance_filters("plant")
    )
    try:
        node = _Seen(rx)
        assert node.stats()["acceptance_filter"] == "python-can"
        for can_id in (0x7A0, dbc.PLANT_FEEDBACK_ID, dbc.VALVE_COMMAND_ID):
            tx.send(can.Message(arbitration_id=can_id, data=bytes(4), is_extended_id=False))
        tx.send(can.Message(arbitration_id=dbc.VALVE_COMMAND_ID, data=bytes(4)))  # 29 bits
        node.receive_until(node.clock.now() + 0.2)
    finally:
        rx.shutdown()
    assert node.seen == [dbc.VALVE_COMMAND_ID, dbc.VALVE_COMMAND_ID]  # the 29-bit one too


def test_error_frames_are_counted_by_class_and_a_bus_off_does_not_stop_the_node(buses) -> None:
    tx, rx = buses
    node = _Seen(rx)
    for can_id in (0x040, 0x004 | 0x080, 0x000):
        tx.send(can.Message(arbitration_id=can_id, is_error_frame=True, is_extended_id=False))
    tx.send(can.Message(arbitration_id=dbc.VALVE_COMMAND_ID, data=bytes(4), is_extended_id=False))
    node.receive_until(node.clock.now() + 0.2)
    assert dict(node.error_frames) == {"bus_off": 1, "controller": 1, "bus_error": 1, "other": 1}
    assert node.seen[-1] == dbc.VALVE_COMMAND_ID  # it carried on
    assert node.stats()["receive_stamps"] == "node"  # no kernel stamps on these buses


def test_a_data_frame_has_no_error_class() -> None:
    assert error_classes(can.Message(arbitration_id=0x040, data=b"")) == []

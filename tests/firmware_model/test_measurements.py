"""The measurement table: its layout, its sampler on the model, and the C's generated sampler."""

from __future__ import annotations

import random
import struct
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model import measurements as meas
from firmware_model.calibration import STATUS_SIZE, Calibration
from firmware_model.hal import MemoryDriver
from firmware_model.measurements import (
    MEAS_SIZE,
    MEASUREMENTS,
    NODE_MEASUREMENTS,
    STATUS_MEASUREMENTS,
)
from firmware_model.node import REJECT_REASONS, FirmwareNode
from host.gains import daq as host_daq
from tests.helpers.c_twin import NodeTwin, RandomBench, random_valid_params
from tests.helpers.hyp import heavy, light


def test_node_rows_are_laid_out_as_a_c_struct_without_overlap() -> None:
    end = 0
    for m in NODE_MEASUREMENTS:
        assert m.offset % m.size == 0, m.name  # natural alignment
        assert m.offset >= end, m.name
        end = m.offset + m.size
    assert end == MEAS_SIZE


def test_the_status_rows_are_the_status_blocks_fields() -> None:
    fmt = "<" + "".join(m.fmt[1:] for m in STATUS_MEASUREMENTS)
    assert fmt == "<BBBBHHBB" and struct.calcsize(fmt) == STATUS_SIZE
    cal = Calibration()
    cal.request_commit()
    img = cal.status_image()
    values = [struct.unpack_from(m.fmt, img, m.offset)[0] for m in STATUS_MEASUREMENTS]
    assert values == list(struct.unpack("<BBBBHHBB", img))


def test_every_rejection_row_reads_the_reason_it_is_named_after() -> None:
    rows = {m.name: m.source for m in NODE_MEASUREMENTS if m.name.startswith("rejected_")}
    assert rows == {f"rejected_{r}": f"rejections[{i}]" for i, r in enumerate(REJECT_REASONS)}


def test_names_and_short_names_are_unique_and_resolve() -> None:
    names = [m.name for m in MEASUREMENTS]
    assert len(set(names)) == len(names)
    for m in MEASUREMENTS:
        assert host_daq.resolve(host_daq.short_name(m)) is m
        assert host_daq.resolve(m.name) is m


def test_an_unknown_name_lists_the_measurable_ones() -> None:
    with pytest.raises(host_daq.UnknownMeasurement, match="law_output"):
        host_daq.parse_names("law_output,no_such_thing")


@given(seed=st.integers(0, 2**32))
@light
def test_the_sample_is_each_rows_node_value_in_its_type(seed: int) -> None:
    """Packed from the node's attributes, read back field by field: every row's own value."""
    rng = random.Random(seed)
    node = FirmwareNode(MemoryDriver(), random_valid_params(rng))
    bench = RandomBench(rng, fault_rate=0.05)
    drv = node.driver
    for _ in range(rng.randint(1, 40)):
        drv.rx.extend(bench.frames())
        node.tick()
        drv.tx.clear()
    img = meas.sample(node)
    for m in NODE_MEASUREMENTS:
        got = struct.unpack_from(m.fmt, img, m.offset)[0]
        assert got == meas._getter(m.source)(node), m.name


def test_task_timing_reads_zero_on_a_node_without_it() -> None:
    node = FirmwareNode(MemoryDriver())
    img = meas.sample(node)
    for m in NODE_MEASUREMENTS:
        if m.name.startswith("timing_"):
            assert struct.unpack_from(m.fmt, img, m.offset)[0] == 0


@pytest.mark.c
@pytest.mark.slow
@given(seed=st.integers(0, 2**32), timing=st.sampled_from([None, False, True]))
@heavy
def test_the_c_measurement_block_equals_the_models_at_every_tick(seed: int, timing) -> None:
    """The generated fw_meas_sample on the C node, byte for byte the model's sample, on
    traffic with faults, commits, overruns and timing figures."""
    rng = random.Random(seed)
    twin = NodeTwin(random_valid_params(rng), timing=timing)
    bench = RandomBench(rng, fault_rate=rng.choice([0.0, 0.05, 0.2]))
    for k in range(120):  # a task timing window closes at tick 100
        bench.maybe_commit(twin)
        twin.note_timing(rng.randint(-500, 20_000), rng.randint(0, 12_000))
        twin.tick(bench.frames())
        assert twin.c.measurement_image() == meas.sample(twin.py), f"tick {k}"
        assert twin.c.timing_reports == twin.py.timing_reports


def test_the_docs_list_of_measurable_variables_is_current() -> None:
    """docs/measurement.md's table is `pneubench measure --list`'s (regenerate it from there)."""
    page = (Path(__file__).resolve().parents[2] / "docs" / "measurement.md").read_text()
    begin = "<!-- BEGIN GENERATED: pneubench measure --list -->\n"
    head, _, rest = page.partition(begin)
    table, _, _ = rest.partition("<!-- END GENERATED -->")
    assert head and table == host_daq.variables_markdown()


def test_the_readmes_list_of_measurable_variables_is_current() -> None:
    """The README's list is `pneubench measure --list --brief`'s: every variable, by unit."""
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    begin = "<!-- BEGIN GENERATED: pneubench measure --list --brief -->\n"
    head, _, rest = readme.partition(begin)
    brief, _, _ = rest.partition("<!-- END GENERATED -->")
    assert head and brief == host_daq.variables_brief()
    for m in meas.MEASUREMENTS:
        assert f"`{host_daq.short_name(m)}`" in brief, m.name

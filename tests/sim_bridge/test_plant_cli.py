"""``pneubench plant characterize``: the paper's Figs. 6-9 from the command line."""

from __future__ import annotations

import json

import pytest

from host.commands.cli import main


@pytest.fixture(scope="module")
def characterized(tmp_path_factory):
    out = tmp_path_factory.mktemp("char")
    assert main(["plant", "characterize", "--out", str(out), "--quick", "--quiet"]) == 0
    return out, json.loads((out / "characterization.json").read_text())


@pytest.mark.slow
def test_characterize_writes_four_plots_and_one_json(characterized):
    out, _ = characterized
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "characterization.json",
        "fig6_valve_area.png",
        "fig7_mass_flow.png",
        "fig8_step_response.png",
        "fig9_frequency_response.png",
    ]
    for name in names[1:]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fig6_and_fig7_show_the_dead_band_near_half_a_volt(characterized):
    _, r = characterized
    assert r["fig6_valve_area"]["dead_band_v"] == pytest.approx(0.48)
    f7 = r["fig7_mass_flow"]
    flows = dict(zip(f7["voltage_v"], f7["valve_and_pipe_chamber_1bar_kg_s"], strict=True))
    leak = max(abs(q) for v, q in flows.items() if abs(v) < 0.45)
    assert leak < 1e-6 < flows[max(flows)]  # ~nothing inside the dead band, g/s at 12 V


def test_fig7_flow_slope_drops_where_the_pipe_takes_over(characterized):
    _, r = characterized
    f7 = r["fig7_mass_flow"]
    v, q = f7["voltage_v"], f7["valve_and_pipe_chamber_1bar_kg_s"]
    i2, i3, i11, i12 = (
        min(range(len(v)), key=lambda i, x=x: abs(v[i] - x)) for x in (2, 3, 11, 12)
    )
    assert (q[i12] - q[i11]) < 0.3 * (q[i3] - q[i2])


def test_fig8_strokes_in_about_2_s_and_holds_at_0_v(characterized):
    _, r = characterized
    seg = r["fig8_step_response"]["segments"]
    assert [s["voltage_v"] for s in seg] == [12.0, 0.0, -12.0, 0.0]
    assert 0.3 < seg[0]["time_to_90pct_stroke_s"] < 3.0
    assert 0.3 < seg[2]["time_to_90pct_stroke_s"] < 3.0
    assert seg[1]["end_position_m"] > 0.199 and seg[3]["end_position_m"] < 0.001
    for hold in (seg[1], seg[3]):
        assert hold["max_drift_m"] < 5e-6  # 0 V holds (stop compliance under leakage only)


def test_fig9_falls_with_frequency_like_an_integrator(characterized):
    _, r = characterized
    f9 = r["fig9_frequency_response"]
    gains = [p["gain_m_per_v"] for p in f9["points"]]
    assert gains[0] > gains[-1] * 100
    assert -26.0 < f9["low_frequency_slope_db_per_decade"] < -14.0
    assert -100.0 < f9["points"][0]["phase_deg"] < -80.0


@pytest.mark.slow
def test_characterize_takes_plant_overrides_and_reports_what_it_wrote(tmp_path, capsys):
    argv = ["plant", "characterize", "--out", str(tmp_path), "--quick",
            "--set", "orientation=horizontal", "--set", "payload_kg=2"]  # fmt: skip
    assert main(argv) == 0
    r = json.loads((tmp_path / "characterization.json").read_text())
    assert r["params"]["orientation"] == "horizontal" and r["params"]["payload_kg"] == 2.0
    stdout = capsys.readouterr().out
    assert "dead band: +-0.480 V" in stdout
    assert f"wrote {tmp_path / 'characterization.json'}" in stdout


@pytest.mark.parametrize(
    "setting, word",
    [("payload_kg=-1", "payload_kg"), ("nonsense=1", "nonsense"), ("stroke_m", "NAME=VALUE")],
)
def test_bad_override_is_one_error_line_and_writes_nothing(tmp_path, capsys, setting, word):
    out = tmp_path / "out"
    assert main(["plant", "characterize", "--out", str(out), "--quiet", "--set", setting]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and word in err[0]
    assert not out.exists()

"""The pictures say what they show: recall-curve styles and ranges, map frames and
legends, fused-cloud legends, report titles and captions."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: the figures are drawn off screen, as in the package
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_hex

from vinelpr.viz.recall import (
    NO_RERANK,
    RecallCurve,
    _recall_figure,
    curve_style,
    plot_recall_curves,
    recall_ylim,
    rerank_key,
)

SENSORS = ("livox", "velodyne", "fused")
HEADS = ("q, d", "q, d, q*d", "q, d, q-d", "q, d, q*d, q-d")


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _curve(start: float, end: float, n: int = 25) -> np.ndarray:
    return np.linspace(start, end, n)


# -- recall curves --------------------------------------------------------------------


def test_one_colour_per_sensor_and_one_dash_per_rerank_setting() -> None:
    colours = {s: curve_style(s, r)["color"] for s in SENSORS for r in (NO_RERANK, *HEADS)}
    assert len({curve_style(s)["color"] for s in SENSORS}) == 3
    for sensor in SENSORS:  # the colour depends on the sensor only
        assert {curve_style(sensor, r)["color"] for r in (NO_RERANK, *HEADS)} == {colours[sensor]}
    dashes = [curve_style("fused", r)["linestyle"] for r in (NO_RERANK, *HEADS)]
    assert dashes[0] == "solid"
    assert len({str(d) for d in dashes}) == 5
    for head in HEADS:  # the dashes depend on the re-ranking setting only
        assert len({str(curve_style(s, head)["linestyle"]) for s in SENSORS}) == 1
    assert curve_style("Ouster")["color"] == curve_style("ouster")["color"]
    assert curve_style("lidar9")["color"] == curve_style("lidar9")["color"]  # stable


def test_rerank_settings_are_named_in_one_order() -> None:
    assert rerank_key("q, d, q-d, q*d") == rerank_key(["q*d", "q-d", "d", "q"]) == HEADS[3]
    assert rerank_key(None) == rerank_key("") == rerank_key("none") == NO_RERANK
    assert str(curve_style("livox", "q, d, q-d, q*d")) == str(curve_style("livox", HEADS[3]))


def test_y_range_holds_the_data_and_is_narrower_than_0_to_100() -> None:
    curves = [_curve(22.2, 55.0), _curve(31.1, 67.5), [np.nan] * 25]
    low, high = recall_ylim(curves)
    assert low <= 22.2 and high >= 67.5
    assert 0.0 < low and high < 100.0 and high - low <= 52.0
    assert recall_ylim([_curve(0.0, 100.0)]) == (0.0, 100.0)
    assert recall_ylim([[np.nan, np.nan]]) == (0.0, 100.0)
    low, high = recall_ylim([[50.0] * 25])  # a flat curve still gets a readable range
    assert low < 50.0 < high and high - low >= 10.0
    low, high = recall_ylim([_curve(95.0, 100.0)])
    assert high == 100.0 and low < 95.0


def test_recall_figure_styles_range_title_and_legend() -> None:
    curves = [
        RecallCurve(_curve(20.0, 60.0), "livox", method="MinkUNeXt-VINE"),
        RecallCurve(_curve(25.0, 64.0), "livox", rerank="q, d", method="MinkUNeXt-VINE"),
        RecallCurve(_curve(30.0, 70.0), "fused", method="MinkUNeXt-VINE"),
    ]
    title = "Demo: Recall@N\nrun2 queries vs run1 + run3, mean over campaigns"
    axes = _recall_figure(curves, title).axes[0]
    low, high = axes.get_ylim()
    assert (low, high) == recall_ylim(c.array() for c in curves)
    assert 0.0 < low <= 20.0 and 70.0 <= high < 100.0
    assert f"y axis {low:g}-{high:g} %" in axes.get_ylabel()
    assert axes.get_title() == title
    lines = axes.get_lines()
    for line, curve in zip(lines, curves, strict=True):
        style = curve_style(curve.sensor, curve.rerank)
        assert to_hex(line.get_color()) == style["color"]
    assert lines[0].get_linestyle() == "-" and lines[1].get_linestyle() == "--"
    texts = [t.get_text() for t in axes.get_legend().get_texts()]
    assert texts[0] == "MinkUNeXt-VINE, livox, no re-ranking (R@1 20.0%)"
    assert texts[1] == "MinkUNeXt-VINE, livox, re-ranked (q, d) (R@1 25.0%)"


def test_plain_mapping_still_plots(tmp_path: Path) -> None:
    out = plot_recall_curves(
        {"a": _curve(10, 40), "b": _curve(5, 30)}, tmp_path / "r.png", dashed=["b"]
    )
    assert out.is_file() and out.stat().st_size > 0
    assert not list(tmp_path.glob("*.tmp*"))


# -- report -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("protocol", "combined"),
    [
        ("tempo_vine", "run2 queries vs run1 + run3, mean over campaigns"),
        ("zones", "mean over sessions"),
    ],
)
def test_report_recall_figure_names_experiment_and_protocol(
    tmp_path: Path, protocol: str, combined: str
) -> None:
    from vinelpr.experiments.catalog import ExperimentResult, _curve_set
    from vinelpr.experiments.report import _figures
    from vinelpr.experiments.spec import ExperimentSpec

    title = "MinkUNeXt-VINE++ on the simulated vineyard"
    spec = ExperimentSpec(name="demo", title=title, kind="final", protocol=protocol)
    curve_set = _curve_set(spec, "Recall@N (all stages)", "MinkUNeXt-VINE per sensor")
    curve_set.curves = [RecallCurve(_curve(20, 60), "livox"), RecallCurve([np.nan] * 25, "fused")]
    out = _figures(ExperimentResult(spec, curves={"final_recall": curve_set}), tmp_path)
    assert out == [("demo_final_recall.png", curve_set.caption)]
    assert (tmp_path / "demo_final_recall.png").is_file()
    assert curve_set.title.startswith(f"{title}: Recall@N (all stages)\n")
    assert combined in curve_set.title and combined in curve_set.caption
    assert "final_recall" not in curve_set.caption + curve_set.title

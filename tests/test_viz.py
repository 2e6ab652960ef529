"""The pictures say what they show: recall-curve styles and ranges, map frames and
legends, fused-cloud legends, report titles and captions."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: the figures are drawn off screen, as in the package
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.colors import to_hex

from vinelpr.viz.clouds import _fused_cloud_figure, plot_fused_cloud
from vinelpr.viz.recall import (
    NO_RERANK,
    RecallCurve,
    _recall_figure,
    curve_style,
    plot_recall_curves,
    recall_ylim,
    rerank_key,
)
from vinelpr.viz.trajectory import _trajectory_figure, map_frame

SENSORS = ("livox", "velodyne", "fused")
HEADS = ("q, d", "q, d, q*d", "q, d, q-d", "q, d, q*d, q-d")
EASTING, NORTHING = 405_120.4, 5_012_340.7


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


# -- trajectory maps --------------------------------------------------------------------


def _lane(n: int = 40, offset: float = 0.0) -> np.ndarray:
    """A 78 m north-south row, ``offset`` m east of (EASTING, NORTHING)."""
    return np.column_stack([np.full(n, EASTING + offset), NORTHING + 2.0 * np.arange(n)])


def test_map_frame_names_its_origin_and_is_tight() -> None:
    database = np.concatenate([_lane(), _lane(offset=30.0)])
    frame = map_frame(database, _lane(offset=0.5), zone="32N")
    assert frame.origin == (405_120.0, 5_012_340.0)
    east, north = frame.labels()
    assert "east of E 405,120 m" in east and "UTM 32N" in east
    assert "north of N 5,012,340 m" in north and "UTM 32N" in north
    # data 30.x m wide, 78 m tall: a few metres of margin, no more
    assert -4.0 < frame.xlim[0] < 0.0 and 30.9 < frame.xlim[1] < 35.0
    assert -4.0 < frame.ylim[0] < 0.7 and 78.7 < frame.ylim[1] < 83.0
    assert map_frame(database).labels()[0] == "metres east of E 405,120 m (south-west corner)"


def test_map_frame_widens_a_thin_strip_about_its_centre() -> None:
    frame = map_frame(_lane(200), zone="32N")
    width, height = np.diff(frame.xlim)[0], np.diff(frame.ylim)[0]
    assert height / width == pytest.approx(3.0)
    assert np.mean(frame.xlim) == pytest.approx(EASTING - 405_120.0)


def test_retrieval_map_is_tight_in_metres_with_a_legend_for_the_lines() -> None:
    queries = _lane(offset=0.5)
    correct = np.arange(40) % 4 != 0
    top1 = queries + np.where(correct[:, None], 0.0, [30.0, 0.0])  # wrong: a row east
    top1[0] = np.nan  # no candidate
    figure = _trajectory_figure(
        queries, correct, database_xy=_lane(), top1_xy=top1, zone="32N", title="campaign 05"
    )
    axes = figure.axes[0]
    assert "east of E 405,120 m" in axes.get_xlabel() and "UTM 32N" in axes.get_xlabel()
    xlow, xhigh = axes.get_xlim()
    ylow, yhigh = axes.get_ylim()
    assert (xlow, xhigh) == pytest.approx(map_frame(_lane(), queries, top1[~correct]).xlim)
    assert -4.0 < xlow < 0.0 and 30.9 < xhigh < 35.0 and -4.0 < ylow < 0.0 < 78.0 < yhigh < 82.0
    links = [c for c in axes.collections if isinstance(c, LineCollection)]
    assert len(links) == 1 and len(links[0].get_segments()) == (~correct).sum() - 1
    texts = [t.get_text() for t in figure.legends[0].get_texts()]
    assert "line: wrong query to the place retrieved (9)" in texts
    assert "query, top-1 correct: 30" in texts and "query, top-1 wrong: 10" in texts
    assert "campaign 05" in axes.get_title() and "75.0% of 40 queries" in axes.get_title()


def test_localisation_map_draws_estimates_joined_to_the_true_positions() -> None:
    truth = _lane(20, offset=1.0)
    estimates = truth + np.array([[0.5, 1.0]] * 15 + [[12.0, 30.0]] * 5)
    correct = np.linalg.norm(estimates - truth, axis=1) <= 5.0
    figure = _trajectory_figure(
        truth, correct, database_xy=_lane(), estimate_xy=estimates, zone="32N",
        score="success (estimate within 5 m)",
    )  # fmt: skip
    axes = figure.axes[0]
    origin = np.array([405_120.0, 5_012_340.0])
    drawn = [c for c in axes.collections if c.get_label().startswith("estimated position")]
    assert len(drawn) == 1
    np.testing.assert_allclose(drawn[0].get_offsets(), estimates - origin)
    links = [c for c in axes.collections if isinstance(c, LineCollection)]
    assert len(links) == 1
    segments = np.array(links[0].get_segments())
    np.testing.assert_allclose(segments[:, 0], truth - origin)
    np.testing.assert_allclose(segments[:, 1], estimates - origin)
    texts = [t.get_text() for t in figure.legends[0].get_texts()]
    assert "line: GPS position to its estimate (20)" in texts
    assert "estimated position: 20" in texts and "GPS position, estimate wrong: 5" in texts
    assert axes.get_xlim()[1] > (estimates - origin)[:, 0].max()  # estimates inside the map
    assert "success (estimate within 5 m) 75.0%" in axes.get_title()


# -- fused clouds -----------------------------------------------------------------------


def test_fused_cloud_has_a_legend_with_counts_in_each_view(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-30, 30, (500, 3))
    source = (np.linalg.norm(points[:, :2], axis=1) >= 10.0).astype(np.uint8)
    counts = np.bincount(source)
    figure = _fused_cloud_figure(points, source, split_ranges=(10.0,), title="fused scan")
    top, side = figure.axes
    for axes in (top, side):
        texts = [t.get_text() for t in axes.get_legend().get_texts()]
        assert any(t.startswith(f"Livox (< 10 m): {counts[0]:,} points") for t in texts)
        assert any(t.startswith(f"Velodyne (>= 10 m): {counts[1]:,} points") for t in texts)
    assert "split range 10 m" in [t.get_text() for t in top.get_legend().get_texts()]
    assert plot_fused_cloud(points, source, tmp_path / "f.png").is_file()

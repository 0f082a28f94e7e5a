"""Report plots: a PNG per call, in the report folder, with the points that can be drawn."""

import numpy as np
import pytest

from animkit.bench import Report, Table
from animkit.errors import InputError

pytest.importorskip("matplotlib", reason="plots need the bench extra (matplotlib)")
from PIL import Image  # noqa: E402

from animkit.bench.plots import scatter, scatter_table  # noqa: E402


def _ink(path):
    """Fraction of pixels that are not (near) white: markers, axes and text."""
    pixels = np.asarray(Image.open(path).convert("L"))
    return float((pixels < 200).mean())


def _codec_table():
    table = Table("Codec: ratio against error", ["method", "max error", "ratio"])
    for bits, ratio in ((11, 40.0), (14, 18.0), (16, 12.0)):
        table.add("akc", 2.0 ** -bits, ratio)
    table.add("zstd-19", 2.0 ** -16, 1.1)
    table.add("lossless", 0.0, 1.05)  # error 0 cannot sit on a log axis
    return table


def test_scatter_table_writes_a_png_into_the_report_folder_even_before_it_exists(tmp_path):
    out = tmp_path / "not_yet"
    report = Report(out_dir=out)
    path = scatter_table(report, "codec_ratio_vs_error", _codec_table(),
                         x="max error", y="ratio", group="method", logx=True, lines=True)
    assert path == out / "codec_ratio_vs_error.png"
    with Image.open(path) as image:
        assert image.format == "PNG"
        assert image.size[0] > 300 and image.size[1] > 200
    assert _ink(path) > 0.01
    report.write()
    assert "![codec_ratio_vs_error](codec_ratio_vs_error.png)" in (out / "report.md").read_text()
    # Written atomically: no temporary files left beside it.
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []


def test_scatter_table_without_a_report_folder_draws_nothing():
    assert scatter_table(Report(), "p", _codec_table(), x="max error", y="ratio") is None


def test_scatter_table_names_a_missing_column():
    with pytest.raises(InputError, match=r"y column 'speed' is not in table"):
        scatter_table(Report(), "p", _codec_table(), x="max error", y="speed")


def test_scatter_counts_only_points_a_log_axis_can_show(tmp_path):
    series = {"a": [(1e-3, 1.0), (0.0, 2.0), (float("nan"), 3.0)], "b": [(1e-2, -1.0), ("n/a", 1.0)]}
    drawn = scatter(tmp_path / "p.png", series, xlabel="x", ylabel="y", title="t", logx=True)
    assert drawn == 2  # (1e-3, 1) and (1e-2, -1): y may be negative on a linear y axis
    drawn = scatter(tmp_path / "q.png", series, xlabel="x", ylabel="y", title="t", logx=True, logy=True)
    assert drawn == 1


def test_more_points_put_more_ink_on_the_page(tmp_path):
    # A check that the series are really drawn, not just the axes.
    few = scatter(tmp_path / "few.png", {"a": [(0.0, 0.0)]}, xlabel="x", ylabel="y", title="t")
    rng = np.random.default_rng(0)
    many_points = [tuple(p) for p in rng.uniform(0, 1, (200, 2))]
    many = scatter(tmp_path / "many.png", {"a": many_points}, xlabel="x", ylabel="y", title="t")
    assert (few, many) == (1, 200)
    assert _ink(tmp_path / "many.png") > _ink(tmp_path / "few.png") + 0.005

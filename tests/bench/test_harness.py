"""The bench harness: tables render as markdown and CSV, reports land in their folder, and
median_time takes the median of the samples it says it takes."""

import csv
import io

import pytest

import animkit.bench as bench
from animkit.bench import Report, Table, median_time


def test_table_rejects_a_row_with_the_wrong_number_of_values():
    table = Table("t", ["a", "b"])
    with pytest.raises(ValueError, match="3 values for 2 columns"):
        table.add(1, 2, 3)


def test_table_markdown_has_a_header_a_rule_and_one_line_per_row():
    table = Table("Codec ratios", ["method", "ratio", "error"], notes=["16-bit grid"])
    table.add("akc", 12.3456, 7.6e-6)
    table.add("zstd", 1.1, 0.0)
    lines = table.markdown().splitlines()
    assert lines[0] == "### Codec ratios"
    assert lines[2] == "| method | ratio | error |"
    assert lines[3] == "|---|---|---|"
    # 4 significant digits in the readable range, scientific notation outside it, zero as 0.
    assert lines[4] == "| akc | 12.35 | 7.600e-06 |"
    assert lines[5] == "| zstd | 1.1 | 0 |"
    assert lines[-1] == "- 16-bit grid"


def test_table_csv_round_trips_every_cell_exactly():
    table = Table("t", ["name", "x"])
    values = [("a,b", 0.1 + 0.2), ('quote "q"', 1e-300)]
    for row in values:
        table.add(*row)
    parsed = list(csv.reader(io.StringIO(table.csv())))
    assert parsed[0] == ["name", "x"]
    # repr-exact floats: the CSV is the machine-readable copy, so it must not round.
    assert [(r[0], float(r[1])) for r in parsed[1:]] == values


def test_report_without_a_folder_writes_nothing_and_asks_for_no_plots(tmp_path):
    report = Report()
    report.add(Table("t", ["a"]))
    assert report.plot_path("p") is None
    report.write()
    assert list(tmp_path.iterdir()) == []


def test_report_writes_markdown_csv_per_table_and_links_only_existing_plots(tmp_path):
    out = tmp_path / "report"
    report = Report(out_dir=out)
    first = report.add(Table("Skinning: LBS vs USD", ["method", "Mvf/s"]))
    first.add("lbs", 250.0)
    report.add(Table("Codec", ["bits"])).add(16)
    drawn = report.plot_path("drawn")
    report.plot_path("never_drawn")  # a suite that asked for a path but failed to plot
    out.mkdir()
    drawn.write_bytes(b"\x89PNG\r\n\x1a\n")
    report.write()
    text = (out / "report.md").read_text()
    assert text.startswith("# animkit benchmark report")
    assert "Machine:" in text
    assert first.markdown() in text
    assert "![drawn](drawn.png)" in text and "never_drawn" not in text
    csvs = sorted(p.name for p in out.glob("*.csv"))
    assert csvs == ["00_skinning__lbs_vs_usd.csv", "01_codec.csv"]
    assert (out / "00_skinning__lbs_vs_usd.csv").read_text().splitlines() == ["method,Mvf/s", "lbs,250.0"]


class _FakeClock:
    """perf_counter that advances by scripted durations at each call to the timed function."""

    def __init__(self, durations):
        self.durations = list(durations)
        self.now = 0.0
        self.calls = 0

    def perf_counter(self):
        return self.now

    def work(self):
        self.now += self.durations[self.calls]
        self.calls += 1


def test_median_time_runs_warmups_then_repeats_and_returns_the_median(monkeypatch):
    # warmup sample 100 s must not count; the median of (3, 1, 2, 50, 4) is 3.
    clock = _FakeClock([100.0, 3.0, 1.0, 2.0, 50.0, 4.0])
    monkeypatch.setattr(bench.time, "perf_counter", clock.perf_counter)
    assert median_time(clock.work, repeat=5, warmup=1) == 3.0
    assert clock.calls == 6


def test_median_time_keeps_sampling_until_min_time_is_spent(monkeypatch):
    clock = _FakeClock([0.0] + [0.1] * 100)
    monkeypatch.setattr(bench.time, "perf_counter", clock.perf_counter)
    assert median_time(clock.work, repeat=3, warmup=1, min_time=1.0) == pytest.approx(0.1)
    # 10 samples of 0.1 s reach 1.0 s (float sums may need an 11th); never fewer than that.
    assert clock.calls - 1 in (10, 11)

"""Benchmark harness behind `animkit bench`.

Each suite is a module ``animkit.bench.<name>`` with a function
``run(*, data_dir: Path, quick: bool, report: Report) -> None`` that times animkit beside its
anchors *in the same process* and adds ``Table``s (and optionally plots) to the report. Timings
are medians of repeated runs (the machine is noisy); ratios against an anchor timed in the same
run are what a reader should compare, never absolute wall-clock figures from another day.
"""

import csv
import dataclasses
import io
import os
import platform
import statistics
import time
from pathlib import Path

from animkit.atomic import atomic_write

#: suite name → module that implements it, in the order `animkit bench all` runs them.
SUITES = {
    "math": "animkit.bench.math",
    "skin": "animkit.bench.skin",
    "codec": "animkit.bench.codec",
    "usd": "animkit.bench.usd",
    "render": "animkit.bench.render",
    "parallel": "animkit.bench.parallel",
}


def machine_description():
    """CPU model and core count (platform.processor() is empty on Linux, /proc/cpuinfo is not)."""
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return f"{platform.machine()}, {cpu or 'unknown CPU'}, {os.cpu_count()} cores"


def median_time(fn, *, repeat=5, min_time=0.0, warmup=1):
    """Median wall time of ``fn()`` in seconds over ``repeat`` runs (after ``warmup`` runs).

    With ``min_time`` > 0, keeps repeating until that much total time has been spent, so that
    fast functions are not judged on a single noisy sample.
    """
    for _ in range(warmup):
        fn()
    samples = []
    spent = 0.0
    while len(samples) < repeat or spent < min_time:
        start = time.perf_counter()
        fn()
        elapsed = time.perf_counter() - start
        samples.append(elapsed)
        spent += elapsed
        if len(samples) >= 1000:
            break
    return statistics.median(samples)


def interleaved_medians(fns, rounds, *, warmup=1):
    """Median wall time in seconds of each of ``fns``, run in turn ``rounds`` times (after
    ``warmup`` runs of each). Timing one function's repeats and then the other's lets a swing
    of the shared machine's load fall on one side only; interleaving makes it hit all alike."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    samples = [[] for _ in fns]
    for _ in range(rounds):
        for fn, out in zip(fns, samples):
            start = time.perf_counter()
            fn()
            out.append(time.perf_counter() - start)
    return [statistics.median(s) for s in samples]


@dataclasses.dataclass
class Table:
    """One result table: a title, column names, rows of values, and notes printed under it."""

    title: str
    columns: list
    rows: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)

    def add(self, *values):
        if len(values) != len(self.columns):
            raise ValueError(f"table {self.title!r}: {len(values)} values for {len(self.columns)} columns")
        self.rows.append(list(values))

    def markdown(self):
        def cell(v):
            if isinstance(v, float):
                if v == 0 or 1e-3 <= abs(v) < 1e5:
                    return f"{v:.4g}"
                return f"{v:.3e}"
            return str(v)

        lines = [f"### {self.title}", "", "| " + " | ".join(self.columns) + " |"]
        lines.append("|" + "|".join("---" for _ in self.columns) + "|")
        lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in self.rows]
        lines += [""] + [f"- {n}" for n in self.notes]
        return "\n".join(lines).rstrip() + "\n"

    def csv(self):
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(self.columns)
        writer.writerows(self.rows)
        return buf.getvalue()


@dataclasses.dataclass
class Report:
    """Tables and plot files of one `animkit bench` run, written as markdown + CSV + PNG."""

    out_dir: Path | None = None
    tables: list = dataclasses.field(default_factory=list)
    plots: list = dataclasses.field(default_factory=list)

    def add(self, table: Table):
        self.tables.append(table)
        return table

    def plot_path(self, name):
        """Where a suite should save a PNG plot (None when no report folder was asked for)."""
        if self.out_dir is None:
            return None
        path = Path(self.out_dir) / f"{name}.png"
        self.plots.append(path)
        return path

    def markdown(self):
        head = [
            "# animkit benchmark report",
            "",
            f"Machine: {machine_description()}, Python {platform.python_version()}, "
            f"{platform.system()} {platform.release()}",
            "",
        ]
        body = [t.markdown() for t in self.tables]
        pics = [f"![{p.stem}]({p.name})\n" for p in self.plots if p.exists()]
        return "\n".join(head + body + pics)

    def write(self):
        if self.out_dir is None:
            return
        out = Path(self.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        files = {"report.md": self.markdown()}
        for i, table in enumerate(self.tables):
            slug = "".join(c if c.isalnum() else "_" for c in table.title.lower()).strip("_")
            files[f"{i:02d}_{slug[:60]}.csv"] = table.csv()
        for name, text in files.items():
            with atomic_write(out / name, "w") as handle:
                handle.write(text)

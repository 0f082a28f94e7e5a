"""PNG plots for benchmark reports: one marker series per method, e.g. ratio against error.

Suites call ``scatter_table(report, name, table, x=..., y=..., group=...)`` after filling a
``Table``; the plot lands beside report.md (nothing happens without a report folder). matplotlib
comes from the ``bench`` extra and is imported only when a plot is drawn. No pyplot: a bare
``Figure`` keeps no global state, so suites cannot disturb each other's plots.
"""

import math
import textwrap

from animkit.atomic import atomic_path
from animkit.errors import InputError, require

_MARKERS = "osD^v<>ph*"


def _finite_pair(x, y, logx, logy):
    try:
        x, y = float(x), float(y)
    except (TypeError, ValueError):
        return None
    if not (math.isfinite(x) and math.isfinite(y)):
        return None
    if (logx and x <= 0) or (logy and y <= 0):
        return None
    return x, y


def scatter(path, series, *, xlabel, ylabel, title, logx=False, logy=False, lines=False, note=None):
    """Write a PNG of ``series``: label → list of (x, y) points, one marker style per label.

    Points that cannot be drawn (non-numeric, non-finite, or ≤ 0 on a log axis) are left out and
    counted in the caption, so a reader knows the plot is not the whole table. With
    ``lines=True`` each series is joined in order of x. Returns the number of points drawn.
    """
    figure_module = require("matplotlib.figure", feature="benchmark plots", extra="bench")
    figure = figure_module.Figure(figsize=(6.4, 4.4), dpi=110, layout="constrained")
    axes = figure.add_subplot()
    drawn = skipped = 0
    for k, (label, points) in enumerate(series.items()):
        kept = [p for p in (_finite_pair(x, y, logx, logy) for x, y in points) if p is not None]
        skipped += len(points) - len(kept)
        if not kept:
            continue
        if lines:
            kept.sort()
        xs, ys = zip(*kept)
        axes.plot(xs, ys, marker=_MARKERS[k % len(_MARKERS)], linestyle="-" if lines else "none",
                  label=str(label), alpha=0.85)
        drawn += len(kept)
    axes.set_xscale("log" if logx else "linear")
    axes.set_yscale("log" if logy else "linear")
    axes.set_xlabel(xlabel)
    axes.set_ylabel(ylabel)
    # Table titles run long; wrap instead of letting the figure clip them.
    axes.set_title("\n".join(textwrap.wrap(str(title), 70)), fontsize="medium")
    axes.grid(True, which="both", alpha=0.3)
    if drawn:
        axes.legend(fontsize="small")
    caption = [note] if note else []
    if skipped:
        caption.append(f"{skipped} point(s) not drawn (non-finite{', or <= 0 on a log axis' if logx or logy else ''})")
    if caption:
        figure.supxlabel("; ".join(caption), fontsize="small")
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png")
    return drawn


def scatter_table(report, name, table, *, x, y, group=None, logx=False, logy=False, lines=False, note=None):
    """Plot columns ``x`` against ``y`` of ``table`` into the report as ``name``.png.

    ``group`` names the column whose value picks the series (e.g. "method"); without it the whole
    table is one series. Returns the plot's path, or None when the report has no folder.
    """
    columns = list(table.columns)
    for role, column in (("x", x), ("y", y), ("group", group)):
        if column is not None and column not in columns:
            raise InputError(f"scatter_table {name!r}: {role} column {column!r} is not in table "
                             f"{table.title!r} (columns: {', '.join(map(str, columns))})")
    path = report.plot_path(name)
    if path is None:
        return None
    # Suites plot before Report.write() creates the folder.
    path.parent.mkdir(parents=True, exist_ok=True)
    xi, yi = columns.index(x), columns.index(y)
    gi = columns.index(group) if group is not None else None
    series = {}
    for row in table.rows:
        label = row[gi] if gi is not None else table.title
        series.setdefault(label, []).append((row[xi], row[yi]))
    scatter(path, series, xlabel=x, ylabel=y, title=table.title, logx=logx, logy=logy, lines=lines, note=note)
    return path

"""`animkit encode` with several inputs, an output folder, --workers N or --scheduler ADDRESS.

Not a command of its own: the encode command calls ``run_encode_many`` when it is given more than
one input (or a glob of .npz files), a folder as output, or a worker count / scheduler.
"""

from pathlib import Path

import click

from animkit_cli.common import progressbar

#: Options of `animkit encode` whose None means "the codec's default" (not passed on).
DEFAULTED = ("bits", "max_error", "level")


def run_encode_many(inputs, output, *, workers=1, scheduler=None, quiet=False, **codec_options):
    """Encode ``inputs`` (paths or globs) into the folder ``output``; returns the exit status.

    0 when every input was encoded, 1 when any failed (each failure is named in the summary).
    A user's mistake that stops the whole run (no input matches, a bad option, Dask missing for
    --scheduler) raises animkit's errors, which the encode command turns into exit status 2.
    """
    from animkit.cache import parallel

    options = {k: v for k, v in codec_options.items() if not (k in DEFAULTED and v is None)}
    expanded = parallel.expand_inputs(inputs)
    output = Path(output)
    where = f"the Dask scheduler at {scheduler}" if scheduler else f"{workers} local worker(s)"
    if len(expanded) == 1 and output.suffix.lower() == ".akc" and not output.is_dir():
        # One input to one file (`-o shot.akc --workers 4`): its groups in parallel.
        if not quiet:
            click.echo(f"encoding {expanded[0]} into {output} on {where}", err=True)
        summary = parallel.encode_many(expanded, output, client=scheduler, workers=workers, **options)
    else:
        output.mkdir(parents=True, exist_ok=True)
        if not quiet:
            click.echo(f"encoding {len(expanded)} input(s) into {output} on {where}", err=True)
        with progressbar(len(expanded), "encoding", quiet=quiet) as bar:
            summary = parallel.encode_many(expanded, output, client=scheduler, workers=workers,
                                           progress=bar.update, **options)
    click.echo(summary_table(summary))
    return 0 if summary.all_ok else 1


def summary_table(summary):
    """One line per input (status, output, frames, sizes, ratio, time, message) and a total."""
    rows = [("status", "input", "output", "frames", "vertices", "raw MB", "file MB", "ratio", "seconds")]
    for r in summary.results:
        if r.ok:
            rows.append(("ok", r.input, r.output, str(r.frames), str(r.vertices), f"{r.raw_bytes / 1e6:.2f}",
                         f"{r.file_bytes / 1e6:.3f}", f"{r.ratio:.2f}", f"{r.seconds:.2f}"))
        else:
            rows.append(("FAILED", r.input, "-", "-", "-", "-", "-", "-", f"{r.seconds:.2f}"))
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    for r in summary.failed:
        lines.append(f"FAILED {r.input}: {r.message}")
    raw = sum(r.raw_bytes for r in summary.succeeded)
    written = sum(r.file_bytes for r in summary.succeeded)
    total = f"{len(summary.succeeded)} succeeded, {len(summary.failed)} failed in {summary.seconds:.1f} s"
    if written:
        total += f"; {raw / 1e6:.1f} MB of float32 in {written / 1e6:.2f} MB (ratio {raw / written:.2f})"
    lines.append(total)
    return "\n".join(lines)

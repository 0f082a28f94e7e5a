"""`animkit bench [SUITE...]`: time animkit against its anchors in the same run, write a report."""

import importlib
from pathlib import Path

import click

from animkit_cli.common import reports_errors


@click.command()
@click.argument("suites", nargs=-1)
@click.option("--data", "data_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("../shared/data"), show_default=True,
              help="Folder of the shared real data (caches/, usd/, render/).")
@click.option("--report", "report_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="Write report.md, CSV tables and PNG plots here.")
@click.option("--quick", is_flag=True, help="Fewer repeats and smaller inputs (a smoke run).")
@reports_errors
def bench(suites, data_dir, report_dir, quick):
    """Run benchmark SUITES (math, skin, codec, usd, render, parallel, all; default all)."""
    from animkit.bench import SUITES, Report

    names = list(suites) or ["all"]
    if "all" in names:
        names = list(SUITES)
    unknown = [n for n in names if n not in SUITES]
    if unknown:
        raise click.UsageError(f"unknown suite(s) {', '.join(unknown)}; choose from {', '.join(SUITES)}, all")
    report = Report(out_dir=report_dir)
    for name in names:
        click.echo(f"== bench {name}", err=True)
        module = importlib.import_module(SUITES[name])
        before = len(report.tables)
        module.run(data_dir=data_dir, quick=quick, report=report)
        for table in report.tables[before:]:
            click.echo(table.markdown())
    report.write()
    if report_dir is not None:
        click.echo(f"report written to {report_dir / 'report.md'}", err=True)

"""`animkit demo [--out DIR]`: evaluate the built-in arm with LBS, DQS and CoR, cache, render."""

from pathlib import Path

import click

from animkit_cli.common import progressbar, reports_errors


@click.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("animkit-demo"), show_default=True,
              help="Folder for the caches, comparison.png/.gif and summary.md/.csv.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@reports_errors
def demo(out_dir, quiet):
    """Skin a built-in arm three ways (elbow bent 120°, wrist twisted 180°), compress each
    result, decode it, render the methods side by side and print one table of figures."""
    from animkit.demo import demo_scene, demo_units, run_demo

    scene = demo_scene()
    with progressbar(demo_units(scene.frame_times().shape[0]), "animkit demo", quiet=quiet) as bar:
        result = run_demo(out_dir, progress=bar.update, scene=scene)
    click.echo(result.table.markdown())
    for name in sorted(result.outputs):
        click.echo(f"wrote {result.outputs[name]}")
    click.echo(f"done in {result.seconds:.1f} s")

"""`animkit render INPUT -o OUT.png|OUT.gif`: preview a mesh, a sequence, a cache or a USD stage."""

from pathlib import Path

import click

from animkit_cli.common import UserError, parse_frames, parse_size, progressbar, reports_errors

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")


def _load(path, frames):
    """(positions (F, V, 3) float32, faces) of the frames asked for, decoding only those."""
    import numpy as np

    suffix = path.suffix.lower()
    if suffix == ".akc":
        from animkit.cache import CacheReader

        with CacheReader(path) as reader:
            selected = range(len(reader))[frames] if frames is not None else range(len(reader))
            if len(selected) == 0:
                raise UserError(f"--frames: selects no frame of the {len(reader)} in {path}")
            return reader[frames if frames is not None else slice(None)], reader.faces
    if suffix in USD_SUFFIXES:
        try:
            from animkit.io import usd
        except ImportError as exc:
            raise UserError(f"{path}: reading USD needs usd-core (pip install usd-core): {exc}") from None
        scene = usd.load(path)
        codes = usd.time_codes(scene)
        if len(codes) == 0:
            codes = np.zeros(1)
        if frames is not None:
            codes = codes[frames]
            if len(codes) == 0:
                raise UserError("--frames: selects no time code of the stage")
        baked = usd.bake(path, times=codes)
        # All meshes in one: positions side by side, faces offset by the vertices before them.
        parts, faces, offset = [], [], 0
        for m in scene.meshes:
            parts.append(baked[m.path])
            faces.append(m.faces + offset)
            offset += m.vertex_count
        if not parts:
            raise UserError(f"{path}: the stage has no meshes")
        return np.concatenate(parts, axis=1), np.concatenate(faces)
    if suffix == ".npz":
        from animkit.io.meshes import load_sequence

        seq = load_sequence(path)
        positions = seq["positions"] if frames is None else seq["positions"][frames]
        if len(positions) == 0:
            raise UserError(f"--frames: selects no frame of the {len(seq['positions'])} in {path}")
        return positions, seq["faces"]
    from animkit.io.meshes import load_mesh

    if frames is not None:
        raise UserError(f"--frames: {path} holds a single mesh")
    vertices, faces = load_mesh(path)
    return vertices[None], faces


@click.command()
@click.argument("input_path", metavar="INPUT", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="OUT.png (one image) or OUT.gif (an animation).")
@click.option("--frames", default=None, help="A:B (end exclusive) or N: the frames to render.")
@click.option("--shading", type=click.Choice(["pixel", "vertex", "flat"]), default="pixel", show_default=True)
@click.option("--model", type=click.Choice(["gooch", "lambert"]), default="gooch", show_default=True)
@click.option("--size", default="512x512", show_default=True, help="WxH in pixels.")
@click.option("--turntable", type=click.IntRange(0, 3600), default=0,
              help="Circle the camera in N views (one frame) or once every N frames.")
@click.option("--lights", type=click.Choice(["default", "key", "headlight"]), default="default",
              show_default=True, help="default: key, fill and rim point lights scaled to the mesh.")
@click.option("--fps", type=click.FloatRange(0.1, 100), default=24.0, show_default=True, help="GIF frame rate.")
@click.option("--threads", type=click.IntRange(1, 64), default=None,
              help="Threads drawing bands of each image (default: one per core, at most 2).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@reports_errors
def render(input_path, output, frames, shading, model, size, turntable, lights, fps, threads, quiet):
    """Render INPUT (.obj, .ply, .npz, .akc or USD) to a PNG or an animated GIF."""
    from animkit.render.image import write_gif, write_png
    from animkit.render.preview import render_preview

    suffix = output.suffix.lower()
    if suffix not in (".png", ".gif"):
        raise UserError(f"-o: expected a .png or .gif file name, got {output}")
    width, height = parse_size(size)
    positions, faces = _load(input_path, parse_frames(frames))
    count = turntable if (turntable and len(positions) == 1) else len(positions)
    if suffix == ".png" and count > 1:
        raise UserError(f"-o {output}: a PNG holds one image but {count} were asked for; write a .gif")
    with progressbar(count, "rendering", quiet=quiet) as bar:
        images = render_preview(positions, faces, width=width, height=height, shading=shading, model=model,
                                lights=lights, turntable=turntable, threads=threads, progress=bar.update)
    if suffix == ".png":
        write_png(output, images[0])
    else:
        write_gif(output, images, fps)
    if not quiet:
        click.echo(f"wrote {output} ({count} image{'s' if count > 1 else ''}, {width}x{height})", err=True)

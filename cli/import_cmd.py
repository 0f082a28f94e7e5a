"""`animkit import INPUT.usd -o OUT.akc`: bake a USD stage with animkit's skinning and encode it."""

from pathlib import Path

import click

from animkit_cli.common import UserError, parse_frames, progressbar, reports_errors


def _outputs(out, meshes):
    """Output path per mesh: OUT itself for one mesh, OUT_<name>.akc beside it for several."""
    if len(meshes) == 1:
        return {meshes[0].path: out}
    stem = out.with_suffix("") if out.suffix == ".akc" else out
    names = {}
    for m in meshes:
        name = m.path.rstrip("/").split("/")[-1]
        if sum(1 for o in meshes if o.path.split("/")[-1] == name) > 1:
            name = m.path.strip("/").replace("/", "_")  # same leaf name twice: use the whole path
        names[m.path] = stem.parent / f"{stem.name}_{name}.akc"
    return names


@click.command("import")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="OUT.akc. With several meshes (and no --mesh) each goes to OUT_<mesh name>.akc beside it.")
@click.option("--method", type=click.Choice(["lbs", "dqs", "cor"]), default=None,
              help="Skinning method (default: each mesh's own primvars:skel:skinningMethod).")
@click.option("--frames", default=None, metavar="A:B",
              help="Frames to bake, as indices into the stage's time codes (0 = startTimeCode; B exclusive).")
@click.option("--mesh", "mesh_path", default=None, metavar="PRIM_PATH", help="Only this mesh (a prim path).")
@click.option("--bits", type=click.IntRange(1, 16), default=16, show_default=True, help="Quantization grid bits.")
@click.option("--max-error", type=float, default=None, help="Pick the fewest bits whose error bound meets this (scene units).")
@click.option("--keyframe-interval", type=click.IntRange(min=0), default=32, show_default=True,
              help="Frames per independent group (0 = one group).")
@click.option("--level", type=click.IntRange(1, 22), default=None, help="zstd level (default: the codec's).")
@click.option("--normals/--no-normals", default=False, show_default=True,
              help="Store the skinned per-point normals (otherwise readers recompute them).")
@click.option("--uvs/--no-uvs", default=True, show_default=True, help="Store per-point UVs (primvars:st).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@reports_errors
def import_(input_path, out, method, frames, mesh_path, bits, max_error, keyframe_interval, level,
            normals, uvs, quiet):
    """Bake INPUT (a UsdSkel rig or a point-cache USD: .usd/.usda/.usdc/.usdz) in world space,
    y up, with animkit's own blend shapes and skinning, and encode each mesh into an .akc cache.

    One .akc per mesh (the format stores one fixed connectivity): with one mesh, or --mesh,
    the cache is OUT; with several, OUT_<mesh name>.akc beside OUT (OUT_<whole_prim_path>.akc
    when two meshes share a name).

    \b
    Examples:
      animkit import CesiumMan.usdz -o cesium.akc --method dqs
      animkit import skel_lbs.usda -o arm.akc --frames 0:10 --bits 14
      animkit import skel_lbs.usda -o arm.akc --mesh /Root/MeshWithNormals --normals
    """
    from animkit import cache
    from animkit.io import usd
    from animkit.scene import VERTEX, evaluate

    scene = usd.load(input_path)
    meshes = [scene.mesh(mesh_path)] if mesh_path else list(scene.meshes)
    if not meshes:
        raise UserError(f"{input_path}: the stage has no Mesh prims")
    codes = usd.time_codes(scene)
    picked = codes[parse_frames(frames)] if frames else codes
    if picked.size == 0:
        raise UserError(f"--frames {frames}: selects none of the {codes.size} frames ({codes[0]:g}..{codes[-1]:g})")
    seconds = picked / scene.frames_per_second
    targets = _outputs(out, meshes)
    options = {} if level is None else {"level": level}
    with progressbar(len(meshes) * (1 + picked.size), "import", quiet=quiet) as bar:
        for mesh in meshes:
            result = evaluate(scene, mesh, seconds, method=method, normals=normals)
            points, mesh_normals = result if normals else (result, None)
            bar.update(1)
            if mesh_normals is not None and mesh.normals_interpolation != VERTEX:
                click.echo(f"note: {mesh.path}: face-varying normals cannot be stored per point; skipped", err=True)
                mesh_normals = None
            stats = cache.encode(
                targets[mesh.path], points, mesh.faces, bits=bits, max_error=max_error,
                keyframe_interval=keyframe_interval, normals=mesh_normals,
                uvs=mesh.uvs if uvs and mesh.uvs is not None and mesh.uvs_interpolation == VERTEX else None,
                progress=bar.update, **options,
            )
            click.echo(
                f"{targets[mesh.path]}: {mesh.path}, {points.shape[0]} frames × {points.shape[1]} points, "
                f"{stats.bits} bits, error bound {stats.error_bound:.3g}, ratio {stats.ratio:.2f} "
                f"({stats.file_bytes} bytes)"
            )

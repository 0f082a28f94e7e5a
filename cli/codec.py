"""`animkit encode | decode | info`: vertex caches to and from .akc files."""

import json
import time
from pathlib import Path

import click

from animkit_cli.common import UserError, parse_frames, progressbar, reports_errors

USD_SUFFIXES = (".usd", ".usda", ".usdc")


@click.command()
@click.argument("inputs", metavar="INPUT...", nargs=-1, required=True)
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="The .akc file to write, or a folder for several inputs.")
@click.option("--bits", type=click.IntRange(1, 16), default=None,
              help="Grid bits per coordinate (default 16).")
@click.option("--max-error", type=float, default=None,
              help="Instead of --bits: the fewest bits whose error bound is at most this (input units).")
@click.option("--keyframe-interval", type=click.IntRange(0, None), default=32, show_default=True,
              help="Frames per independently decodable group (0: one group).")
@click.option("--level", type=click.IntRange(1, 22), default=None,
              help="zstd level 1..22 (default 16; 9 encodes about twice as fast for ~3% larger files).")
@click.option("--normals/--no-normals", default=None,
              help="Store normals (the input's, or computed from the positions); default: when the input has them.")
@click.option("--uvs/--no-uvs", default=None, help="Store UVs; default: when the input has them.")
@click.option("--weld/--no-weld", default=True, show_default=True,
              help="Code once the vertices that are the same grid point in every frame (UV/normal seams; "
                   "a version 3.0 file when there are any). --no-weld always writes 2.0, for older readers.")
@click.option("--threads", type=click.IntRange(1, 64), default=None,
              help="Threads within the encode (groups, predictor scoring, streams); default: one per core, "
                   "at most 2. Same bytes either way.")
@click.option("--workers", type=click.IntRange(1, 256), default=1, show_default=True,
              help="Encode groups and files in this many local processes (same bytes either way).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Send the work to a running Dask cluster (needs animkit[dask]).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@reports_errors
def encode(inputs, output, bits, max_error, keyframe_interval, level, normals, uvs, weld, threads, workers,
           scheduler, quiet):
    """Compress vertex sequences (.npz with positions and faces, or an OBJ/PLY glob) to .akc.

    One INPUT and an .akc OUTPUT encode in this process; several inputs (or a glob of .npz files),
    a folder OUTPUT, --workers or --scheduler hand the work to animkit.cache.parallel.
    """
    if bits is not None and max_error is not None:
        raise UserError("--bits and --max-error exclude each other; give one")
    if len(inputs) > 1 or output.is_dir() or workers > 1 or scheduler or _npz_glob(inputs[0]):
        from animkit_cli.encode_many import run_encode_many

        status = run_encode_many(list(inputs), output, workers=workers, scheduler=scheduler, quiet=quiet,
                                 bits=bits, max_error=max_error, keyframe_interval=keyframe_interval,
                                 level=level, normals=normals, uvs=uvs, weld=weld, threads=threads)
        raise SystemExit(status)
    _encode_one(inputs[0], output, bits, max_error, keyframe_interval, level, normals, uvs, weld, threads, quiet)


def _npz_glob(text):
    import glob

    return glob.has_magic(text) and text.lower().endswith(".npz")


def _encode_one(input_path, output, bits, max_error, keyframe_interval, level, normals, uvs, weld, threads, quiet):
    import numpy as np

    from animkit import cache
    from animkit.cache.codec import DEFAULT_LEVEL
    from animkit.cache.parallel import stored_attributes
    from animkit.io.meshes import load_sequence

    if output.suffix.lower() != ".akc":
        raise UserError(f"-o {output}: expected an .akc file name (or an existing folder for several inputs)")
    seq = load_sequence(input_path)
    positions, faces = seq["positions"], seq["faces"]
    # One rule for which normals/UVs to store, shared with the many-input path.
    stored_normals, stored_uvs = stored_attributes(seq, normals, uvs, str(input_path))
    start = time.perf_counter()
    with progressbar(positions.shape[0], "encoding", quiet=quiet) as bar:
        stats = cache.encode(output, positions, faces, bits=16 if bits is None else bits,
                             max_error=max_error, keyframe_interval=keyframe_interval,
                             level=DEFAULT_LEVEL if level is None else level, normals=stored_normals,
                             uvs=stored_uvs, weld=weld, threads=threads, progress=bar.update)
    seconds = time.perf_counter() - start
    measured = float(np.abs(cache.decode(output).astype(np.float64) - positions).max())
    mb = positions.shape[0] * positions.shape[1] * 12 / 1e6
    click.echo(f"wrote {output}: {stats.file_bytes} bytes, ratio {stats.ratio:.2f} (raw float32 / file), "
               f"{stats.bits} bits")
    click.echo(f"error bound {stats.error_bound:.6g}, measured max error {measured:.6g}")
    click.echo(f"{positions.shape[0]} frames x {positions.shape[1]} vertices in {seconds:.2f} s "
               f"({mb / seconds:.1f} MB/s of float32)")


@click.command()
@click.argument("input_path", metavar="IN.akc", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="OUT.npz (positions, faces[, normals, uvs]) or OUT.usd/.usda/.usdc.")
@click.option("--frames", default=None, help="Frames A:B (B exclusive) or N; default all.")
@click.option("--threads", type=click.IntRange(1, 64), default=None,
              help="Threads per group (its frames split between them); default: one per core, at most 2. "
                   "Same frames either way.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@reports_errors
def decode(input_path, output, frames, threads, quiet):
    """Decode an .akc cache to .npz (or to a USD point cache)."""
    import numpy as np

    from animkit.atomic import atomic_write
    from animkit.cache import CacheReader

    wanted = parse_frames(frames)
    suffix = output.suffix.lower()
    if suffix not in (".npz",) + USD_SUFFIXES:
        raise UserError(f"-o {output}: expected an .npz, .usd, .usda or .usdc file name")
    with CacheReader(input_path, threads=threads) as reader:
        index = np.arange(len(reader))[wanted if wanted is not None else slice(None)]
        if index.size == 0:
            raise UserError(f"--frames {frames}: selects no frame of the {len(reader)} in {input_path}")
        parts = []
        with progressbar(index.size, "decoding", quiet=quiet) as bar:
            for first, count in reader.group_ranges():
                chunk = index[(index >= first) & (index < first + count)]
                if chunk.size:
                    parts.append(reader.read(chunk))
                    bar.update(chunk.size)
        positions = np.concatenate(parts)
        normals = reader.normals(index) if reader.has_normals else None
        faces, uvs = reader.faces, reader.uvs
    if suffix == ".npz":
        arrays = {"positions": positions, "faces": faces, "frames": index}
        if normals is not None:
            arrays["normals"] = normals
        if uvs is not None:
            arrays["uvs"] = uvs
        with atomic_write(output) as handle:
            np.savez(handle, **arrays)
    else:
        try:
            from animkit.io.usd import write_point_cache
        except ImportError as exc:
            raise UserError(f"-o {output}: USD output is not available ({exc})") from None
        # The cache stores no frame rate: frame i is written at USD time code i.
        write_point_cache(output, {"mesh": positions}, index / 24.0, faces=faces,
                          normals=None if normals is None else {"mesh": normals}, frames_per_second=24.0)
    click.echo(f"wrote {output}: {index.size} frames x {positions.shape[1]} vertices")


@click.command()
@click.argument("input_path", metavar="IN.akc", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the info as JSON.")
@click.option("--groups/--no-groups", default=True, show_default=True, help="List every group.")
@reports_errors
def info(input_path, as_json, groups):
    """Header, sizes per part, groups, bits, error bound and ratio of an .akc file (no decoding)."""
    from animkit.cache import CacheReader

    with CacheReader(input_path) as reader:
        data = reader.info(groups=groups)
    if as_json:
        click.echo(json.dumps(data, indent=2))
        return
    click.echo(f"{data['path']}: akc version {data['version']}")
    click.echo(f"  frames {data['frames']}, vertices {data['vertices']}, triangles {data['triangles']}, "
               f"keyframe interval {data['keyframe_interval'] or 'all'} ({data['group_count']} groups)")
    if data["weld"]:
        click.echo(f"  welded: positions of {data['weld']['coded_vertices']} representatives stored, "
                   f"{data['weld']['duplicates']} duplicate vertices decoded from them")
    click.echo(f"  grid {data['bits']} bits, step {data['grid_step']:.6g}, bbox {data['bbox_lo']} .. {data['bbox_hi']}")
    click.echo(f"  error bound {data['error_bound']:.6g} per coordinate "
               f"({data['error_bound_relative']:.3g} of the bbox diagonal)")
    click.echo(f"  normals {'stored, %d bits' % data['normal_bits'] if data['normals'] else 'recomputed'}, "
               f"uvs {'stored' if data['uvs'] else 'none'}")
    click.echo(f"  {data['file_bytes']} bytes, raw float32 {data['raw_float32_bytes']} bytes, ratio {data['ratio']:.2f}")
    click.echo("  sizes: " + ", ".join(f"{k} {v}" for k, v in data["sizes"].items()))
    for g in data.get("groups", []):
        motion = ", ".join(g.get("motion", [])) or "-"
        click.echo(f"  group frames {g['first_frame']}..{g['first_frame'] + g['frames'] - 1}: {g['bytes']} bytes, "
                   f"keyframe {'/'.join(g.get('keyframe', []))}, motion x/y/z {motion}")

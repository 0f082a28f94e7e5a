"""The demo pipeline: skin the built-in rig three ways, cache each result, measure, picture.

``run_demo(out_dir)`` is what ``animkit demo`` calls. For each skinning method (LBS, DQS, CoR)
it evaluates every frame of the rig's clip (``animkit.scene.evaluate``: blend shapes first,
then skinning), times it, measures the enclosed volume at the most twisted frame against the
same frame before skinning, encodes the frames into ``<method>.akc``, decodes them again and
measures the largest error against what was encoded. Then it draws the decoded frames side by
side (``comparison.png`` of the most twisted frame, ``comparison.gif`` of the clip) and returns
the figures as one table, also written as ``summary.md`` and ``summary.csv``. Every file
appears atomically.
"""

import dataclasses
import time
from pathlib import Path

import numpy as np

from animkit import cache
from animkit.anim.blendshapes import apply_blend_shapes
from animkit.anim.cor import centers_of_rotation
from animkit.anim.synthetic import closed_mesh_volume
from animkit.atomic import atomic_write
from animkit.bench import Table, median_time
from animkit.demo import picture
from animkit.demo.rig import BEND_DEG, TWIST_DEG, demo_scene, twist_angles
from animkit.errors import InputError
from animkit.math.mesh import bounding_box
from animkit.scene import evaluate

METHODS = ("LBS", "DQS", "CoR")
#: Every GIF_EVERY-th frame goes into the GIF (the PNG always shows the most twisted frame).
GIF_EVERY = 2
SKIN_REPEATS = 2
# Progress units of each step of one method, roughly in proportion to its time (one rendered
# panel is one unit), so that the bar moves evenly.
_STEP_UNITS = {"skin": 8, "encode": 24, "decode": 8}

COLUMNS = [
    "method", "skin ms", "volume change at twist %", "cache ratio",
    "error bound", "measured error", "encode MB/s", "decode MB/s",
]


@dataclasses.dataclass(frozen=True)
class MethodResult:
    """Figures of one skinning method; errors are max per-coordinate, in the rig's units."""

    method: str
    skin_seconds: float
    precompute_seconds: float
    volume_change: float      # (V_skinned − V_unskinned) / V_unskinned at the twist frame
    cache_path: Path
    cache_ratio: float        # raw float32 bytes / file bytes
    error_bound: float
    measured_error: float
    encode_mb_s: float
    decode_mb_s: float


@dataclasses.dataclass(frozen=True)
class DemoResult:
    methods: tuple
    twist_frame: int
    frames: int
    vertices: int
    table: Table
    outputs: dict             # name → Path of every file written
    seconds: float


def demo_units(frames):
    """Progress units ``run_demo`` reports for a clip of ``frames`` frames (for a progress bar)."""
    gif_frames = len(range(0, frames, GIF_EVERY))
    return len(METHODS) * sum(_STEP_UNITS.values()) + picture.render_units(len(METHODS), gif_frames)


def run_demo(out_dir, *, progress=None, scene=None):
    """Run the demo into the folder ``out_dir`` (created if needed); return a DemoResult.

    ``scene`` defaults to the built-in arm (``demo_scene()``); its first mesh is evaluated.
    """
    started = time.perf_counter()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"out_dir: {str(out)!r} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    tick = progress or (lambda n: None)
    scene = scene or demo_scene()
    mesh = scene.meshes[0]
    times = scene.frame_times()
    frames = times.shape[0]

    twist_frame = int(np.argmax(twist_angles(scene.rigs[mesh.rig].clip, times)))
    # The same frame before skinning: the rest shape with that frame's blend-shape weights.
    unskinned = apply_blend_shapes(
        mesh.points, mesh.blend_shapes, scene.blend_shape_weights(mesh, times[twist_frame:twist_frame + 1])
    )[0]
    unskinned_volume = closed_mesh_volume(unskinned, mesh.faces)

    # CoR's precomputation, timed on its own; scene.evaluate then finds it memoized.
    t0 = time.perf_counter()
    centers_of_rotation(mesh.points, mesh.faces, mesh.skin.influences.indices, mesh.skin.influences.weights)
    cor_precompute = time.perf_counter() - t0

    results, decoded = [], {}
    raw_bytes = frames * mesh.vertex_count * 3 * 4
    for method in METHODS:
        def evaluate_all(method=method):
            return evaluate(scene, mesh, times, method=method.lower())

        positions = evaluate_all()
        seconds = median_time(evaluate_all, repeat=SKIN_REPEATS, warmup=0)
        tick(_STEP_UNITS["skin"])
        volume = closed_mesh_volume(positions[twist_frame], mesh.faces)

        path = out / f"{method.lower()}.akc"
        stats = cache.encode(path, positions, mesh.faces)
        tick(_STEP_UNITS["encode"])
        # Throughput: the faster of two decodes (the first one's result is the one measured).
        t0 = time.perf_counter()
        back = cache.decode(path)
        decode_seconds = time.perf_counter() - t0
        decode_seconds = min(decode_seconds, median_time(lambda: cache.decode(path), repeat=1, warmup=0))
        tick(_STEP_UNITS["decode"])
        results.append(MethodResult(
            method=method,
            skin_seconds=seconds,
            precompute_seconds=cor_precompute if method == "CoR" else 0.0,
            volume_change=float((volume - unskinned_volume) / unskinned_volume),
            cache_path=path,
            cache_ratio=stats.ratio,
            error_bound=float(stats.error_bound),
            measured_error=float(np.abs(back.astype(np.float64) - positions).max()),
            encode_mb_s=raw_bytes / 1e6 / stats.seconds,
            decode_mb_s=raw_bytes / 1e6 / decode_seconds,
        ))
        decoded[method] = back

    outputs = {f"{r.method.lower()}.akc": r.cache_path for r in results}
    details = {r.method: f"volume {100 * r.volume_change:+.1f}%" for r in results}
    outputs.update(picture.draw_comparison(
        out, mesh.faces, decoded, details, twist_frame=twist_frame, gif_every=GIF_EVERY,
        title=(f"frame {twist_frame}: elbow bent {BEND_DEG:.0f}°, wrist twisted {TWIST_DEG:.0f}°;"
               " volume change against the same frame unskinned"),
        progress=tick,
    ))
    lo, hi = bounding_box(decoded[METHODS[0]])
    table = summary_table(results, twist_frame=twist_frame, frames=frames, vertices=mesh.vertex_count,
                          diagonal=float(np.linalg.norm(hi - lo)))
    for name, text in (("summary.md", table.markdown()), ("summary.csv", table.csv())):
        with atomic_write(out / name, "w") as handle:
            handle.write(text)
        outputs[name] = out / name
    return DemoResult(
        methods=tuple(results), twist_frame=twist_frame, frames=frames, vertices=mesh.vertex_count,
        table=table, outputs=outputs, seconds=time.perf_counter() - started,
    )


def summary_table(results, *, twist_frame, frames, vertices, diagonal):
    table = Table(f"animkit demo: {vertices} vertices x {frames} frames, three skinning methods", COLUMNS)
    for r in results:
        table.add(
            r.method, 1e3 * r.skin_seconds, 100 * r.volume_change, r.cache_ratio,
            r.error_bound, r.measured_error, r.encode_mb_s, r.decode_mb_s,
        )
    cor_pre = next((r.precompute_seconds for r in results if r.method == "CoR"), 0.0)
    table.notes += [
        f"skin ms: evaluating all {frames} frames (blend shape, then skinning; median of "
        f"{SKIN_REPEATS}); CoR's centers of rotation took {1e3 * cor_pre:.0f} ms once before "
        "(precomputed per rig, then memoized)",
        f"volume change: enclosed volume at frame {twist_frame} (the most twisted) against the "
        "same frame before skinning (blend shape applied), divergence theorem",
        "cache ratio: raw float32 bytes / .akc bytes (16-bit grid, default settings); errors: "
        f"largest per-coordinate difference, in the rig's units (the clip's bounding-box diagonal "
        f"is {diagonal:.2f})",
        "encode/decode MB/s: of raw float32 positions",
    ]
    return table

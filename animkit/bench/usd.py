"""`animkit bench usd`: animkit's USD load + bake against UsdSkel.BakeSkinning, per asset.

Both sides start from the file and end with every mesh's baked points of every time code of the
stage's range: animkit by ``usd.load`` + ``scene.evaluate`` (blend shapes, then its own
skinning), USD by opening a stage over the asset and running ``UsdSkel.BakeSkinning`` (which
writes the points into an in-memory layer; reading them back is not timed, which favours USD).
Medians of interleaved repeated runs in the same process; the error column is animkit's deviation from
USD's bake (max over frames and points, as a fraction of the bounding-box diagonal).

Besides the shared assets (``DATA/usd``), every run writes synthetic characters through pxr
(``usd.write_skinned_mesh``: a 35k-point tube with 4 influences per point and a 100-frame clip,
classic and dual-quaternion skinning, and a CesiumMan-sized tube authored as 10 meshes, the
per-mesh costs' worst case) into a temporary folder, so that the goal is measured on more than
CesiumMan. Both sides open the file cold in each run: for a big text (.usda) asset the
parse, paid by both, dominates and bounds the ratio. ``usd.bake`` reads a file that provably
composes to its own layer (no sublayers, composition arcs, value clips...: ``usd._Flat``) from
the layer's specs without composing a stage, and every other file through a stage, as ``load``.
"""

import tempfile
from pathlib import Path

import numpy as np

from animkit.bench import Table, interleaved_medians
from animkit.native import default_threads

#: The goal of issue 5: load + bake at least this many times faster than BakeSkinning for
#: assets with more than GOAL_MIN_POINTS points.
GOAL_SPEEDUP = 2.0
GOAL_MIN_POINTS = 1000


#: The synthetic character written for every run: animkit.anim.synthetic.joint_chain's tube
#: (35,042 points, 20 joints, 4 influences), its clip sampled at every one of SYNTHETIC_FRAMES
#: time codes at SYNTHETIC_FPS (its 2 s swing), once per skinning method UsdSkel stores.
SYNTHETIC_FRAMES = 100
SYNTHETIC_FPS = 50.0

#: The character in parts: joint_chain's tube of SYNTHETIC_PARTS_RINGS rings (3,458 points, about
#: CesiumMan's 3,273), cut into SYNTHETIC_PARTS bands of rings, one mesh each, on one skeleton
#: (3,904 points written: each seam's ring is in both its parts).
SYNTHETIC_PARTS = 10
SYNTHETIC_PARTS_RINGS = 72


def _assets(data_dir):
    folder = Path(data_dir) / "usd"
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.suffix in (".usd", ".usda", ".usdc", ".usdz"))


def _synthetic_assets(folder):
    """UsdSkel files authored through pxr into ``folder``, so that the goal is checked beyond
    CesiumMan (3,273 points in one mesh): a bigger character (LBS and DQS) and one as big as
    CesiumMan in several meshes."""
    from animkit.anim.synthetic import joint_chain
    from animkit.io import usd

    rig, clip = joint_chain()
    keyed = clip.sample(np.arange(SYNTHETIC_FRAMES) / SYNTHETIC_FPS)
    paths = [usd.write_skinned_mesh(Path(folder) / f"synthetic_chain_{method}.usdc", rig.points, rig.faces,
                                    rig.skeleton, rig.indices, rig.weights, keyed, method=method,
                                    frames_per_second=SYNTHETIC_FPS)
             for method in ("lbs", "dqs")]
    small, clip = joint_chain(rings=SYNTHETIC_PARTS_RINGS)
    keyed = clip.sample(np.arange(SYNTHETIC_FRAMES) / SYNTHETIC_FPS)
    # Bands of rings along the tube (faces in the order of their first point): neighbouring
    # parts share only the ring at their seam, which each part then holds a copy of.
    parts = np.array_split(np.argsort(small.faces.min(axis=1), kind="stable"), SYNTHETIC_PARTS)
    paths.append(usd.write_skinned_mesh(Path(folder) / f"synthetic_parts{SYNTHETIC_PARTS}_lbs.usdc", small.points,
                                        small.faces, small.skeleton, small.indices, small.weights, keyed,
                                        frames_per_second=SYNTHETIC_FPS, parts=parts))
    return paths


def _bake_scene(scene, seconds):
    from animkit.scene import evaluate_meshes

    return evaluate_meshes(scene, seconds)


def run(*, data_dir, quick, report):
    from animkit.io import usd

    table = report.add(Table(
        "USD: animkit load + bake vs UsdSkel.BakeSkinning",
        ["asset", "meshes", "points", "frames", "load ms", "bake ms", "load+bake ms",
         "BakeSkinning ms", "speed-up", "max err / diag"],
    ))
    shared = _assets(data_dir)
    if not shared:
        table.notes.append(f"no USD assets under {Path(data_dir) / 'usd'}: only the synthetic ones measured")
    misses = []
    with tempfile.TemporaryDirectory(prefix="animkit-bench-usd-") as folder:
        for path in shared + _synthetic_assets(folder):
            _measure(path, quick, table, misses)
    table.notes.append(
        "load+bake = usd.bake(path) end to end (open, read, evaluate; a file that composes to its own "
        "layer is read from its specs, without a stage); load = usd.load(path) (a stage, every field); "
        "BakeSkinning = open a stage over the asset + UsdSkel.BakeSkinning over the range, results left in USD's layer"
    )
    table.notes.append(
        "both sides open the file cold in every run (no stage or layer outlives a run); one warm-up "
        f"run each, then {'15 (3' if quick else '31 (7'} for > 1e6 point-frames) interleaved rounds, medians; "
        f"USD ran its skinning on {usd.usd_worker_threads()} worker threads (Work's limit), animkit on "
        f"{default_threads()} (animkit.native.default_threads(): its skinning kernels split vertex tiles between them "
        "for calls of >= 16k vertex-frames a thread; reading the file is single-threaded)"
    )
    table.notes.append(
        f"synthetic_chain_*: animkit.anim.synthetic.joint_chain ({SYNTHETIC_FRAMES} frames at "
        f"{SYNTHETIC_FPS:g} fps, every frame keyed), written by usd.write_skinned_mesh into a temporary folder; "
        f"synthetic_parts{SYNTHETIC_PARTS}_lbs: its {SYNTHETIC_PARTS_RINGS}-ring tube as {SYNTHETIC_PARTS} meshes on one skeleton"
    )
    table.notes.append(
        f"goal: speed-up ≥ {GOAL_SPEEDUP:g}× for assets with > {GOAL_MIN_POINTS} points: "
        + ("met" if not misses else "missed on " + ", ".join(misses))
    )


def _measure(path, quick, table, misses):
    """One row of ``table``: interleaved medians of animkit's load, bake and load + bake and of
    USD's BakeSkinning on ``path``, animkit's deviation from USD, and a miss of the goal."""
    from animkit.io import usd

    scene = usd.load(path)
    codes = usd.time_codes(scene)
    seconds = codes / scene.frames_per_second
    points = sum(m.vertex_count for m in scene.meshes)
    # Small assets take milliseconds a round, and on a shared machine a run descheduled for a
    # time slice (~20 ms) is several times slower: enough rounds that such runs stay a minority
    # of the median's samples, even with --quick. Big ones take 0.1-1 s a round, where a lost
    # slice matters little: fewer rounds give as stable a median there.
    small = points * codes.size < 1e6
    repeat = (15 if small else 3) if quick else (31 if small else 7)
    t_load, t_bake, t_total, t_usd = interleaved_medians([
        lambda: usd.load(path),
        lambda: _bake_scene(scene, seconds),
        lambda: usd.bake(path, codes),
        lambda: usd.usdskel_bake_stage(path, codes),
    ], repeat)
    ours = _bake_scene(scene, seconds)
    reference = usd.usdskel_bake(path, codes)
    err = 0.0
    for name, (ref, _, baked) in reference.items():
        flat = ref[baked].reshape(-1, 3)
        diag = float(np.linalg.norm(flat.max(0) - flat.min(0))) or 1.0
        err = max(err, float(np.abs(ours[name][baked] - ref[baked]).max()) / diag)
    speedup = t_usd / t_total
    table.add(path.name, len(scene.meshes), points, codes.size, 1e3 * t_load, 1e3 * t_bake,
              1e3 * t_total, 1e3 * t_usd, speedup, err)
    if points > GOAL_MIN_POINTS and speedup < GOAL_SPEEDUP:
        misses.append(f"{path.name} ({speedup:.2f}×)")

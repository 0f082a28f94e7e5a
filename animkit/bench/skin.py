"""`animkit bench skin`: skinning throughput against UsdSkel, the compiled kernels against the
NumPy path they replace (and that path's blend strategies), the volume error of each method,
and the center-of-rotation precomputation.

Rigs: every skinned mesh of ``DATA/usd`` (loaded with ``animkit.io.usd.load``; CesiumMan is the
one that matters) and a synthetic 35,042-vertex joint chain (``animkit.anim.synthetic``).
Throughput is million vertex-frames per second over all of a clip's frames in one call (the
skinning transforms are evaluated once beforehand, as for USD). The anchor is
``UsdSkel.SkinPoints`` (classicLinear and dualQuaternion) on the *same* arrays — bind-pose points,
influences, the same skinning transforms — one call per frame (its API), serial (its default)
and with its own threading, in the same process. Medians of repeated runs; ratios are what to
read. Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from animkit.anim import cor as cor_module, skinning
from animkit.anim.skinning import cor, dqs, lbs
from animkit.anim.synthetic import (bent_bones_distance, child_rotation_xforms, closed_mesh_volume, joint_chain,
                                    two_bone_cylinder)
from animkit.bench import Table, median_time
from animkit.math import dualquat, xform

#: Issue 3's goals, printed beside the measurements.
GOALS = {"lbs": 3.0, "dqs": 2.0}
GOAL_COR_OVER_LBS = 1.5
GOAL_COR_PRECOMPUTE_S = 2.0


def _real_rigs(data_dir, quick):
    """(name, points, faces, indices, weights, skin_xforms (F, J, 4, 4)) per skinned mesh."""
    from animkit.io import usd

    folder = Path(data_dir) / "usd"
    if not folder.is_dir():
        return []
    out = []
    for path in sorted(folder.iterdir()):
        if path.suffix not in (".usda", ".usdc", ".usdz", ".usd"):
            continue
        scene = usd.load(path)
        seconds = usd.time_codes(scene) / scene.frames_per_second
        for mesh in scene.meshes:
            if mesh.skin is None or mesh.vertex_count < 100:
                continue
            rig = scene.rigs[mesh.rig]
            xforms = rig.skeleton.evaluate(rig.clip, seconds[:8] if quick else seconds)
            out.append((f"{path.name}:{mesh.path.rsplit('/', 1)[-1]}",
                        xform.transform_points(mesh.skin.geom_bind, mesh.points), mesh.faces,
                        mesh.skin.influences.indices, mesh.skin.influences.weights, xforms))
    return out


def _synthetic_rig(quick, joints=20):
    rig, clip = joint_chain(joints=joints)
    frames = 8 if quick else 48
    xforms = rig.skeleton.evaluate(clip, np.linspace(0, clip.duration, frames))
    return (f"chain {joints} joints", rig.points, rig.faces, rig.indices, rig.weights, xforms)


def _usd_anchor():
    """``UsdSkel.SkinPoints`` as a factory of timed callables, or None without usd-core."""
    try:
        from animkit.io.usd import usdskel_skin_points
    except ImportError:
        return None
    return usdskel_skin_points


def _gather_lbs(points, indices, weights, xforms):
    """The alternative to the product: gather each vertex's k matrices, blend, apply."""
    m = xforms[..., :3, :].reshape(xforms.shape[0], xforms.shape[1], 12).astype(points.dtype)
    blended = np.einsum("vk,fvkc->fvc", weights, m[:, indices]).reshape(xforms.shape[0], -1, 3, 4)
    return np.einsum("fvij,vj->fvi", blended[..., :3], points) + blended[..., 3]


def _interleaved(fns, *, rounds, repeat, min_time=0.02):
    """Median time of each callable of ``fns`` (name → fn), measured in alternating rounds so
    that a change of machine load mid-run hits every column alike (medians of medians), and
    each round's medians (name → list). Each median takes at least ``min_time`` seconds of
    samples: a 0.1 ms call judged on 3 samples swung by 3x between runs on the shared machine."""
    samples = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            samples[name].append(median_time(fn, repeat=repeat, min_time=min_time))
    return {name: float(np.median(v)) for name, v in samples.items()}, samples


def _paired_ratio(samples, name, baseline):
    """Median over rounds of ``name``'s time over ``baseline``'s in the same round: the two are
    timed back to back, so a swing of the shared machine's load that lasts a round or two (one
    made CoR's median of medians 1.6x its usual value in one run of three) moves both sides of
    a pair, not one."""
    return float(np.median(np.asarray(samples[name]) / np.asarray(samples[baseline])))


def run(*, data_dir, quick, report):
    repeat = 3 if quick else 7
    rigs = _real_rigs(data_dir, quick) + [_synthetic_rig(quick)]
    anchor = _usd_anchor()
    centers = {}
    throughput = report.add(Table(
        "Skinning throughput: animkit vs UsdSkel.SkinPoints (same arrays, same run)",
        ["rig", "points", "frames", "method", "animkit Mvf/s", "USD serial Mvf/s", "USD threaded Mvf/s",
         "x USD serial", "x USD threaded", "goal"],
    ))
    cor_ratio = {}
    for name, points, faces, indices, weights, xforms in rigs:
        frames, v = xforms.shape[0], points.shape[0]
        centers[name] = cor_module.centers_of_rotation(points, faces, indices, weights)
        fns = {  # CoR right after its baseline LBS: they are compared round by round
            "lbs": lambda: lbs(points, indices, weights, xforms),
            "cor": lambda: cor(points, indices, weights, xforms, centers[name]),
            "dqs": lambda: dqs(points, indices, weights, xforms),
        }
        if anchor is not None:
            for method in ("lbs", "dqs"):
                fns[f"usd {method} serial"] = anchor(method, points, indices, weights, xforms, serial=True)
                fns[f"usd {method} threaded"] = anchor(method, points, indices, weights, xforms, serial=False)
        times, rounds = _interleaved(fns, rounds=3 if quick else 7, repeat=repeat)
        cor_ratio[name] = _paired_ratio(rounds, "cor", "lbs")
        for method in ("lbs", "dqs", "cor"):
            t = times[method]
            mvfs = v * frames / t / 1e6
            if method == "cor":
                throughput.add(name, v, frames, method, mvfs, "", "", "", "",
                               f"time {cor_ratio[name]:.2f}x our LBS (goal <= {GOAL_COR_OVER_LBS})")
                continue
            if anchor is None:
                throughput.add(name, v, frames, method, mvfs, "n/a", "n/a", "", "", "usd-core absent")
                continue
            serial, threaded = times[f"usd {method} serial"], times[f"usd {method} threaded"]
            throughput.add(name, v, frames, method, mvfs, v * frames / serial / 1e6, v * frames / threaded / 1e6,
                           serial / t, threaded / t, f">= {GOALS[method]}x")
    throughput.notes.append("Mvf/s = million vertex-frames per second; animkit skins all frames in one call, "
                            "UsdSkel.SkinPoints one frame per call (its API), inSerial=True and False. "
                            "All columns of a rig are timed in alternating rounds (median of round medians).")
    throughput.notes.append("CoR excludes its one-time precomputation (see the CoR precompute table). Its time "
                            "against our LBS is the median over the rounds of CoR's median over LBS's median "
                            "of the same round (timed back to back).")
    throughput.notes.append(
        "Same work and threads: both sides skin float32 bind-pose points only (no normals) with the same "
        "float64 transforms and influences (USD gets all k slots and skips zero weights itself); animkit "
        f"runs {_kernels_name()} "
        "on one thread (no threads of its own, no BLAS product), so the goals are read against USD serial; "
        "USD threaded (WorkParallelForN over the machine's cores) is shown beside it.")

    _compiled_table(report, rigs, repeat)
    _strategy_table(report, rigs, quick, repeat)
    _kernel_table(report, rigs, repeat)
    _quality_table(report, rigs, repeat)
    _precompute_table(report, rigs, quick)


def _kernels_name():
    """What animkit's side runs: the compiled kernels and their instruction set, or NumPy."""
    if skinning._native is None:
        return "its NumPy path"
    return f"its compiled kernels (animkit/native/_skin.c, {skinning._native.simd()} copies)"


class _numpy_path:
    """Inside the block lbs/dqs/cor run their NumPy path (the compiled kernels' reference)."""

    def __enter__(self):
        self.saved, skinning._native = skinning._native, None

    def __exit__(self, *exc):
        skinning._native = self.saved


def _compiled_table(report, rigs, repeat):
    """The compiled kernels against the NumPy path they replace (same call, same inputs)."""
    table = report.add(Table(
        "Compiled kernels (animkit/native/_skin.c) vs the NumPy path",
        ["rig", "method", "compiled ms", "NumPy ms", "speed-up"],
    ))
    if skinning._native is None:
        table.notes.append("The compiled kernels are not built (or ANIMKIT_NO_NATIVE=1): nothing to compare.")
        return
    for name, points, faces, indices, weights, xforms in [r for r in rigs if r[1].shape[0] > 1000]:
        c = cor_module.centers_of_rotation(points, faces, indices, weights)
        fns = {"lbs": lambda: lbs(points, indices, weights, xforms), "dqs": lambda: dqs(points, indices, weights, xforms),
               "cor": lambda: cor(points, indices, weights, xforms, c)}
        for method, fn in fns.items():
            compiled = median_time(fn, repeat=repeat)
            with _numpy_path():
                reference = median_time(fn, repeat=repeat)
            table.add(name, method, compiled * 1e3, reference * 1e3, reference / compiled)


def _strategy_table(report, rigs, quick, repeat):
    table = report.add(Table(
        "LBS blend strategy of the NumPy path: one dense product, per-pivot blocks, or gathering k influences",
        ["rig", "used joints", "dense ms", "blocks ms", "gather ms", "chosen"],
    ))
    many = _synthetic_rig(quick, joints=120)
    saved = skinning.DENSE_JOINTS
    try:
        for name, points, _, indices, weights, xforms in [r for r in rigs if r[1].shape[0] > 1000] + [many]:
            used = np.unique(indices[weights != 0]).size
            with _numpy_path():
                skinning.DENSE_JOINTS = 10**9
                dense = median_time(lambda: lbs(points, indices, weights, xforms), repeat=repeat)
                skinning.DENSE_JOINTS = -1
                blocks = median_time(lambda: lbs(points, indices, weights, xforms), repeat=repeat)
                skinning.DENSE_JOINTS = saved
            gather = median_time(lambda: _gather_lbs(points, indices, weights, xforms), repeat=repeat)
            table.add(name, used, dense * 1e3, blocks * 1e3, gather * 1e3,
                      "dense" if used <= saved else "blocks")
    finally:
        skinning.DENSE_JOINTS = saved
    table.notes.append(f"The NumPy path (without compiled kernels) uses the dense product up to DENSE_JOINTS = {saved} "
                       "used joints, blocks beyond.")


def _kernel_table(report, rigs, repeat):
    """Why the NumPy path of DQS/CoR uses its own structure-of-arrays kernel (skinning._rotate_components)."""
    table = report.add(Table(
        "DQS per-vertex kernel: math.dualquat.transform_points vs the structure-of-arrays kernel",
        ["rig", "vertex-frames", "dualquat API ms", "SoA kernel ms", "speed-up"],
    ))
    name, points, _, _, _, xforms = rigs[-1]
    rng = np.random.default_rng(0)
    frames, v = xforms.shape[0], points.shape[0]
    q = rng.normal(size=(frames, v, 4))
    dq = dualquat.from_rigid(q, rng.normal(size=(frames, v, 3))).astype(np.float32)
    soa = np.ascontiguousarray(np.moveaxis(dq, -1, 0))
    p_soa = np.ascontiguousarray(points.T)[:, None, :]
    api = median_time(lambda: dualquat.transform_points(dq, points), repeat=repeat)
    ours = median_time(lambda: skinning._dual_quaternion_components(soa, p_soa), repeat=repeat)
    table.add(name, frames * v, api * 1e3, ours * 1e3, api / ours)


def _volume_change(rig, out):
    return 100 * (closed_mesh_volume(out, rig.faces) / closed_mesh_volume(rig.points, rig.faces) - 1)


def _bulge(points, angle):
    """Largest distance of a vertex to the bent two-bone skeleton, relative to the radius (%)."""
    return 100 * (bent_bones_distance(points, angle).max() / 0.25 - 1)


def _quality_table(report, rigs, repeat):
    """Run time against error: throughput on the real rigs beside the volume error of each
    method on the two-bone cylinder twisted 180° and bent 120°."""
    from animkit.bench.plots import scatter_table

    table = report.add(Table(
        "Run time against error: throughput and volume change on the two-bone cylinder",
        ["method", "Mvf/s " + rigs[0][0], "Mvf/s " + rigs[-1][0], "twist 180 volume %", "bend 120 volume %",
         "bend 120 bulge %"],
    ))
    cyl = two_bone_cylinder()
    cyl_centers = cor_module.centers_of_rotation(cyl.points, cyl.faces, cyl.indices, cyl.weights)
    twist = child_rotation_xforms(cyl, [1, 0, 0], np.pi)
    bend_angle = np.radians(120)
    bend = child_rotation_xforms(cyl, [0, 0, 1], bend_angle)
    methods = {
        "lbs": lambda p, i, w, x, c: lbs(p, i, w, x),
        "dqs": lambda p, i, w, x, c: dqs(p, i, w, x),
        "cor": lambda p, i, w, x, c: cor(p, i, w, x, c),
    }
    for method, fn in methods.items():
        speeds = []
        for name, points, faces, indices, weights, xforms in (rigs[0], rigs[-1]):
            c = cor_module.centers_of_rotation(points, faces, indices, weights)
            t = median_time(lambda: fn(points, indices, weights, xforms, c), repeat=repeat)
            speeds.append(points.shape[0] * xforms.shape[0] / t / 1e6)
        bent = fn(cyl.points, cyl.indices, cyl.weights, bend, cyl_centers)
        table.add(method, *speeds, _volume_change(cyl, fn(cyl.points, cyl.indices, cyl.weights, twist, cyl_centers)),
                  _volume_change(cyl, bent), _bulge(bent[:-2], bend_angle))
    table.notes.append("Volume by the divergence theorem on the closed tube (3,890 points); bulge = how far "
                       "the skin leaves the rest radius away from the bones (DQS's known artifact).")
    scatter_table(report, "skin_time_vs_error", table, x="Mvf/s " + rigs[0][0], y="twist 180 volume %",
                  group="method", note="twist volume change (%) against throughput on " + rigs[0][0])


def _precompute_table(report, rigs, quick):
    table = report.add(Table(
        "Center-of-rotation precomputation (Le & Hodgins 2016), sigma = 0.1, epsilon = 0.1",
        ["rig", "points", "triangles", "cold s", "memoized ms", "goal"],
    ))
    for name, points, faces, indices, weights, _ in rigs:
        cor_module.clear_memory_cache()
        start = time.perf_counter()
        cor_module.centers_of_rotation(points, faces, indices, weights)
        cold = time.perf_counter() - start
        warm = median_time(lambda: cor_module.centers_of_rotation(points, faces, indices, weights), repeat=3)
        goal = f"< {GOAL_COR_PRECOMPUTE_S} s" if points.shape[0] >= 30_000 else ""
        table.add(name, points.shape[0], faces.shape[0], cold, warm * 1e3, goal)
    table.notes.append("cold = nothing cached; memoized = the same inputs again (a digest lookup). "
                       "centers_of_rotation(cache_dir=...) keeps results on disk across runs.")

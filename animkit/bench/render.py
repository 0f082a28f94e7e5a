"""`animkit bench render`: the NumPy rasterizer against Mesa's llvmpipe on the same scenes.

Tables: ms per frame for each mesh, resolution and shading mode with llvmpipe timed in the same
run (through moderngl's EGL backend with the reference GLSL of ../shared/data/render/shaders
when present; skipped, saying so, when moderngl or Mesa is missing) and the error of "vertex"
and "flat" against "pixel"; the goal scene on one thread and on the default number (bands of
rows in parallel); the cost of 100 lights that cannot reach the mesh; and pixels that pick the
wrong surface under each depth mapping with near = 0.01 and far = 1e5.
"""

import json
import time
from pathlib import Path

import numpy as np

from animkit import native
from animkit.bench import Table, interleaved_medians, median_time
from animkit.bench.plots import scatter_table

#: Issue 6's goal: at most this many times llvmpipe's time for the bunny at 512² (per-pixel
#: Gooch, three point lights).
GOAL_RATIO = 2.0
SHADER_VARIANT = {"pixel": "gooch_pixel", "flat": "gooch_flat", "vertex": "gooch_gouraud"}


def _psnr(a, b):
    mse = float(np.mean((np.asarray(a, np.float64) - b) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


def _scene(data_dir):
    """Meshes and the reference scene's camera and lights (or a stand-in without the data)."""
    from animkit.math import projection as pr
    from animkit.render import InverseSquare, Material, PointLight

    folder = Path(data_dir) / "render"
    meshes = {}
    for name in ("spot", "bunny"):
        path = folder / "meshes" / f"{name}.npz"
        if path.exists():
            with np.load(path) as d:
                meshes[name] = {k: d[k] for k in ("positions", "faces", "model", "vertex_normals")}
    if (folder / "scene.json").exists():
        scene = json.loads((folder / "scene.json").read_text())
        mats = scene["matrices"]["256x256"]
        view, proj = np.array(mats["view"]), np.array(mats["projection"])
        lights = [PointLight(l["position"], l["color"], InverseSquare(epsilon=1.0, r_max=l["r_max"]))
                  for l in scene["lights"]]
        material, background = Material("gooch", scene["surface_color"]), scene["clear_color"][:3]
    else:
        view = pr.look_at((1.6, 1.0, 3.2), (0, 0, 0), (0, 1, 0))
        proj = pr.perspective(np.radians(45), 1.0, 0.1, 100.0)
        lights = [PointLight((3, 4, 3), (40, 38, 34), InverseSquare(epsilon=1.0, r_max=12.0))]
        material, background = Material("gooch"), (0.18, 0.18, 0.2)
    return meshes, dict(view=view, projection=proj, lights=lights, material=material, background=background)


def _shaders(data_dir, shading):
    folder = Path(data_dir) / "render" / "shaders"
    vert, frag = folder / f"{SHADER_VARIANT[shading]}.vert", folder / f"{SHADER_VARIANT[shading]}.frag"
    if vert.exists() and frag.exists():
        return vert.read_text(), frag.read_text()
    return None


def run(*, data_dir, quick, report):
    from animkit.render import glref, render

    meshes, common = _scene(data_dir)
    gl_ok, gl_why = glref.available()
    sizes = (256, 512) if quick else (256, 512, 1024)
    repeat = 2 if quick else 5
    table = report.add(Table(
        "render: ms per frame, NumPy rasterizer vs llvmpipe (same scene, same run)",
        ["mesh", "triangles", "size", "shading", "animkit ms", "llvmpipe ms", "ratio",
         "animkit CPU ms", "llvmpipe CPU ms", "CPU ratio", "PSNR vs pixel dB", "RMSE vs pixel",
         "PSNR vs llvmpipe dB"],
    ))
    if not gl_ok:
        table.notes.append(f"llvmpipe not timed: {gl_why} (install: apt-get install libegl1 libegl-mesa0 "
                           "libgl1 libgl1-mesa-dri; pip install moderngl)")
    else:
        table.notes.append(f"llvmpipe: {gl_why}, draw + glFinish timed (no read-back), reference shaders "
                           "from ../shared/data/render/shaders where present")
        table.notes.append(f"ms: median wall time; CPU ms: least process CPU time of the repeats, all threads "
                           f"(llvmpipe rasterizes on every core, animkit in bands of rows on "
                           f"{native.default_threads()} threads), the fairer figure on a busy machine; the goal "
                           f"row times both renderers in turn")
    if not meshes:
        table.notes.append(f"no meshes under {Path(data_dir) / 'render' / 'meshes'}: nothing measured")
        return
    goal = None
    for name, m in meshes.items():
        for size in sizes:
            images = {}
            for shading in ("pixel", "vertex", "flat"):
                kw = dict(common, width=size, height=size, shading=shading, model=m["model"],
                          normals=m["vertex_normals"])

                def ours():
                    return render(m["positions"], m["faces"], **kw)

                is_goal = name == "bunny" and size == 512 and shading == "pixel"
                t_gl, c_gl, vs_gl = None, None, None
                scene = None
                if gl_ok:
                    scene = glref.GLScene(m["positions"], m["faces"], shaders=_shaders(data_dir, shading), **kw)
                if is_goal and scene is not None:
                    # The goal's ratio: both renderers in turn, so a swing of the shared
                    # machine's load hits both alike.
                    rounds = max(repeat, 9)
                    t, t_gl = interleaved_medians([ours, scene.draw], rounds)
                    c, c_gl = _cpu_time(ours, rounds), _cpu_time(scene.draw, rounds)
                else:
                    t = median_time(ours, repeat=repeat)
                    c = _cpu_time(ours, repeat)
                    if scene is not None:
                        t_gl = median_time(scene.draw, repeat=max(repeat, 5))
                        c_gl = _cpu_time(scene.draw, max(repeat, 5))
                images[shading] = ours().color
                if scene is not None:
                    vs_gl = _psnr(images[shading], scene.read()[0])
                rmse = float(np.sqrt(np.mean((images[shading].astype(np.float64) - images["pixel"]) ** 2)))
                table.add(name, int(m["faces"].shape[0]), size, shading, t * 1e3,
                          None if t_gl is None else t_gl * 1e3, None if t_gl is None else t / t_gl,
                          c * 1e3, None if c_gl is None else c_gl * 1e3, None if c_gl is None else c / c_gl,
                          _psnr(images[shading], images["pixel"]) if shading != "pixel" else None,
                          rmse, vs_gl)
                if is_goal and t_gl:
                    goal = (t / t_gl, c / c_gl)
    if goal is not None:
        verdicts = ["met" if g <= GOAL_RATIO else "missed" for g in goal]
        table.notes.append(f"goal (bunny 512², per-pixel Gooch, 3 point lights, ≤ {GOAL_RATIO}× llvmpipe): "
                           f"wall {goal[0]:.2f}× ({verdicts[0]}), CPU {goal[1]:.2f}× ({verdicts[1]})")
    # Per-pixel shading is the reference of the error axis (RMSE 0: not drawn on a log axis).
    scatter_table(report, "render_time_vs_error", table, x="animkit ms", y="RMSE vs pixel",
                  group="shading", logx=True, logy=True)
    _threads(report, meshes, common, repeat)
    _light_culling(report, meshes, common, repeat)
    _depth_precision(report)


def _cpu_time(fn, repeat):
    """Least process CPU time (all threads) of ``repeat`` calls, in seconds."""
    best = float("inf")
    for _ in range(repeat):
        start = time.process_time()
        fn()
        best = min(best, time.process_time() - start)
    return best


def _threads(report, meshes, common, repeat):
    """The goal scene on 1 thread and on the default, in turn (the images are bit-identical)."""
    from animkit.render import render

    if "bunny" not in meshes:
        return
    m = meshes["bunny"]
    kw = dict(common, width=512, height=512, model=m["model"], normals=m["vertex_normals"])
    counts = sorted({1, native.default_threads()})
    table = report.add(Table("render: bands of rows on threads (bunny 512², per-pixel Gooch)",
                             ["threads", "ms", "CPU ms", "speed-up", "CPU vs 1 thread"]))
    fns = [lambda n=n: render(m["positions"], m["faces"], threads=n, **kw) for n in counts]
    rounds = max(repeat, 9)
    walls = interleaved_medians(fns, rounds)
    cpus = [_cpu_time(fn, rounds) for fn in fns]
    for n, t, c in zip(counts, walls, cpus):
        table.add(n, t * 1e3, c * 1e3, walls[0] / t, c / cpus[0])
    table.notes.append("threads: bands with about as many triangles each, drawn and shaded in parallel "
                       "(NumPy releases the GIL inside its loops); the images are bit-identical for any count")


def _light_culling(report, meshes, common, repeat):
    from animkit.render import InverseSquare, Material, PointLight, Smooth, render

    table = report.add(Table("render: skipping what the scene does not need (bunny or spot, 512²)",
                             ["case", "CPU ms", "vs baseline"]))
    name = "bunny" if "bunny" in meshes else next(iter(meshes))
    m = meshes[name]
    # One thread: the CPU time of the work itself (with two, how much the bands overlap moves
    # the CPU time by ~20%, more than the effects measured here).
    kw = dict(common, width=512, height=512, model=m["model"], normals=m["vertex_normals"], threads=1)
    far_lights = [PointLight((50.0 + i, 40.0, -30.0), (5.0, 5.0, 5.0),
                             InverseSquare(epsilon=1.0, r_max=5.0) if i % 2 else Smooth(5.0)) for i in range(100)]
    cases = {
        "3 point lights (baseline)": kw,
        "+ 100 lights out of range": dict(kw, lights=list(kw["lights"]) + far_lights),
        "Lambert instead of Gooch (no view vector, no highlight)": dict(kw, material=Material("lambert")),
        "back faces culled": dict(kw, cull_backfaces=True),
        # Off-axis frustum showing the left half of the same view: the other half's triangles
        # are culled by their outcodes before any per-pixel work.
        "left half of the view (frustum culling)": dict(kw, projection=_left_half(kw["projection"])),
    }
    base = None
    for case, args in cases.items():
        # Least CPU time of the repeats: a few-percent claim needs a figure the machine's other
        # load does not swamp.
        t = _cpu_time(lambda: render(m["positions"], m["faces"], **args), max(repeat, 5))
        base = base or t
        table.add(f"{name}: {case}", t * 1e3, t / base)
    table.notes.append("claim: 100 out-of-range lights cost < 10% over none (they are culled against the "
                       "mesh's bounding sphere before shading); one thread")


def _left_half(projection):
    """The same camera with the frustum's right half cut away (x_ndc ∈ [−1, 0] stretched)."""
    stretch = np.array([[2.0, 0, 0, 1.0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    return stretch @ projection


def _depth_precision(report):
    """Two parallel planes a relative gap δ apart, the far one drawn first: every pixel where
    the far plane wins picked the wrong surface (float64 says the near one is in front)."""
    from animkit.math import projection as pr
    from animkit.render import DirectionalLight, Material, render

    table = report.add(Table("render: depth precision, near = 0.01, far = 1e5 (wrong-surface pixels, %)",
                             ["distance", "gap δ", "standard", "reversed", "log"]))
    size = 128
    near, far = 0.01, 1e5
    projections = {
        "standard": (pr.perspective(np.radians(40), 1.0, near, far), "standard"),
        "reversed": (pr.perspective(np.radians(40), 1.0, near, far, zero_to_one=True, reversed_z=True), "reversed"),
        "log": (pr.perspective(np.radians(40), 1.0, near, far), "log"),
    }
    view = np.eye(4)
    tilt = np.radians(60)
    normal = np.array([0.0, np.sin(tilt), np.cos(tilt)])
    u = np.array([1.0, 0.0, 0.0])
    v = np.cross(normal, u)
    light = [DirectionalLight((0, 0, -1), (1, 1, 1))]
    for distance in (1.0, 100.0, 1e4):
        for gap in (1e-3, 1e-5):
            centre = np.array([0.0, 0.0, -distance])
            ext = 3.0 * distance
            quad = np.array([centre + a * ext * u + b * ext * v for a, b in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
            back = quad - normal * gap * distance
            verts = np.concatenate([back, quad]).astype(np.float32)
            faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
            row = []
            for label, (proj, depth) in projections.items():
                res = render(verts, faces, view=view, projection=proj, lights=light,
                             material=Material("lambert"), width=size, height=size, depth=depth)
                covered = res.mask
                wrong = np.count_nonzero(res.triangle[covered] < 2)
                row.append(100.0 * wrong / max(1, covered.sum()))
            table.add(distance, gap, *row)
    table.notes.append("planes tilted 60° so each spans distances around the given one; float32 z-buffer")

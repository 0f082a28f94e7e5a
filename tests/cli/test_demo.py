"""`animkit demo --out DIR`: its files exist and its printed table holds the figures measured.

The demo runs once per module (about 20 s); each test then checks one claim of the table or the
pictures against an independent computation: volumes from a fresh skinning of the rig, errors
and ratios from the cache files themselves, and the candy-wrapper collapse of LBS at the wrist
against what the math of a 180° twist predicts.
"""

import re

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from animkit import cache
from animkit.anim.blendshapes import apply_blend_shapes
from animkit.anim.cor import centers_of_rotation
from animkit.anim.skinning import cor, dqs, lbs
from animkit.demo import demo_scene
from animkit.anim.synthetic import closed_mesh_volume
from animkit.demo.limb import WRIST_X
from animkit.demo.picture import GIF_FPS
from animkit.demo.pipeline import GIF_EVERY
from animkit.demo.rig import twist_angles
from animkit.scene import evaluate
from animkit_cli.main import cli

METHODS = ("LBS", "DQS", "CoR")


class _CountingBar:
    """Stands in for cli.common.progressbar: records the length asked for and the updates."""

    runs = []

    def __init__(self, length, label, *, quiet=False):
        self.length, self.done = length, 0
        _CountingBar.runs.append(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n, current_item=None):
        self.done += n


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "tmp"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("animkit_cli.demo.progressbar", _CountingBar)
        result = CliRunner().invoke(cli, ["demo", "--out", str(out)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return out, result.output


def test_progress_bar_is_told_the_whole_length_and_reaches_it(demo_run):
    bar = _CountingBar.runs[-1]
    assert bar.length > 0 and bar.done == bar.length


@pytest.fixture(scope="module")
def table(demo_run):
    """The printed markdown table as {method: {column: float}}."""
    _, output = demo_run
    lines = [l for l in output.splitlines() if l.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = {}
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = {h: float(v) for h, v in zip(header[1:], cells[1:])}
    assert sorted(rows) == sorted(METHODS)
    return rows


@pytest.fixture(scope="module")
def scene():
    return demo_scene()


@pytest.fixture(scope="module")
def twist(scene):
    """Index of the most twisted frame, and that frame's morphed (unskinned) points and xforms."""
    mesh, rig = scene.meshes[0], scene.rigs[0]
    times = scene.frame_times()
    f = int(np.argmax(twist_angles(rig.clip, times)))
    morphed = apply_blend_shapes(mesh.points, mesh.blend_shapes, scene.blend_shape_weights(mesh, times[f:f + 1]))[0]
    xforms = rig.skeleton.evaluate(rig.clip, times[f:f + 1])[0]
    return f, morphed, xforms


@pytest.fixture(scope="module")
def twist_skinned(scene, twist):
    """Each method's most twisted frame, skinned here by the skinning functions themselves."""
    mesh = scene.meshes[0]
    _, morphed, xforms = twist
    idx, w = mesh.skin.influences.indices, mesh.skin.influences.weights
    centers = centers_of_rotation(mesh.points, mesh.faces, idx, w)
    return {
        "LBS": lbs(morphed, idx, w, xforms),
        "DQS": dqs(morphed, idx, w, xforms),
        "CoR": cor(morphed, idx, w, xforms, centers),
    }


@pytest.fixture(scope="module")
def evaluated(scene):
    """Every frame of each method, evaluated by the library's scene path."""
    mesh = scene.meshes[0]
    return {m: evaluate(scene, mesh, scene.frame_times(), method=m.lower()) for m in METHODS}


def _printed(value):
    """Tolerance of a figure printed with 4 significant digits (Table.markdown)."""
    return abs(value) * 6e-4 + 1e-12


def test_demo_writes_caches_pictures_and_summary(demo_run, scene):
    out, output = demo_run
    names = {"lbs.akc", "dqs.akc", "cor.akc", "comparison.png", "comparison.gif", "summary.md", "summary.csv"}
    assert names <= {p.name for p in out.iterdir()}
    # Atomic writes leave no temporary files behind.
    assert [p.name for p in out.iterdir() if ".part" in p.name] == []
    with Image.open(out / "comparison.png") as png:
        assert png.format == "PNG"
        width, height = png.size
        assert width > 2.5 * height * 0.8  # three panels side by side
    with Image.open(out / "comparison.gif") as gif:
        assert gif.format == "GIF"
        # Every second frame of the clip at GIF_FPS; identical frames (the held end) may be
        # merged by the writer into one longer frame, so the play time is what is fixed.
        shown = len(range(0, scene.frame_times().shape[0], GIF_EVERY))
        durations = []
        for i in range(gif.n_frames):
            gif.seek(i)
            durations.append(gif.info["duration"])
        assert 10 < gif.n_frames <= shown
        # GIF stores delays in centiseconds: each frame may be rounded by up to 10 ms.
        assert sum(durations) == pytest.approx(shown * 1000 / GIF_FPS, abs=10 * shown)
    assert "done in" in output


def test_png_panels_differ_where_lbs_collapses(demo_run):
    """The three panels show different shapes: LBS's wrist is thinner than DQS's and CoR's."""
    out, _ = demo_run
    image = np.asarray(Image.open(out / "comparison.png").convert("RGB"), dtype=np.float64)
    third = image.shape[1] // 3
    panels = [image[:, k * third:(k + 1) * third] for k in range(3)]
    background = image[-1, -1]
    coverage = [float((np.abs(p - background).sum(-1) > 30).mean()) for p in panels]
    # Every panel shows the arm, and LBS's collapsed wrist covers fewer pixels.
    assert min(coverage) > 0.03
    assert coverage[0] < coverage[1] and coverage[0] < coverage[2]


def test_volume_change_at_the_twist_is_the_one_measured(table, scene, twist, twist_skinned):
    f, morphed, _ = twist
    assert np.degrees(twist_angles(scene.rigs[0].clip, scene.frame_times())[f]) == pytest.approx(180.0, abs=1e-9)
    faces = scene.meshes[0].faces
    before = closed_mesh_volume(morphed, faces)
    for method in METHODS:
        change = 100 * (closed_mesh_volume(twist_skinned[method], faces) - before) / before
        assert table[method]["volume change at twist %"] == pytest.approx(change, abs=_printed(change))


def test_dqs_and_cor_keep_volume_better_than_lbs(table):
    lbs_change = table["LBS"]["volume change at twist %"]
    # A 180° twist collapses LBS's wrist: the volume shrinks (see test below for the geometry).
    assert lbs_change < -1.0
    for method in ("DQS", "CoR"):
        assert abs(table[method]["volume change at twist %"]) < abs(lbs_change)


def test_lbs_collapses_the_wrist_to_its_axis_and_dqs_cor_do_not(scene, twist, demo_run):
    """Halfway through the wrist blend, LBS averages a rotation by 0 and one by 180° about the
    forearm axis: (p + R p) / 2 lies on the axis, so a ring with hand weight w shrinks to
    |1 − 2w| of its radius. DQS blends rotations about that same axis into a rotation about
    it, which keeps every distance to the axis; CoR does too, up to how far each vertex's center
    of rotation lies off the axis. Checked on the decoded caches."""
    out, _ = demo_run
    f, morphed, xforms = twist
    mesh, skeleton = scene.meshes[0], scene.rigs[0].skeleton
    idx, w = mesh.skin.influences.indices, mesh.skin.influences.weights
    centers = centers_of_rotation(mesh.points, mesh.faces, idx, w)
    hand = np.where(idx == skeleton.index("wrist"), w, 0).sum(1)
    # The wrist region (the thumb bump starts further out, at x ≈ 3.3).
    band = (np.abs(mesh.points[:, 0] - WRIST_X) < 0.1) & (hand > 0) & (hand < 1)
    joint = {name: xforms[skeleton.index(name)] @ skeleton.bind_transforms[skeleton.index(name)][:, 3]
             for name in ("elbow", "wrist")}
    axis = (joint["wrist"] - joint["elbow"])[:3]
    axis /= np.linalg.norm(axis)

    def distance_to_axis(points):
        d = points - joint["wrist"][:3]
        return np.linalg.norm(d - np.outer(d @ axis, axis), axis=1)

    rest = np.linalg.norm(morphed[band][:, 1:], axis=1).astype(np.float64)  # straight arm: axis = x
    for method in METHODS:
        path = out / f"{method.lower()}.akc"
        with cache.CacheReader(path) as reader:
            bound = float(reader.error_bound)
            decoded = reader[f][band].astype(np.float64)
        # Decoded points lie within `bound` per coordinate of the skinned ones, so within
        # sqrt(3) bound in distance; 1e-5 covers float32 rounding of the skinning itself.
        slack = np.sqrt(3) * bound + 1e-5
        radius = distance_to_axis(decoded)
        if method == "LBS":
            assert np.all(radius <= np.abs(1 - 2 * hand[band]) * rest + slack)
        elif method == "DQS":
            assert np.allclose(radius, rest, rtol=1e-5, atol=slack)
        else:
            # CoR rotates v about its center p*, then moves p* by LBS: v' = R (v − p*) + LBS(p*).
            # With p* at distance δ from the axis, LBS(p*) is within δ of it as well (LBS only
            # shrinks distances to this axis), so the radius changes by at most 2δ.
            delta = np.linalg.norm(centers[band][:, 1:], axis=1)
            assert np.all(np.abs(radius - rest) <= 2 * delta + slack)


@pytest.mark.parametrize("method", METHODS)
def test_cache_figures_are_those_of_the_files(table, demo_run, evaluated, method):
    out, _ = demo_run
    path = out / f"{method.lower()}.akc"
    frames = evaluated[method]
    row = table[method]
    raw = frames.size * 4  # float32 positions
    assert row["cache ratio"] == pytest.approx(raw / path.stat().st_size, abs=_printed(row["cache ratio"]))
    with cache.CacheReader(path) as reader:
        bound = float(reader.error_bound)
        decoded = reader[:]
    assert row["error bound"] == pytest.approx(bound, abs=_printed(bound))
    error = float(np.abs(decoded.astype(np.float64) - frames).max())
    assert row["measured error"] == pytest.approx(error, abs=_printed(error))
    assert error <= bound
    for column in ("skin ms", "encode MB/s", "decode MB/s"):
        assert row[column] > 0


def test_summary_files_repeat_the_printed_table(demo_run):
    out, output = demo_run
    markdown = (out / "summary.md").read_text()
    table_lines = [l for l in markdown.splitlines() if l.startswith("|")]
    assert table_lines == [l for l in output.splitlines() if l.startswith("|")]
    csv_rows = (out / "summary.csv").read_text().splitlines()
    assert re.match(r"method,skin ms,volume change at twist %", csv_rows[0])
    assert [r.split(",")[0] for r in csv_rows[1:]] == list(METHODS)


def test_demo_into_a_file_path_is_one_line_error(tmp_path):
    target = tmp_path / "a_file"
    target.write_text("x")
    result = CliRunner().invoke(cli, ["demo", "--out", str(target), "--quiet"])
    assert result.exit_code == 2
    assert "error" in result.output.lower() and "Traceback" not in result.output


# The built-in rig itself: what the demo's claims rest on.


def test_rig_surface_is_closed_and_faces_outwards(scene):
    mesh = scene.meshes[0]
    f = mesh.faces.astype(np.int64)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    keys = directed[:, 0] * mesh.vertex_count + directed[:, 1]
    reverse = directed[:, 1] * mesh.vertex_count + directed[:, 0]
    # Closed and consistently oriented: each directed edge once, and its reverse once.
    assert np.unique(keys).size == keys.size
    assert np.array_equal(np.sort(keys), np.sort(reverse))
    # Outward faces give a positive volume, close to that of the arm's radius profile (a tube of
    # radius 0.18..0.34 over ~4.4 units: between π·0.18²·4.4 and π·0.34²·4.4).
    volume = closed_mesh_volume(mesh.points, mesh.faces)
    assert np.pi * 0.18 ** 2 * 4.4 < volume < np.pi * 0.34 ** 2 * 4.4


def test_rig_weights_blend_smoothly_across_elbow_and_wrist(scene):
    mesh = scene.meshes[0]
    idx, w = mesh.skin.influences.indices, mesh.skin.influences.weights.astype(np.float64)
    assert np.allclose(w.sum(1), 1.0, atol=1e-6) and w.min() >= 0
    dense = np.zeros((mesh.vertex_count, 3))
    np.add.at(dense, (np.arange(mesh.vertex_count)[:, None], idx), w)
    # Blended, not rigid: vertices share parent and child bone about equally at both joints.
    for parent, child in ((0, 1), (1, 2)):
        shared = (dense[:, parent] > 0.3) & (dense[:, child] > 0.3)
        assert shared.sum() > 100
    # Smooth: smoothstep over 2 × 0.3 units has slope ≤ 1.5 / 0.6 per unit; edges are ≤ 0.05
    # long along the arm, so no edge's weights differ by more than 0.125 + rounding.
    f = mesh.faces
    for a, b in ((0, 1), (1, 2), (2, 0)):
        assert np.abs(dense[f[:, a]] - dense[f[:, b]]).max() <= 0.13


def test_rig_bulge_follows_the_bend_and_the_clip_bends_then_twists(scene):
    rig, mesh = scene.rigs[0], scene.meshes[0]
    times = scene.frame_times()
    sample = rig.clip.sample(times)
    elbow = sample.rotations[:, sample.joint_names.index("elbow")]
    bend = 2 * np.arctan2(np.linalg.norm(elbow[:, :3], axis=1), np.abs(elbow[:, 3]))
    weights = scene.blend_shape_weights(mesh, times)[:, 0]
    # The bulge weight is the bend as a fraction of 120°, at every frame: at the keys by
    # construction, and between them because slerp about a fixed axis interpolates the angle
    # linearly, just as the weight channel is interpolated (rounding only).
    assert np.allclose(weights, bend / np.radians(120.0), atol=1e-9)
    assert np.degrees(bend.max()) == pytest.approx(120.0, abs=1e-9)
    twist = twist_angles(rig.clip, times)
    f = int(np.argmax(twist))
    assert np.degrees(twist[f]) == pytest.approx(180.0, abs=1e-9)
    assert np.degrees(bend[f]) == pytest.approx(120.0, abs=1e-9)

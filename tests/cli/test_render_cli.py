"""`animkit render`: every input kind, PNG and GIF output, user errors as one line + status 2."""

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from animkit_cli.main import cli
from tests.conftest import shared_file

BACKGROUND = np.array([0.18, 0.18, 0.2])


def _run(*args):
    return CliRunner().invoke(cli, ["render", *map(str, args)])


@pytest.fixture(scope="module")
def cube_obj(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "cube.obj"
    v = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = [f"v {x} {y} {z}" for x, y, z in v]
    lines += [f"f {a + 1} {b + 1} {c + 1}\nf {a + 1} {c + 1} {d + 1}" for a, b, c, d in quads]
    path.write_text("\n".join(lines) + "\n")
    return path


def _covered_fraction(png):
    a = np.asarray(Image.open(png).convert("RGB"), np.float64) / 255
    return np.mean(np.abs(a - BACKGROUND).max(-1) > 2 / 255)


def test_render_an_obj_to_png(cube_obj, tmp_path):
    out = tmp_path / "cube.png"
    res = _run(cube_obj, "-o", out, "--size", "96x64", "--quiet")
    assert res.exit_code == 0, res.output
    assert Image.open(out).size == (96, 64)
    # The camera frames the bounding sphere: the cube fills a good part of the picture, never all.
    assert 0.1 < _covered_fraction(out) < 0.9


def test_turntable_writes_a_gif_with_one_frame_per_view(cube_obj, tmp_path):
    out = tmp_path / "turn.gif"
    res = _run(cube_obj, "-o", out, "--size", "48x48", "--turntable", "6", "--shading", "flat", "--quiet")
    assert res.exit_code == 0, res.output
    assert Image.open(out).n_frames == 6


def test_npz_sequence_renders_the_frames_asked_for(tmp_path):
    t = np.linspace(0, 1, 10, dtype=np.float32)
    base = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32)
    positions = base[None] + t[:, None, None] * np.array([0.5, 0, 0], np.float32)
    np.savez(tmp_path / "seq.npz", positions=positions, faces=np.array([[0, 1, 2]], np.int32))
    out = tmp_path / "seq.gif"
    res = _run(tmp_path / "seq.npz", "-o", out, "--frames", "2:7", "--size", "32x32", "--model", "lambert",
               "--lights", "headlight", "--quiet")
    assert res.exit_code == 0, res.output
    assert Image.open(out).n_frames == 5


def test_akc_cache_decodes_only_the_frames_asked_for(tmp_path, monkeypatch):
    cache = pytest.importorskip("animkit.cache")
    # A small waving grid, 16 frames, 4 per group: frames 10:13 live in groups 2 and 3 only.
    u, v = np.meshgrid(np.linspace(-1, 1, 12), np.linspace(-1, 1, 12))
    t = np.arange(16)[:, None, None] / 16
    positions = np.stack([np.broadcast_to(u, (16, 12, 12)), np.broadcast_to(v, (16, 12, 12)),
                          0.2 * np.sin(3 * u + 6 * t)], -1).reshape(16, -1, 3).astype(np.float32)
    idx = np.arange(144).reshape(12, 12)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    path = tmp_path / "wave.akc"
    cache.encode(path, positions, faces, keyframe_interval=4)
    asked = []
    original = cache.CacheReader.__getitem__

    def spy(self, key):
        asked.append(key)
        return original(self, key)

    monkeypatch.setattr(cache.CacheReader, "__getitem__", spy)
    out = tmp_path / "wave.gif"
    res = _run(path, "-o", out, "--frames", "10:13", "--size", "40x40", "--quiet")
    assert res.exit_code == 0, res.output
    assert Image.open(out).n_frames == 3
    assert asked == [slice(10, 13)]


def test_usd_stage_is_baked_and_rendered(tmp_path):
    pytest.importorskip("pxr")
    out = tmp_path / "arm.png"
    res = _run(shared_file("usd", "skel_lbs.usda"), "-o", out, "--frames", "0", "--size", "48x48", "--quiet")
    assert res.exit_code == 0, res.output
    assert _covered_fraction(out) > 0.02


@pytest.mark.parametrize("args,message", [
    (["-o", "{tmp}/x.jpg"], "png or .gif"),
    (["-o", "{tmp}/x.png", "--turntable", "4"], "write a .gif"),
    (["-o", "{tmp}/x.png", "--size", "big"], "--size"),
    (["-o", "{tmp}/x.png", "--frames", "0:2"], "single mesh"),
    (["-o", "{tmp}/missing/x.png"], "does not exist"),
])
def test_user_mistakes_are_one_line_and_status_2(cube_obj, tmp_path, args, message):
    res = _run(cube_obj, *[a.format(tmp=tmp_path) for a in args])
    assert res.exit_code == 2, res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0]

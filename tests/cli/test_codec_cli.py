"""`animkit encode | decode | info` end to end through click."""

import numpy as np
import pytest
from click.testing import CliRunner

from animkit_cli.main import cli
from tests.cache.helpers import expected_reconstruction, grid_mesh, wave


@pytest.fixture()
def sequence_npz(tmp_path):
    rest, faces = grid_mesh(6)
    p = wave(rest, 12)
    path = tmp_path / "seq.npz"
    np.savez(path, positions=p, faces=faces)
    return path, p, faces


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def test_encode_decode_info_round_trip(tmp_path, sequence_npz):
    src, p, faces = sequence_npz
    akc, out = tmp_path / "seq.akc", tmp_path / "out.npz"
    result = run("encode", src, "-o", akc, "--keyframe-interval", 5, "--quiet")
    assert result.exit_code == 0, result.output
    assert "ratio" in result.output and "error bound" in result.output and "measured max error" in result.output
    result = run("decode", akc, "-o", out, "--frames", "2:9")
    assert result.exit_code == 0, result.output
    with np.load(out) as data:
        np.testing.assert_array_equal(data["positions"], expected_reconstruction(akc, p)[2:9])
        np.testing.assert_array_equal(data["faces"], faces)
    result = run("info", akc)
    assert result.exit_code == 0 and "3 groups" in result.output and "16 bits" in result.output


@pytest.mark.parametrize("threads", ["1", "2", "5"])
def test_threads_options_change_neither_the_file_nor_the_frames(tmp_path, sequence_npz, threads):
    # 5 threads: more than the 4 motion frames of the last group of 5 (frames 10, 11 form a group of 2).
    src, p, _ = sequence_npz
    akc, out = tmp_path / f"t{threads}.akc", tmp_path / "out.npz"
    assert run("encode", src, "-o", tmp_path / "serial.akc", "--keyframe-interval", 5, "--threads", 1,
               "--quiet").exit_code == 0
    result = run("encode", src, "-o", akc, "--keyframe-interval", 5, "--threads", threads, "--quiet")
    assert result.exit_code == 0, result.output
    assert akc.read_bytes() == (tmp_path / "serial.akc").read_bytes()
    result = run("decode", akc, "-o", out, "--threads", threads, "--quiet")
    assert result.exit_code == 0, result.output
    with np.load(out) as data:
        np.testing.assert_array_equal(data["positions"], expected_reconstruction(akc, p))


def test_max_error_option_meets_the_bound(tmp_path, sequence_npz):
    src, p, _ = sequence_npz
    akc = tmp_path / "seq.akc"
    assert run("encode", src, "-o", akc, "--max-error", "1e-3").exit_code == 0
    result = run("info", akc, "--json")
    import json

    info = json.loads(result.output)
    assert info["error_bound"] <= 1e-3 and info["bits"] < 16


def test_obj_glob_input(tmp_path):
    import trimesh

    rest, faces = grid_mesh(4)
    p = wave(rest, 3)
    for i, frame in enumerate(p):
        trimesh.Trimesh(frame, faces, process=False).export(tmp_path / f"f{i:02d}.obj")
    akc = tmp_path / "o.akc"
    result = run("encode", str(tmp_path / "f*.obj"), "-o", akc)
    assert result.exit_code == 0, result.output
    from animkit.cache import decode

    # OBJ text keeps ~7 significant digits, so compare within the bound plus that rounding.
    assert np.abs(decode(akc) - p).max() <= 1e-5


@pytest.mark.parametrize("args, message", [
    (["encode", "missing.npz", "-o", "x.akc"], "no such file"),
    (["info", "missing.akc"], "No such file"),
    (["encode", "{src}", "-o", "x.akc", "--bits", "8", "--max-error", "0.1"], "exclude"),
    (["decode", "{akc}", "-o", "out.txt"], "expected an .npz"),
    (["decode", "{akc}", "-o", "out.npz", "--frames", "50:60"], "selects no frame"),
    (["info", "{src}"], "signature"),
    (["decode", "{akc}", "-o", "out.npz", "--threads", "0"], "--threads"),
])
def test_user_mistakes_are_one_line_with_status_2(tmp_path, sequence_npz, monkeypatch, args, message):
    src, _, _ = sequence_npz
    akc = tmp_path / "seq.akc"
    assert run("encode", src, "-o", akc).exit_code == 0
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(cli, [a.format(src=src, akc=akc) for a in args])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert "Traceback" not in result.output


def test_decode_to_usd_uses_the_point_cache_writer(tmp_path, sequence_npz):
    pytest.importorskip("pxr")
    src, p, _ = sequence_npz
    akc, usd = tmp_path / "seq.akc", tmp_path / "seq.usda"
    assert run("encode", src, "-o", akc).exit_code == 0
    result = run("decode", akc, "-o", usd, "--frames", "0:4")
    if result.exit_code == 2 and "not available" in result.output:
        pytest.skip("animkit.io.usd.write_point_cache is not available yet")
    assert result.exit_code == 0, result.output
    assert usd.exists()


def test_several_inputs_go_to_a_folder_with_the_same_bytes(tmp_path, sequence_npz):
    from animkit import cache

    src, p, faces = sequence_npz
    other = tmp_path / "other.npz"
    np.savez(other, positions=p[::-1].copy(), faces=faces)
    out = tmp_path / "out"
    out.mkdir()
    result = run("encode", src, other, "-o", out, "--quiet")
    assert result.exit_code == 0, result.output
    cache.encode(tmp_path / "serial.akc", p, faces)
    assert (out / "seq.akc").read_bytes() == (tmp_path / "serial.akc").read_bytes()
    assert (out / "other.akc").exists()


def test_encode_welds_seams_by_default_and_no_weld_writes_version_2(tmp_path):
    from tests.cache.helpers import split_cube, turning

    cube = split_cube()
    points, faces = cube[0], cube[1]
    src = tmp_path / "cube.npz"
    np.savez(src, positions=turning(points, 6), faces=faces)
    welded, plain = tmp_path / "welded.akc", tmp_path / "plain.akc"
    assert run("encode", src, "-o", welded, "--quiet").exit_code == 0
    assert run("encode", src, "-o", plain, "--no-weld", "--quiet").exit_code == 0
    # 24 vertices on 8 corners: 8 representatives, 16 duplicates, in a 3.0 file; --no-weld is 2.0.
    info = run("info", welded, "--json")
    assert '"version": "3.0"' in info.output and '"duplicates": 16' in info.output, info.output
    assert '"version": "2.0"' in run("info", plain, "--json").output
    # Welding is exact on the grid: both files decode to the same frames.
    from animkit.cache import decode

    np.testing.assert_array_equal(decode(welded), decode(plain))

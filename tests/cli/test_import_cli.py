"""`animkit import`: bake + encode in one step, one .akc per mesh, user mistakes as one line."""

import numpy as np
import pytest
from click.testing import CliRunner

from animkit_cli.main import cli
from tests.conftest import shared_file


def _run(*args):
    return CliRunner().invoke(cli, ["import", *map(str, args)], catch_exceptions=False)


def test_import_one_mesh_writes_one_cache_within_its_bound(tmp_path):
    from animkit import cache
    from animkit.io import usd

    asset = shared_file("usd", "RiggedSimple.usdz")
    out = tmp_path / "rig.akc"
    result = _run(asset, "-o", out, "--bits", "14", "--frames", "5:25", "--quiet")
    assert result.exit_code == 0, result.output
    reader = cache.CacheReader(out)
    assert len(reader) == 20
    scene = usd.load(asset)
    expected = usd.bake(asset, times=usd.time_codes(scene)[5:25])[scene.meshes[0].path]
    # Decoded within the grid's bound of what bake gives (half a step per coordinate).
    assert np.abs(cache.decode(out).astype(np.float64) - expected).max() <= float(np.max(reader.error_bound)) * (1 + 1e-6)
    assert "ratio" in result.output


def test_import_several_meshes_writes_one_cache_each_beside_out(tmp_path):
    result = _run(shared_file("usd", "skel_dqs.usda"), "-o", tmp_path / "arm.akc", "--method", "lbs", "--quiet")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "arm_Mesh.akc", "arm_MeshWithFaceVaryingNormals.akc", "arm_MeshWithNormals.akc"]


def test_import_a_point_cache_usd(tmp_path):
    from animkit import cache
    from animkit.io import usd

    positions = np.random.default_rng(1).normal(size=(3, 4, 3)).astype(np.float32)
    usd.write_point_cache(tmp_path / "pc.usdc", {"quad": positions}, [0, 1 / 24, 2 / 24],
                          faces=np.array([[0, 1, 2], [0, 2, 3]]))
    result = _run(tmp_path / "pc.usdc", "-o", tmp_path / "pc.akc", "--mesh", "/Root/quad", "--quiet")
    assert result.exit_code == 0, result.output
    bound = float(np.max(cache.CacheReader(tmp_path / "pc.akc").error_bound))
    assert np.abs(cache.decode(tmp_path / "pc.akc") - positions).max() <= bound * (1 + 1e-6)


@pytest.mark.parametrize("args, message", [
    (["missing.usda"], "does not exist"),
    (["{asset}", "--mesh", "/Nope"], "'/Nope' is not a mesh"),
    (["{asset}", "--frames", "40:50"], "selects none"),
    (["{asset}", "--frames", "x"], "--frames"),
])
def test_import_user_mistakes_are_one_line_exit_2(tmp_path, args, message):
    asset = shared_file("usd", "skel_lbs.usda")
    args = [a.format(asset=asset) for a in args]
    result = CliRunner().invoke(cli, ["import", *args, "-o", str(tmp_path / "o.akc")])
    assert result.exit_code == 2
    assert message in result.output and "Traceback" not in result.output
    assert not list(tmp_path.iterdir())

"""The reference images of ../shared/data/render (Mesa llvmpipe, GL 4.5) reproduced exactly."""

import dataclasses

import numpy as np
import pytest

from animkit.render import Material, render
from tests.conftest import shared_file
from tests.render.scenes import load_mesh, psnr, reference_scene

VARIANTS = {
    "gooch_pixel": ("gooch", "pixel"),
    "lambert_pixel": ("lambert", "pixel"),
    "gooch_flat": ("gooch", "flat"),
    "gooch_gouraud": ("gooch", "vertex"),
}


@pytest.fixture(scope="module")
def spot():
    return load_mesh("spot")


def _render_reference(spot, size, variant):
    kwargs, scene = reference_scene(size)
    model, shading = VARIANTS[variant]
    kwargs["material"] = Material(model, scene["surface_color"])
    return render(spot["positions"], spot["faces"], model=spot["model"], shading=shading, **kwargs)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_spot_256_matches_llvmpipe(spot, variant):
    result = _render_reference(spot, 256, variant)
    ref = np.load(shared_file("render", "ref", f"spot_256_{variant}.npy"))
    prim = np.load(shared_file("render", "ref", "spot_256_prim.npy"))
    # The bar is 50 dB; with peak 1.0 a single wrong silhouette pixel would cost ~48 dB,
    # so this also pins the coverage. Measured: 79-105 dB (float32 shading round-off only).
    assert psnr(result.color, ref) >= 50
    # Same coverage "up to a handful of edge pixels"; in fact identical (same fixed-point rule).
    assert np.count_nonzero(result.mask != (prim >= 0)) <= 4
    assert np.count_nonzero(result.triangle != prim) <= 4
    assert result.color.dtype == np.float32 and result.color.shape == (256, 256, 3)


def test_spot_256_depth_is_the_window_depth_of_the_reference(spot):
    result = _render_reference(spot, 256, "gooch_pixel")
    zwin = np.load(shared_file("render", "ref", "spot_256_zwin.npy"))
    # llvmpipe interpolates z in float32: a few float32 ulps of depth values near 0.97.
    covered = result.mask
    np.testing.assert_allclose(result.depth[covered], zwin[covered], rtol=0, atol=2e-5)
    assert (result.depth[~covered] == 1.0).all()


def test_spot_512_per_pixel_gooch_matches_llvmpipe(spot):
    result = _render_reference(spot, 512, "gooch_pixel")
    ref = np.load(shared_file("render", "ref", "spot_512_gooch_pixel.npy"))
    prim = np.load(shared_file("render", "ref", "spot_512_prim.npy"))
    assert psnr(result.color, ref) >= 50
    assert np.count_nonzero(result.mask != (prim >= 0)) <= 4
    assert np.count_nonzero(result.triangle != prim) <= 4


def test_default_normals_are_area_weighted_like_the_reference(spot):
    # Passing the npz's float32 vertex normals or letting render compute them gives the same
    # image up to float32 rounding of the normals.
    kwargs, _ = reference_scene(128)
    a = render(spot["positions"], spot["faces"], model=spot["model"], **kwargs)
    b = render(spot["positions"], spot["faces"], model=spot["model"], normals=spot["vertex_normals"], **kwargs)
    assert psnr(a.color, b.color) >= 80


def test_render_result_is_frozen(spot):
    kwargs, _ = reference_scene(16)
    result = render(spot["positions"], spot["faces"], model=spot["model"], **kwargs)
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.color = None

"""PNG/GIF writing and the cameras that frame a bounding box."""

import numpy as np
import pytest
from PIL import Image

from animkit.errors import InputError
from animkit.render import camera
from animkit.render.image import to_uint8, write_gif, write_png
from tests.conftest import shared_file


def test_png_quantization_is_the_reference_pngs(tmp_path):
    # The reference PNGs are round(clip(linear, 0, 1) * 255) of the float images: ours must be
    # identical pixel for pixel.
    ref = np.load(shared_file("render", "ref", "spot_256_gooch_pixel.npy"))
    out = tmp_path / "spot.png"
    write_png(out, ref)
    ours = np.asarray(Image.open(out))
    theirs = np.asarray(Image.open(shared_file("render", "ref", "spot_256_gooch_pixel.png")).convert("RGB"))
    np.testing.assert_array_equal(ours, theirs)


def test_to_uint8_clamps_rounds_and_zeroes_nan():
    img = np.array([[[-0.5, 0.5 / 255, 1.5 / 255], [1.0, 7.0, np.nan]]], np.float32)
    np.testing.assert_array_equal(to_uint8(img), [[[0, 0, 2], [255, 255, 0]]])


def test_gif_has_every_frame_at_the_frame_rate(tmp_path):
    frames = [np.full((8, 10, 3), v, np.float32) for v in (0.1, 0.5, 0.9)]
    out = tmp_path / "a.gif"
    write_gif(out, frames, fps=25)
    gif = Image.open(out)
    assert gif.n_frames == 3 and gif.size == (10, 8)
    assert gif.info["duration"] == 40


def test_image_writers_reject_bad_input(tmp_path):
    with pytest.raises(InputError, match="rgb"):
        write_png(tmp_path / "x.png", np.zeros((4, 4)))
    with pytest.raises(InputError, match="frames"):
        write_gif(tmp_path / "x.gif", [np.zeros((4, 4, 3)), np.zeros((5, 4, 3))], fps=10)
    with pytest.raises(InputError, match="fps"):
        write_gif(tmp_path / "x.gif", [np.zeros((4, 4, 3))], fps=0)
    assert not list(tmp_path.iterdir()), "a failed write leaves no file behind"


@pytest.mark.parametrize("size", [(64, 64), (160, 90), (90, 160)])
def test_framing_keeps_the_whole_box_in_view(size):
    lo, hi = np.array([-0.3, 2.0, -5.0]), np.array([0.9, 2.4, 1.0])
    width, height = size
    for view, proj in camera.turntable(lo, hi, width, height, 5):
        corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        clip = corners @ (proj @ view).T
        ndc = clip[:, :3] / clip[:, 3:]
        assert (clip[:, 3] > 0).all()
        assert (np.abs(ndc) <= 1).all()
        # ... and fills it: some corner touches an edge of the view, within the 8% margin.
        assert np.abs(ndc[:, :2]).max() == pytest.approx(1 / 1.08, abs=1e-9)

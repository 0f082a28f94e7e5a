"""Damaged or wrong .npz inputs are FormatErrors naming the file, never a zipfile traceback."""

import numpy as np
import pytest

from animkit.errors import FormatError
from animkit.io.meshes import load_sequence


def _good(tmp_path):
    path = tmp_path / "good.npz"
    np.savez_compressed(path, positions=np.zeros((2, 3, 3), np.float32), faces=np.array([[0, 1, 2]], np.int32))
    return path


@pytest.mark.parametrize("cut", [0, 10, 100, -20])
def test_truncated_npz_is_a_format_error(tmp_path, cut):
    data = _good(tmp_path).read_bytes()
    bad = tmp_path / "bad.npz"
    bad.write_bytes(data[:cut] if cut else b"not an archive at all")
    with pytest.raises(FormatError, match="bad.npz"):
        load_sequence(str(bad))


def test_a_plain_npy_array_is_not_a_sequence(tmp_path):
    path = tmp_path / "one.npz"
    with open(path, "wb") as f:
        np.save(f, np.zeros((2, 3)))
    with pytest.raises(FormatError, match="single .npy array"):
        load_sequence(str(path))


def test_good_npz_still_loads(tmp_path):
    seq = load_sequence(str(_good(tmp_path)))
    assert seq["positions"].shape == (2, 3, 3) and seq["positions"].dtype == np.float32


def test_a_file_that_is_no_archive_says_so_not_pickle(tmp_path):
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"junk")
    with pytest.raises(FormatError, match="no zip signature"):
        load_sequence(str(bad))

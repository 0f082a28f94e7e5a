"""The committed version-1.0 files keep decoding to their committed arrays, forever."""

from pathlib import Path

import numpy as np
import pytest

import animkit.cache as cache
from animkit.cache import reference

FOLDER = Path(__file__).resolve().parents[2] / "data_formats" / "conformance"
FILES = sorted(FOLDER.glob("*.akc"))


def test_conformance_folder_is_populated():
    assert len(FILES) >= 8


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_conformance_file_decodes_to_expected_arrays(path):
    expected = np.load(path.with_suffix(".expected.npz"))
    with cache.CacheReader(path) as reader:
        np.testing.assert_array_equal(reader.read(), expected["positions"])
        np.testing.assert_array_equal(reader.faces, expected["faces"])
        if "normals" in expected:
            np.testing.assert_array_equal(reader.normals(), expected["normals"])
        if "uvs" in expected:
            np.testing.assert_array_equal(reader.uvs, expected["uvs"])
    np.testing.assert_array_equal(reference.decode(path), expected["positions"])

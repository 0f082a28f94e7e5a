"""The committed conformance files (versions 1.0, 2.0 and 3.0) keep decoding to their committed arrays, forever."""

import struct
from pathlib import Path

import numpy as np
import pytest

import animkit.cache as cache
from animkit.cache import reference

FOLDER = Path(__file__).resolve().parents[2] / "data_formats" / "conformance"
FILES = sorted(FOLDER.glob("*.akc"))
# Offset of the FACE payload's first byte: signature 8, HEAD chunk 12 + 84 + 4, FACE chunk head 12.
FACE_METHOD_AT = 8 + 12 + 84 + 4 + 12


def file_version(path):
    data = path.read_bytes()
    return struct.unpack_from("<HH", data, 8 + 12)[0], data[FACE_METHOD_AT]


def test_conformance_folder_is_populated():
    assert len(FILES) >= 14


def test_both_versions_and_both_face_methods_are_covered():
    # 1.0 files use the delta FACE method (first byte = plane count 1..4); 2.0 files named v2_*
    # the cache method (0x81). A 1.0 file rewritten by a newer encoder would fail here.
    # 3.0 files named v3_* (the WELD chunk) use the cache method too.
    for path in FILES:
        major, method = file_version(path)
        if path.stem.startswith("v2_"):
            assert (major, method) == (2, 0x81), path.name
        elif path.stem.startswith("v3_"):
            assert (major, method) == (3, 0x81), path.name
        else:
            assert major == 1 and 1 <= method <= 4, path.name
    assert sum(p.stem.startswith("v2_") for p in FILES) >= 6
    assert sum(p.stem.startswith("v3_") for p in FILES) >= 3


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
    np.testing.assert_array_equal(reference.faces(path), expected["faces"].reshape(-1, 3))

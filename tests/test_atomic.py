"""Outputs appear whole or not at all, with the permissions a plain open() would give."""

import os
import stat

import pytest

from animkit.atomic import atomic_path, atomic_write
from animkit.errors import InputError


def test_failed_write_leaves_no_file_and_keeps_the_old_one(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as f:
            f.write(b"half")
            raise RuntimeError("boom")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_successful_write_honours_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_write(tmp_path / "a.bin") as f:
            f.write(b"x")
        with atomic_path(tmp_path / "b.usda") as tmp:
            assert tmp.suffix.endswith(".usda")
            tmp.write_text("#usda 1.0\n")
    finally:
        os.umask(old)
    for name in ("a.bin", "b.usda"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "b.usda"]


def test_missing_folder_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        with atomic_write(tmp_path / "nope" / "x.bin"):
            pass

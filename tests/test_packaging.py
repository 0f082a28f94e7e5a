"""The package is laid out as pyproject.toml says, and the error hierarchy is as promised."""

import tomllib
from pathlib import Path

import pytest

from animkit import errors

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed_in_pyproject():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(config["tool"]["setuptools"]["packages"])
    on_disk = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for p in (ROOT / "animkit").rglob("__init__.py")
    }
    assert on_disk - listed == set(), "add these packages to [tool.setuptools] packages"
    assert "animkit_cli" in listed and (ROOT / "cli" / "__init__.py").exists()


@pytest.mark.parametrize("cls", [errors.InputError, errors.FormatError, errors.ChecksumError])
def test_value_errors_are_animkit_errors_and_value_errors(cls):
    assert issubclass(cls, errors.AnimkitError)
    assert issubclass(cls, ValueError)
    with pytest.raises(ValueError):
        raise cls("x")


def test_missing_dependency_names_the_extra():
    with pytest.raises(errors.MissingDependencyError, match=r"animkit\[dask\]"):
        errors.require("surely_not_an_installed_module_xyz", feature="the Dask scheduler", extra="dask")


def test_math_imports_nothing_of_animkit_but_errors_and_native():
    """The math core stands alone: only the error classes and the compiled-kernel loader."""
    for folder in ("math", "native"):
        for path in (ROOT / "animkit" / folder).glob("*.py"):
            for line in path.read_text().splitlines():
                line = line.strip()
                if line.startswith(("import animkit", "from animkit")):
                    allowed = ("from animkit.errors import", "from animkit import native")
                    assert line.startswith(allowed), f"{path.name}: {line}"


@pytest.mark.parametrize(
    "module, allowed",
    [("pxr", {"animkit/io/usd.py"}), ("trimesh", {"animkit/io/meshes.py"}), ("click", set())],
)
def test_heavy_imports_stay_behind_their_boundary(module, allowed):
    """pxr only in io/usd.py, trimesh only in io/meshes.py, click never in the library."""
    offenders = []
    for path in (ROOT / "animkit").rglob("*.py"):
        rel = path.relative_to(ROOT).as_posix()
        for line in path.read_text().splitlines():
            words = line.strip().split()
            if len(words) >= 2 and words[0] in ("import", "from") and words[1].split(".")[0] == module:
                if rel not in allowed:
                    offenders.append(f"{rel}: {line.strip()}")
    assert offenders == []

"""Meshes and vertex sequences from files: .obj / .ply (through trimesh) and .npz.

The only module that imports trimesh. Meshes are loaded with ``process=False`` so vertex order
and count are exactly the file's (trimesh would otherwise merge duplicates and drop unused
vertices, breaking the fixed connectivity a vertex cache relies on).
"""

import glob
import os

import zipfile
import zlib

import numpy as np

from animkit.errors import FormatError, InputError

MESH_SUFFIXES = (".obj", ".ply")


def _faces(array, name, path):
    faces = np.asarray(array)
    if faces.ndim != 2 or faces.shape[1] != 3 or (faces.size and faces.dtype.kind not in "iu"):
        raise FormatError(f"{path}: '{name}' must be an integer (T, 3) array, got {faces.dtype} {faces.shape}")
    return faces.astype(np.int32)


def _trimesh_load(path):
    import trimesh

    try:
        mesh = trimesh.load(path, process=False, force="mesh", maintain_order=True)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise FormatError(f"{path}: cannot read mesh ({exc})") from None
    vertices = np.asarray(mesh.vertices, dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.int32).reshape(-1, 3)
    if vertices.ndim != 2 or vertices.shape[0] == 0:
        raise FormatError(f"{path}: the mesh has no vertices")
    uvs = None
    visual = getattr(mesh, "visual", None)
    uv = getattr(visual, "uv", None)
    if uv is not None and np.shape(uv) == (vertices.shape[0], 2):
        uvs = np.asarray(uv, dtype=np.float32)
    return vertices, faces, uvs


def load_mesh(path):
    """(vertices float32 (V, 3), faces int32 (T, 3)) of an .obj, .ply or .npz file."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError(f"mesh {path!r}: no such file")
    if path.lower().endswith(".npz"):
        seq = _load_npz(path)
        return seq["positions"][0], seq["faces"]
    if not path.lower().endswith(MESH_SUFFIXES):
        raise InputError(f"mesh {path!r}: expected a .obj, .ply or .npz file")
    vertices, faces, _ = _trimesh_load(path)
    return vertices, faces


def _load_npz(path):
    # A damaged archive fails in zipfile or zlib, at open or only when an array is read.
    try:
        return _read_npz(path)
    except FormatError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise FormatError(f"{path}: not a readable .npz file ({type(exc).__name__}: {exc})") from None


def _read_npz(path):
    with open(path, "rb") as handle:
        magic = handle.read(6)
    if not magic.startswith(b"PK") and not magic.startswith(b"\x93NUMPY"):
        # np.load would call anything else a pickle, which misleads.
        raise FormatError(f"{path}: not an .npz archive (no zip signature at the start)")
    data = np.load(path, allow_pickle=False)
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise FormatError(f"{path}: a single .npy array, not an .npz archive with 'positions' and 'faces'")
    with data:
        names = set(data.files)
        points = "positions" if "positions" in names else "vertices" if "vertices" in names else None
        if points is None or "faces" not in names:
            raise FormatError(f"{path}: expected arrays 'positions' (F, V, 3) and 'faces' (T, 3), found {sorted(names)}")
        positions = np.asarray(data[points])
        if positions.ndim == 2:
            positions = positions[None]
        if positions.ndim != 3 or positions.shape[2] != 3 or positions.dtype.kind != "f":
            raise FormatError(f"{path}: '{points}' must be a float (F, V, 3) array, got {positions.dtype} {positions.shape}")
        out = {"positions": positions.astype(np.float32, copy=False),
               "faces": _faces(data["faces"], "faces", path)}
        for name, width in (("normals", 3), ("uvs", 2)):
            if name in names:
                value = np.asarray(data[name], dtype=np.float32)
                if value.shape[-1] != width or value.shape[-2] != positions.shape[1]:
                    raise FormatError(f"{path}: '{name}' must have shape (V, {width}) or (F, V, {width}), got {value.shape}")
                out[name] = value
    return out


def load_sequence(input):
    """dict(positions=(F, V, 3) float32, faces=(T, 3) int32[, normals][, uvs]).

    ``input`` is an .npz (arrays ``positions`` and ``faces``, optional ``normals`` (F, V, 3) and
    ``uvs`` (V, 2)), or a glob / list of .obj or .ply files, one frame each, sorted by name, that
    must share vertex count and faces.
    """
    if isinstance(input, (list, tuple)):
        paths = [os.fspath(p) for p in input]
    else:
        text = os.fspath(input)
        if text.lower().endswith(".npz"):
            if not os.path.exists(text):
                raise InputError(f"input {text!r}: no such file")
            return _load_npz(text)
        paths = sorted(glob.glob(text)) if glob.has_magic(text) else [text]
    if not paths or not all(os.path.exists(p) for p in paths):
        raise InputError(f"input {input!r}: no such file(s)")
    if not all(p.lower().endswith(MESH_SUFFIXES) for p in paths):
        raise InputError(f"input {input!r}: expected an .npz or .obj/.ply files")
    frames, faces0, uvs0 = [], None, None
    for i, path in enumerate(paths):
        vertices, faces, uvs = _trimesh_load(path)
        if faces0 is None:
            faces0, uvs0 = faces, uvs
        elif vertices.shape != frames[0].shape or not np.array_equal(faces, faces0):
            raise InputError(f"input frame {i} ({path}): vertex count or faces differ from frame 0 "
                             f"({vertices.shape[0]} vs {frames[0].shape[0]} vertices)")
        frames.append(vertices)
    out = {"positions": np.stack(frames), "faces": faces0}
    if uvs0 is not None:
        out["uvs"] = uvs0
    return out

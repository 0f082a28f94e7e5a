"""How the conformance files were made (version 1.0 by animkit 0.1.0, then versions 2.0 and 3.0).

Run as python data_formats/conformance/make_conformance.py; the files it wrote are committed and
never rewritten: the script only writes files that do not exist yet, and only the cases of the
versions the library now writes (``cases_2_0`` for meshes without coincident vertices,
``cases_3_0`` for welded ones). ``cases_1_0`` records how the 1.0 files were made;
this version cannot remake them (it writes 2.0), so a missing 1.0 file is an error. Each NAME.akc has NAME.expected.npz with the
decoded `positions` (F, V, 3) float32 (computed by the slow reference decoder
animkit/cache/reference.py, and equal to the encoder's own reconstruction), `faces`, and
`normals`/`uvs` where the file stores them. Inputs are made here from fixed formulas (no data
files).
"""

from pathlib import Path

import numpy as np

import animkit.cache as cache
from animkit.cache import reference

HERE = Path(__file__).resolve().parent


def grid_mesh(n):
    """An n×n vertex grid in the xz plane, two triangles per cell."""
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).reshape(-1)
    quads = np.stack([a, a + n, a + 1, a + 1, a + n, a + n + 1], axis=1).reshape(-1, 3)
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    rest = np.stack([u.reshape(-1), np.zeros(n * n), v.reshape(-1)], axis=1)
    return rest, quads


def wave(rest, frames):
    t = np.arange(frames)[:, None]
    out = np.repeat(rest[None], frames, axis=0)
    out[..., 1] = 0.2 * np.sin(6.0 * rest[None, :, 0] + 0.4 * t) * np.cos(3.0 * rest[None, :, 2] - 0.3 * t)
    out[..., 0] += 0.05 * t
    return out.astype(np.float32)


def fan_with_isolated_vertex():
    """A non-manifold fan (5 triangles on edge 0-1), an isolated vertex (7) and a degenerate triangle."""
    fan = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 0, 5], [0, 1, 6], [2, 2, 3]])
    pts = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1], [0.5, 0, -1],
                    [0.5, 0.7, 0.7], [3, 3, 3]], np.float64)
    moving = np.stack([pts + [0.1 * k, 0.05 * k * k, 0] for k in range(6)]).astype(np.float32)
    return moving, fan


def quad_4bit():
    """The worked example of akc.md: a unit quad whose vertex 3 moves, on a 4-bit grid."""
    return dict(positions=np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
                                    [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]]], np.float32),
                faces=np.array([[0, 1, 2], [2, 1, 3]]), bits=4)


def grid_normals_uvs(rest, faces):
    """Four wave frames with constant stored normals and the grid's own UVs."""
    normals = np.broadcast_to(np.float32([0, 0.6, 0.8]), (4,) + rest.shape).copy()
    return dict(positions=wave(rest, 4), faces=faces, normals=normals, uvs=rest[:, [0, 2]].astype(np.float32))


def one_vertex_one_frame():
    return dict(positions=np.float32([[[1.5, -2.0, 3.25]]]), faces=np.zeros((0, 3), np.int64))


def split_cube():
    """A cube as glTF stores it: each of its 6 faces has its own 4 vertices (24 vertices on 8
    corners, 6 connected pieces), with per-face normals and UVs, so every corner is a seam."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    corner_of = np.array(quads).reshape(-1)                      # vertex 4·f + k is corner quads[f][k]
    local = np.array([[0, 1, 2], [0, 2, 3]])
    faces = (4 * np.arange(6)[:, None, None] + local[None]).reshape(-1, 3)
    uvs = np.tile(np.float32([[0, 0], [1, 0], [1, 1], [0, 1]]), (6, 1)) * 0.25
    uvs += np.repeat(np.float32([[0, 0], [0.25, 0], [0.5, 0], [0, 0.5], [0.25, 0.5], [0.5, 0.5]]), 4, axis=0)
    normal_of_face = np.float32([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]])
    return corners[corner_of], faces, uvs, np.repeat(normal_of_face, 4, axis=0)


def turning(points, frames):
    """The points turned about z by 0.15 rad per frame and stretched along x."""
    t = np.arange(frames)[:, None]
    c, s = np.cos(0.15 * t), np.sin(0.15 * t)
    x, y = points[None, :, 0] * (1 + 0.1 * t), points[None, :, 1]
    return np.stack([c * x - s * y, s * x + c * y, np.broadcast_to(points[:, 2], x.shape)], axis=-1).astype(np.float32)


def cases_1_0():
    rest, faces = grid_mesh(6)
    yield "quad_4bit", quad_4bit()
    yield "grid_wave_k4", dict(positions=wave(rest, 10), faces=faces, keyframe_interval=4)
    yield "grid_wave_one_group_extrapolate", dict(positions=wave(rest, 7), faces=faces,
                                                  keyframe_interval=0, temporal="extrapolate", bits=12)
    yield "grid_wave_average_intra", dict(positions=wave(rest, 5), faces=faces, spatial="average",
                                          temporal="intra", bits=10)
    moving, fan = fan_with_isolated_vertex()
    yield "fan_isolated_k3", dict(positions=moving, faces=fan, keyframe_interval=3)
    yield "grid_normals_uvs", grid_normals_uvs(rest, faces)
    # Added with motion mode 3 (rigid), same version 1.0.
    yield "grid_wave_rigid", dict(positions=wave(rest, 9), faces=faces, keyframe_interval=5,
                                  spatial="rigid", temporal="previous")
    yield "one_vertex_one_frame", one_vertex_one_frame()


def cases_2_0():
    """Version 2.0: the FACE chunk's cache method, every symbol kind, on the shapes of 1.0's files."""
    rest, faces = grid_mesh(6)
    yield "v2_quad_4bit", quad_4bit()
    # Grid order: symbols new, cache, neighbour of corner 0 and explicit.
    yield "v2_grid_wave_k4", dict(positions=wave(rest, 10), faces=faces, keyframe_interval=4)
    # Triangles shuffled and their corners rotated (a fixed permutation written out below, so
    # the script does not depend on a random generator): mostly explicit corners with negative
    # residuals, and neighbours of the previous corner.
    order = (np.arange(len(faces)) * 19) % len(faces)
    shuffled = np.array([np.roll(faces[i], -(i % 3)) for i in order])
    yield "v2_grid_shuffled_rigid", dict(positions=wave(rest, 6), faces=shuffled, spatial="rigid",
                                          temporal="previous", bits=12)
    moving, fan = fan_with_isolated_vertex()
    yield "v2_fan_isolated_k3", dict(positions=moving, faces=fan, keyframe_interval=3)
    yield "v2_grid_normals_uvs", grid_normals_uvs(rest, faces)
    yield "v2_one_vertex_one_frame", one_vertex_one_frame()


def cases_3_0():
    """Version 3.0: the WELD chunk (coincident vertices coded once) on the split cube."""
    cube, faces, uvs, normals = split_cube()
    yield "v3_cube_split_k4", dict(positions=turning(cube, 10), faces=faces, keyframe_interval=4)
    # Two extra vertices: 24 equals corner 0 in every frame (welded, its triangle becomes
    # degenerate), 25 only in frame 0 (not welded); rigid motion, 12 bits.
    extra = np.concatenate([cube, cube[:1], cube[:1]])
    moving = turning(extra, 6)
    moving[1:, 25, 2] += np.float32(0.3)
    extra_faces = np.concatenate([faces, [[24, 1, 2], [25, 5, 6]]])
    yield "v3_cube_extra_rigid", dict(positions=moving, faces=extra_faces, spatial="rigid", temporal="previous",
                                      bits=12)
    rotation = turning(normals, 4)
    yield "v3_cube_normals_uvs", dict(positions=turning(cube, 4), faces=faces, uvs=uvs,
                                      normals=rotation / np.linalg.norm(rotation, axis=-1, keepdims=True))


def main():
    for name, _ in cases_1_0():
        if not (HERE / f"{name}.akc").exists():
            raise SystemExit(f"{name}.akc (version 1.0) is missing: restore it from git, it cannot be remade")
    for name, kwargs in (*cases_2_0(), *cases_3_0()):
        path = HERE / f"{name}.akc"
        if path.exists():
            continue  # committed conformance files are never rewritten
        positions, faces = kwargs.pop("positions"), kwargs.pop("faces")
        cache.encode(path, positions, faces, **kwargs)
        expected = {"positions": reference.decode(path), "faces": np.asarray(faces, np.int32)}
        with cache.CacheReader(path) as reader:
            if reader.has_normals:
                expected["normals"] = reader.normals()
            if reader.uvs is not None:
                expected["uvs"] = reader.uvs
        np.savez(HERE / f"{name}.expected.npz", **expected)
        print(f"{path.name}: {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()

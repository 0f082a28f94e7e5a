"""Inputs shared by the codec tests: small meshes made in code, and the encoder's expected
reconstruction derived from the quantization formula of data_formats/akc.md."""

import numpy as np

from animkit.cache.reader import CacheReader


def grid_mesh(n):
    """n×n vertices in the xz plane, two counter-clockwise triangles per cell."""
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).reshape(-1)
    faces = np.stack([a, a + n, a + 1, a + 1, a + n, a + n + 1], axis=1).reshape(-1, 3)
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    rest = np.stack([u.reshape(-1), np.zeros(n * n), v.reshape(-1)], axis=1)
    return rest, faces


def wave(rest, frames, dtype=np.float32):
    t = np.arange(frames)[:, None]
    out = np.repeat(rest[None], frames, axis=0)
    out[..., 1] = 0.2 * np.sin(6.0 * rest[None, :, 0] + 0.4 * t) * np.cos(3.0 * rest[None, :, 2] - 0.3 * t)
    out[..., 0] += 0.05 * t
    return out.astype(dtype)


def expected_reconstruction(path, positions):
    """What the spec says the decoder must return: lo + round((p - lo) / step) * step, as float32."""
    with CacheReader(path) as reader:
        lo, step = np.array(reader.header.lo), reader.header.step
    p = np.asarray(positions, dtype=np.float64)
    q = np.zeros(p.shape) if step == 0 else np.rint((p - lo) / step)
    return (lo + q * step).astype(np.float32)


def submesh(positions, faces, triangle_count):
    """The first ``triangle_count`` triangles and the vertices they use, renumbered."""
    f = np.asarray(faces)[:triangle_count]
    used = np.unique(f)
    remap = np.full(positions.shape[1], -1)
    remap[used] = np.arange(used.size)
    return positions[:, used], remap[f]

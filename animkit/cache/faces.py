"""The FACE chunk: how a cache stores its connectivity (the triangle list, in the caller's order)."""

import numpy as np

from animkit.errors import FormatError

from . import entropy


def encode_faces(faces, level):
    """FACE payload: the flattened indices as zigzagged differences, byte planes, zstd."""
    flat = faces.reshape(1, -1, 1).astype(np.int64)
    data, planes = entropy.to_planes(np.diff(flat, axis=1, prepend=0)[0])
    return bytes([planes]) + entropy.compress(data, level)


def decode_faces(payload, header):
    """(T, 3) int32 triangles from a FACE payload, every index checked against the vertex count."""
    t, v = header.triangle_count, header.vertex_count
    if len(payload) < 1 or not 1 <= payload[0] <= entropy.MAX_PLANES:
        raise FormatError("FACE: missing or invalid byte plane count")
    planes = payload[0]
    raw = entropy.decompress(payload[1:], planes * 3 * t, "FACE")
    faces = np.cumsum(entropy.from_planes(raw, planes, (3 * t, 1)).reshape(-1))
    if faces.size and (faces.min() < 0 or faces.max() >= v):
        raise FormatError(f"FACE: vertex index outside 0..{v - 1}")
    return faces.reshape(t, 3).astype(np.int32)

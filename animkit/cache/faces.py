"""The FACE chunk: how a cache stores its connectivity (the triangle list, in the caller's order).

Two methods (data_formats/akc.md §FACE), told apart by the payload's first byte:

- *delta* (the only one of version 1.0; first byte 1..4 = its plane count): the flattened
  indices as zigzagged differences, byte planes, zstd. 14.7 bits per triangle on the horse,
  25.9 on samba.
- *cache* (versions 2.0 and later, first byte 0x81): every corner coded against what the decoder already
  knows: the next never-seen vertex, the 4 most recently used vertices, the recent neighbours
  of the previous corner (or of corner 0), else an explicit difference from the last explicit
  vertex at the same corner position. Triangle order and corner order are the caller's, so the
  decoded list is exactly the input. 9.5 bits per triangle on the horse, 19.4 on samba (whose
  triangle order is scattered: what remains is mostly the information of that order).

The encoder writes the cache method; readers decode both. The cache method is sequential per
corner: it runs in the compiled kernel animkit/native/_faces.c; the pure-Python twins below are
the reference and the fallback (a test requires both to be equal).
"""

import struct

import numpy as np

from animkit import native
from animkit.errors import FormatError

from . import entropy

_native = native.load("_faces")

CACHE_METHOD = 0x81
CACHE_HEAD = struct.Struct("<BBI")   # method, residual planes P, explicit count E
CACHE = 4
WINDOW = 16
SYM_NEW, SYM_CACHE, SYM_NEAR_PREV, SYM_NEAR_FIRST, SYM_END = 0, 1, 1 + CACHE, 1 + CACHE + WINDOW, 1 + CACHE + 2 * WINDOW
SYM_EXPLICIT = 255
#: Decoder error codes of the kernel and the twin → what went wrong.
ERRORS = {-2: "more explicit corners than residuals", -3: "explicit residual outside 32 bits",
          -4: "unknown corner symbol", -5: "corner symbol refers to an empty cache slot or neighbour",
          -6: "vertex index outside 0..V-1", -7: "residuals left over after the last corner"}


def encode_faces(faces, level):
    """FACE payload (cache method) for (T, 3) indices already checked to lie in 0..V-1."""
    faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    # The kernel's tables need only cover the indices used (V itself is not passed in).
    symbols, residuals = cache_encode(faces, int(faces.max()) + 1 if faces.size else 1)
    data, planes = entropy.to_planes(residuals.reshape(-1, 1))
    return CACHE_HEAD.pack(CACHE_METHOD, planes, residuals.size) + entropy.compress(symbols.tobytes() + data, level)


def decode_faces(payload, header):
    """(T, 3) int32 triangles from a FACE payload, every index checked against the vertex count."""
    t, v = header.triangle_count, header.vertex_count
    if len(payload) < 1:
        raise FormatError("FACE: empty payload")
    if payload[0] == CACHE_METHOD and header.version[0] >= 2:
        return _decode_cache_payload(payload, t, v)
    if not 1 <= payload[0] <= entropy.MAX_PLANES:
        raise FormatError(f"FACE: unknown method byte {payload[0]:#x} for version {header.version[0]}."
                          f"{header.version[1]} (expected a plane count 1..4"
                          + (" or 0x81)" if header.version[0] >= 2 else ")"))
    planes = payload[0]
    raw = entropy.decompress(payload[1:], planes * 3 * t, "FACE")
    faces = np.cumsum(entropy.from_planes(raw, planes, (3 * t, 1)).reshape(-1))
    if faces.size and (faces.min() < 0 or faces.max() >= v):
        raise FormatError(f"FACE: vertex index outside 0..{v - 1}")
    return faces.reshape(t, 3).astype(np.int32)


def _decode_cache_payload(payload, t, v):
    if len(payload) < CACHE_HEAD.size:
        raise FormatError("FACE: cache method header truncated")
    _, planes, explicit = CACHE_HEAD.unpack_from(payload)
    if not 1 <= planes <= entropy.MAX_PLANES or explicit > 3 * t:
        raise FormatError(f"FACE: residual planes {planes} (expected 1..4) or explicit count {explicit} "
                          f"(expected at most 3T = {3 * t})")
    raw = entropy.decompress(payload[CACHE_HEAD.size:], 3 * t + planes * explicit, "FACE")
    symbols = np.frombuffer(raw, np.uint8, 3 * t)
    residuals = entropy.from_planes(raw[3 * t:], planes, (explicit, 1)).reshape(-1)
    if int(np.count_nonzero(symbols == SYM_EXPLICIT)) != explicit:
        raise FormatError(f"FACE: {explicit} explicit residuals stored, but the symbols ask for "
                          f"{int(np.count_nonzero(symbols == SYM_EXPLICIT))}")
    faces, code, where = cache_decode(symbols, residuals, v)
    if code:
        raise FormatError(f"FACE: corner {where} (triangle {where // 3}): {ERRORS[code]}")
    # The same bits as astype(np.int32) (indices < V < 2^32 wrap the same way), without a copy.
    return faces.reshape(t, 3).view(np.int32)


def cache_encode(faces, vertex_count, *, use_native=True):
    """(3T uint8 symbols, int64 explicit residuals) of the cache method for int64 (T, 3) faces."""
    faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if _native is not None and use_native:
        symbols = np.empty(faces.size, np.uint8)
        residuals = np.empty(faces.size, np.int64)
        count = _native.encode(faces, vertex_count, symbols, residuals)
        return symbols, residuals[:count].copy()
    return _cache_encode_py(faces.tolist(), vertex_count)


def cache_decode(symbols, residuals, vertex_count, *, use_native=True):
    """(faces uint32 (3T,), error code 0 or < 0, failing corner) of the cache method."""
    symbols = np.ascontiguousarray(symbols, dtype=np.uint8)
    residuals = np.ascontiguousarray(residuals, dtype=np.int64)
    if _native is not None and use_native:
        faces = np.zeros(symbols.size - symbols.size % 3, np.uint32)
        code, where = _native.decode(symbols, residuals, vertex_count, faces)
        return faces, code, where
    return _cache_decode_py(symbols.tolist(), residuals.tolist(), vertex_count)


class _State:
    """The decoder's knowledge after each corner, shared by the twins' encoder and decoder."""

    def __init__(self):
        self.near = {}        # vertex → adjacency list, most recent last
        self.seen = set()
        self.cache = []       # most recent first, at most CACHE
        self.last_new = -1
        self.last_explicit = [0, 0, 0]   # per corner position

    def candidates(self, u):
        """Distinct neighbours among u's WINDOW most recent adjacency entries, most recent first."""
        out = []
        for w in reversed(self.near.get(u, ())[-WINDOW:]):
            if w not in out:
                out.append(w)
        return out

    def touch(self, v):
        if v not in self.seen:
            self.seen.add(v)
            self.last_new = v
        if v in self.cache:
            self.cache.remove(v)
        self.cache.insert(0, v)
        del self.cache[CACHE:]

    def add_edges(self, tri):
        for k in range(3):
            x, y = tri[k], tri[(k + 1) % 3]
            if x != y:
                self.near.setdefault(x, []).append(y)
                self.near.setdefault(y, []).append(x)


def _cache_encode_py(faces, vertex_count):
    s = _State()
    symbols, residuals = [], []
    for tri in faces:
        for k, v in enumerate(tri):
            if v not in s.seen and v == s.last_new + 1:
                sym = SYM_NEW
            elif v in s.cache:
                sym = SYM_CACHE + s.cache.index(v)
            elif k >= 1 and v in (near := s.candidates(tri[k - 1])):
                sym = SYM_NEAR_PREV + near.index(v)
            elif k == 2 and v in (near := s.candidates(tri[0])):
                sym = SYM_NEAR_FIRST + near.index(v)
            else:
                sym = SYM_EXPLICIT
                r = (v - s.last_explicit[k]) & 0xFFFFFFFF
                residuals.append(r - (1 << 32) if r >= 1 << 31 else r)   # wraps mod 2^32
                s.last_explicit[k] = v
            symbols.append(sym)
            s.touch(v)
        s.add_edges(tri)
    return np.array(symbols, np.uint8), np.array(residuals, np.int64)


def _cache_decode_py(symbols, residuals, vertex_count):
    s = _State()
    faces = [0] * (len(symbols) - len(symbols) % 3)
    used = 0
    for at in range(len(faces)):
        k, sym, v = at % 3, symbols[at], -1
        tri = faces[at - k:at]
        if sym == SYM_NEW:
            v = s.last_new + 1
        elif sym < SYM_NEAR_PREV:
            if sym - SYM_CACHE < len(s.cache):
                v = s.cache[sym - SYM_CACHE]
        elif sym < SYM_NEAR_FIRST:
            near = s.candidates(tri[k - 1]) if k >= 1 else []
            if sym - SYM_NEAR_PREV < len(near):
                v = near[sym - SYM_NEAR_PREV]
        elif sym < SYM_END:
            near = s.candidates(tri[0]) if k == 2 else []
            if sym - SYM_NEAR_FIRST < len(near):
                v = near[sym - SYM_NEAR_FIRST]
        elif sym == SYM_EXPLICIT:
            if used >= len(residuals):
                return np.array(faces, np.uint32), -2, at
            r = residuals[used]
            used += 1
            if not -(1 << 31) <= r < 1 << 31:
                return np.array(faces, np.uint32), -3, at
            v = (s.last_explicit[k] + r) & 0xFFFFFFFF
            s.last_explicit[k] = v
        else:
            return np.array(faces, np.uint32), -4, at
        if v < 0:
            return np.array(faces, np.uint32), -5, at
        if v >= vertex_count:
            return np.array(faces, np.uint32), -6, at
        faces[at] = v
        s.touch(v)
        if k == 2:
            s.add_edges(faces[at - 2:at + 1])
    code = 0 if used == len(residuals) else -7
    return np.array(faces, np.uint32), code, -1 if code == 0 else len(faces)

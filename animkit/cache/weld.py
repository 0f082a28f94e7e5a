"""Welding: vertices that are the same grid point in every frame are coded once (akc.md §WELD).

Meshes from games and glTF split a vertex wherever its UV or normal changes (a seam), so one
point of the surface becomes several vertices, each in its own connected piece of the
triangles: the pieces' borders get no parallelogram, and every copy's motion is coded again.
A ``Weld`` maps each such *duplicate* to a *representative* (the smallest vertex index of those
equal to it in every frame of the file, on the quantized grid). Only the representatives'
positions are coded, along the traversal of the triangles with duplicates replaced by their
representatives; the decoder expands them with one gather. Because the criterion is equality
of the grid indices, the decoded positions are bit-identical to what the unwelded coding gives.
"""

import dataclasses
import struct

import numpy as np

from animkit.errors import FormatError, InputError

from . import entropy, quantize

#: WELD payload head: representative count V', duplicate count D, byte planes P.
WELD_HEAD = struct.Struct("<IIB")


@dataclasses.dataclass(frozen=True, eq=False)
class Weld:
    """Duplicates (D,) ascending and their representatives (D,), each smaller than its duplicate
    and itself no duplicate, of a mesh of ``vertex_count`` vertices (D >= 1)."""

    vertex_count: int
    duplicates: np.ndarray
    representatives: np.ndarray
    #: (V',) the vertex of each coded index: the non-duplicates, ascending
    coded: np.ndarray = dataclasses.field(init=False, repr=False)
    #: (V,) the coded index of each vertex (a duplicate's is its representative's)
    code_of: np.ndarray = dataclasses.field(init=False, repr=False)

    def __post_init__(self):
        keep = np.ones(self.vertex_count, dtype=bool)
        keep[self.duplicates] = False
        coded = np.flatnonzero(keep)
        code_of = np.empty(self.vertex_count, dtype=np.int64)
        code_of[coded] = np.arange(coded.size)
        code_of[self.duplicates] = code_of[self.representatives]
        object.__setattr__(self, "coded", coded)
        object.__setattr__(self, "code_of", code_of)

    @property
    def coded_count(self):
        """V': the vertices whose positions the groups store."""
        return int(self.coded.size)

    def coded_faces(self, faces):
        """The triangles over coded indices (a triangle may repeat a corner: §Traversal ignores it)."""
        return self.code_of[np.asarray(faces, dtype=np.int64)]

    def coded_frames(self, frames):
        """(F, V, D) per-vertex values → (F, V', D) of the coded vertices."""
        return np.asarray(frames)[:, self.coded]

    def rows(self, order):
        """(the vertex of each coded index in ``order``, duplicates, their representatives), int64
        C-contiguous: where a compiled decoder writes coded vertices in order and which rows it
        then copies (the last computed is kept: a file's groups share one order)."""
        cached = self.__dict__.get("_rows")
        if cached is None or cached[0] is not order:
            cached = (order, np.ascontiguousarray(self.coded[order], dtype=np.int64),
                      np.ascontiguousarray(self.duplicates, dtype=np.int64),
                      np.ascontiguousarray(self.representatives, dtype=np.int64))
            object.__setattr__(self, "_rows", cached)
        return cached[1:]

    def expand(self, frames, out=None):
        """(n, V', 3) decoded frames → (n, V, 3), into ``out`` when given."""
        # Indices are in range by construction; "clip" spares numpy a buffered copy into out.
        return np.take(frames, self.code_of, axis=1, out=out, mode="clip")

    def check_frames(self, q, first_frame=0):
        """InputError unless every duplicate equals its representative in the grid frames ``q``."""
        q = np.asarray(q)
        differ = (q[:, self.duplicates] != q[:, self.representatives]).any(axis=2)
        if differ.any():
            frame, i = (int(k) for k in np.argwhere(differ)[0])
            raise InputError(f"positions: frame {frame + first_frame}, vertex {int(self.duplicates[i])} no "
                             f"longer coincides with vertex {int(self.representatives[i])}, which the weld "
                             f"map says it duplicates")

    def payload(self, level):
        """The WELD chunk's payload (akc.md §WELD)."""
        gaps = np.diff(self.duplicates, prepend=-1) - 1
        spans = self.duplicates - self.representatives - 1
        data, planes = entropy.to_planes(np.stack([gaps, spans], axis=1))
        return WELD_HEAD.pack(self.coded_count, self.duplicates.size, planes) + entropy.compress(data, level)


def find(positions, grid):
    """The Weld of ``positions`` (F, V, 3) on ``grid`` (quantize.Grid), or None when no two
    vertices have the same grid indices in every frame (positions already checked finite and
    inside the grid, as the encoder's bounding box does).

    Candidates are the vertices equal to another one in frame 0 (a sort of one frame: all the
    work on a mesh without duplicates); only their trajectories are then read (``from_trajectories``).
    """
    positions = np.asarray(positions)
    found = candidates(quantize.quantize(positions[:1], grid)[0])
    if found is None:
        return None
    return from_trajectories(found, quantize.quantize(positions[:, found], grid), positions.shape[1])


def candidates(first):
    """Vertices (ascending) whose grid point in frame 0, ``first`` (V, 3), another vertex shares;
    None if there is none."""
    if first.shape[0] < 2:
        return None
    # Grid indices are below 2^16 (bits <= 16): a point packs into one int64 key.
    keys = _point_keys(first)
    order = np.argsort(keys, kind="stable")
    same = keys[order[1:]] == keys[order[:-1]]
    if not same.any():
        return None
    flagged = np.zeros(first.shape[0], dtype=bool)
    flagged[order[1:][same]] = True
    flagged[order[:-1][same]] = True
    return np.flatnonzero(flagged)


def from_trajectories(candidates, trajectories, vertex_count):
    """The Weld of the vertices ``candidates`` (ascending) whose grid indices in every frame are
    ``trajectories`` (F, C, 3), or None.

    The trajectories are hashed and grouped, and each duplicate is checked against its
    representative in every frame, so a hash collision can only leave a pair unwelded, never
    weld two different points.
    """
    frames = trajectories.shape[0]
    # A multiplicative hash of the whole trajectory (wrapping 64-bit arithmetic, odd multipliers).
    multipliers = np.random.default_rng(0x57E1D).integers(1, 2**62, size=(frames, 1, 3), dtype=np.int64) | 1
    with np.errstate(over="ignore"):
        digest = (trajectories * multipliers).sum(axis=(0, 2))
    # Sort by (digest, frame-0 point, vertex): the first of each run is its smallest vertex.
    point = _point_keys(trajectories[0])
    by = np.lexsort((candidates, point, digest))
    starts = np.concatenate([[True], (digest[by][1:] != digest[by][:-1]) | (point[by][1:] != point[by][:-1])])
    head = by[np.maximum.accumulate(np.where(starts, np.arange(by.size), 0))]
    dup = ~starts
    # Columns of the duplicates and their representatives, checked on every frame.
    column, column_of_head = by[dup], head[dup]
    equal = (trajectories[:, column] == trajectories[:, column_of_head]).all(axis=(0, 2))
    duplicates, representatives = candidates[column[equal]], candidates[column_of_head[equal]]
    if not duplicates.size:
        return None
    sort = np.argsort(duplicates)
    return Weld(vertex_count, duplicates[sort], representatives[sort])


def _point_keys(points):
    """(V, 3) grid indices (0..2^16 - 1) → (V,) int64, equal exactly when the points are."""
    points = points.astype(np.int64, copy=False)
    return (points[:, 0] << 32) | (points[:, 1] << 16) | points[:, 2]


def parse_head(payload, vertex_count):
    """(V', D, planes) of a WELD payload, checked against the header's V (no allocation)."""
    if len(payload) < WELD_HEAD.size:
        raise FormatError(f"WELD: chunk of {len(payload)} bytes is shorter than its {WELD_HEAD.size}-byte head")
    coded, count, planes = WELD_HEAD.unpack_from(payload)
    if count < 1 or coded < 1 or coded + count != vertex_count:
        raise FormatError(f"WELD: {coded} representatives + {count} duplicates must be the header's "
                          f"vertex_count {vertex_count}, with at least one of each")
    if not 1 <= planes <= entropy.MAX_PLANES:
        raise FormatError(f"WELD: byte plane count {planes} outside 1..{entropy.MAX_PLANES}")
    return coded, count, planes


def from_payload(payload, vertex_count):
    """The Weld a WELD payload stores, every index checked (FormatError otherwise)."""
    _, count, planes = parse_head(payload, vertex_count)
    raw = entropy.decompress(payload[WELD_HEAD.size:], 2 * planes * count, "WELD")
    values = entropy.from_planes(raw, planes, (count, 2))
    gaps, spans = values[:, 0], values[:, 1]
    if gaps.min() < 0 or spans.min() < 0:
        raise FormatError("WELD: negative gap or span (corrupt map)")
    duplicates = np.cumsum(gaps + 1) - 1
    representatives = duplicates - spans - 1
    if duplicates[-1] >= vertex_count or representatives.min() < 0:
        raise FormatError(f"WELD: a duplicate or representative lies outside the {vertex_count} vertices")
    # A representative must not itself be a duplicate (so the map is one step, acyclic).
    at = np.searchsorted(duplicates, representatives)
    if (duplicates[np.minimum(at, count - 1)] == representatives).any():
        raise FormatError("WELD: a representative is itself a duplicate")
    return Weld(vertex_count, duplicates, representatives)

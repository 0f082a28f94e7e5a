"""Random access and streaming over an .akc file: CacheReader and decode.

Opening a file reads only its fixed parts (header, faces, index) and validates them against the
file size; frames are decoded group by group on demand, and only the most recent group is kept,
so memory stays at one group however the file is read (a read of several groups, which returns
them all, has the next group's chunk read and decompressed ahead, on a worker thread, and on
several threads decodes two whole groups at a time, one per thread).
"""

import functools
import os
import threading

import numpy as np

from animkit import workers
from animkit.errors import InputError
from animkit.math.mesh import vertex_normals

from . import codec, container, predict, quantize, traversal
from .faces import decode_faces


class CacheReader:
    """``len(r)`` frames; ``r[i]`` → (V, 3), ``r[a:b]`` / ``r[[i, j]]`` → (k, V, 3) float32.

    Iterating yields frames one by one, decoding one group at a time. Use as a context manager
    (or call ``close``) to release the file. ``threads`` (default ``codec.default_threads()``)
    splits each group's frames between threads in the compiled decoder; the frames decoded do
    not depend on it (the NumPy fallback is single-threaded). ``prefetch``: the frames (as
    ``read`` takes them) the caller reads first; with threads > 1 the chunks of their first
    two groups are read, checked and decompressed on a worker thread while the connectivity is
    decoded and the traversal built (which need nothing from the groups); a read of several
    groups holds the next one's parsed chunk anyway.
    """

    def __init__(self, path, *, threads=None, prefetch=None):
        self.threads = codec.check_threads(threads)
        self.path = os.fspath(path)
        self._handle = open(self.path, "rb")
        self._io = threading.Lock()  # the handle's position, shared with the prefetching thread
        self._parsed = {}            # group index -> Future of its codec.ParsedGroup
        self._cached = None
        try:
            size = os.fstat(self._handle.fileno()).st_size
            self._layout = container.read_layout(self._handle, size)
            self._file_size = size
            h = self._layout.header
            self.header = h
            self._starts = np.array([g[1] for g in self._layout.groups], dtype=np.int64)
            if prefetch is not None:
                # The first two groups read: the traversal takes long enough to parse both, so
                # the first decode does not share the cores with the second group's parse.
                touched = np.unique(self._groups_of(self._frames_index(prefetch)))
                for g in touched[:2]:
                    self._prefetch(int(g), split=touched.size == 1)
            self.faces = decode_faces(self._layout.faces_payload, h)
            self._tables = predict.SpatialTables(traversal.build(self.faces, h.vertex_count) if h.weld is None else
                                                 traversal.build(h.weld.coded_faces(self.faces), h.weld.coded_count))
            # Normals and UVs follow the caller's triangles, also in a welded file (akc.md §WELD).
            attribute_tables = self._tables
            if h.weld is not None and (self.has_normals or self._layout.uvs_payload):
                attribute_tables = predict.SpatialTables(traversal.build(self.faces, h.vertex_count))
            self._normal_order = attribute_tables.t.order
            self.grid = quantize.Grid(np.array(h.lo), np.array(h.hi), h.step, h.bits)
            self.uvs = codec.read_uvs(self._layout.uvs_payload, attribute_tables) if self._layout.uvs_payload else None
        except BaseException:
            self.close()
            raise

    # -- metadata -------------------------------------------------------------------------
    @property
    def error_bound(self):
        """Largest |decoded - input| of any coordinate, in the input's units (from the header)."""
        return self.header.error_bound

    @property
    def vertex_count(self):
        return self.header.vertex_count

    @property
    def has_normals(self):
        return bool(self.header.flags & container.FLAG_NORMALS)

    def __len__(self):
        return self._layout.frame_count

    def info(self, *, groups=True):
        """Header, sizes per part, groups and their predictors, error bound and ratio (no decoding)."""
        h, lay = self.header, self._layout
        diagonal = float(np.linalg.norm(np.subtract(h.hi, h.lo)))
        raw = len(self) * h.vertex_count * 12
        out = {
            "path": self.path, "version": f"{h.version[0]}.{h.version[1]}", "frames": len(self),
            "vertices": h.vertex_count, "triangles": h.triangle_count,
            "keyframe_interval": h.keyframe_interval, "bits": h.bits, "grid_step": h.step,
            "bbox_lo": list(h.lo), "bbox_hi": list(h.hi), "error_bound": h.error_bound,
            "error_bound_relative": h.error_bound / diagonal if diagonal > 0 else 0.0,
            "normals": self.has_normals, "normal_bits": h.normal_bits if self.has_normals else None,
            "uvs": self.uvs is not None, "file_bytes": self._file_size, "raw_float32_bytes": raw,
            "ratio": raw / self._file_size, "sizes": dict(lay.sizes), "group_count": len(lay.groups),
            "weld": None if h.weld is None else {"coded_vertices": h.weld.coded_count,
                                                 "duplicates": int(h.weld.duplicates.size)},
        }
        summaries = [self._group_summary(i) for i in range(len(lay.groups))]
        # Per-stream totals inside the groups, from the group headers (nothing is decompressed).
        for stream in ("positions", "normals"):
            if any(f"{stream}_bytes" in g for g in summaries):
                out["sizes"][f"{stream} streams"] = sum(g.get(f"{stream}_bytes", 0) for g in summaries)
        if groups:
            out["groups"] = summaries
        return out

    def _group_summary(self, i):
        offset, first, count = self._layout.groups[i]
        with self._io:
            self._handle.seek(offset + 4)
            length = int.from_bytes(self._handle.read(8), "little")
            head = self._handle.read(codec.GROUP_HEAD.size + codec.STREAM_LEN.size)
            normals_length = None
            if self.has_normals and len(head) == codec.GROUP_HEAD.size + codec.STREAM_LEN.size:
                (positions,) = codec.STREAM_LEN.unpack_from(head, codec.GROUP_HEAD.size)
                self._handle.seek(offset + 12 + len(head) + positions)
                normals_length = int.from_bytes(self._handle.read(8), "little")
        summary = {"first_frame": first, "frames": count, "bytes": length + 16}
        if len(head) == codec.GROUP_HEAD.size + codec.STREAM_LEN.size:
            (positions,) = codec.STREAM_LEN.unpack_from(head, codec.GROUP_HEAD.size)
            summary["positions_bytes"] = positions
            if self.has_normals:
                summary["normals_bytes"] = normals_length
            fields = codec.GROUP_HEAD.unpack_from(head)
            summary["keyframe"] = [predict.SPATIAL_NAMES.get(m, "?") for m in fields[2:5]]
            summary["motion"] = [
                f"{predict.TEMPORAL_NAMES.get(k, '?')}+{predict.SPATIAL_NAMES.get(s, '?')}"
                for k, s in map(codec.split_motion_code, fields[5:8])] if count > 1 else []
        return summary

    # -- decoding -------------------------------------------------------------------------
    def _group(self, i, then=None, out=None):
        """Decoded group i; ``then``: the group to be asked for next, read ahead meanwhile;
        ``out``: the caller's array for all its frames (that group is then not kept: the caller
        owns its frames)."""
        if self._cached is not None and self._cached[0] == i:
            if out is not None:
                out[...] = self._cached[1].frames
            return self._cached[1]
        pending = self._parsed.pop(i, None)
        if then is not None:
            self._prefetch(then)
        parsed = pending.result() if pending is not None else self._parse(i)
        self._cached = None  # memory: the group before is released before this one is built
        group = codec.reconstruct_group(parsed, self.header, self._tables, threads=self.threads, out=out,
                                        normal_order=self._normal_order)
        self._cached = (i, group) if out is None else None
        return group

    def _in_place(self, g, where, idx, out):
        first, count = self._layout.groups[g][1:]
        if where.size == count and where[-1] - where[0] == count - 1 and (
                np.array_equal(idx[where], np.arange(first, first + count))):
            return out[where[0]:where[0] + count]
        return None

    def _group_pair(self, a, b, out_a, out_b, then):
        """Groups a and b decoded into ``out_a`` and ``out_b`` at the same time, each on one
        thread (b on the worker), and ``then`` read ahead: on two cores this beats splitting each
        group's frames between threads, whose every pass over the ranks is paid by both threads
        (and which waits for the slower one at every step when the machine is busy). The worker,
        done with b, takes over some of a's frames if a is still early enough (a rigid group whose
        frames are more than b's: CesiumMan's 32 + 16 frames)."""
        pending = [self._parsed.pop(i, None) for i in (a, b)]
        if then is not None:
            self._prefetch(then, split=False)
        parsed = [p.result() if p is not None else self._parse(i, split=False) for p, i in zip(pending, (a, b))]
        self._cached = None
        decode = functools.partial(codec.reconstruct_group, header=self.header, tables=self._tables, threads=1,
                                   normal_order=self._normal_order)
        slot = codec.steal_slot()

        def decode_second():
            decode(parsed[1], out=out_b)
            codec.steal_help(slot)

        second = workers.pool("akc-decode").submit(decode_second)
        try:
            decode(parsed[0], out=out_a, steal=slot)
        except BaseException:
            if not second.cancel():
                second.exception()  # waits: the worker must be done with out_b
            raise
        if second.cancel():  # the worker has not started it (a busy machine): this thread does
            decode(parsed[1], out=out_b)
        elif second.exception() is not None:
            raise second.exception()

    def _parse(self, i, split=None):
        """Group i's chunk read, CRC-checked, parsed and decompressed (no traversal needed);
        ``split``: whether its frames will be split between threads (None: when threads > 1)."""
        offset, first, count = self._layout.groups[i]
        with self._io:
            payload, _ = container.read_chunk(self._handle, offset, self._file_size, b"GRUP")
        return codec.parse_group(payload, self.header, first, count,
                                 motion_sums=self.threads > 1 if split is None else split)

    def _prefetch(self, i, split=None):
        """Start _parse(i, split) on the worker thread (threads > 1 only); _group(i) takes its
        result, or the error it raised, which is the error a direct read would raise."""
        if self.threads < 2 or i in self._parsed or (self._cached is not None and self._cached[0] == i):
            return
        self._parsed[i] = workers.pool("akc-read").submit(self._parse, i, split)

    def _groups_of(self, idx):
        return np.searchsorted(self._starts, idx, side="right") - 1

    def group_ranges(self):
        """(first_frame, frame_count) of every group, in order."""
        return [(g[1], g[2]) for g in self._layout.groups]

    def _frames_index(self, frames):
        n = len(self)
        if frames is None:
            return np.arange(n)
        if isinstance(frames, slice):
            return np.arange(n)[frames]
        if isinstance(frames, (int, np.integer)) and not isinstance(frames, bool):
            idx = np.array([frames])
        else:
            idx = np.asarray(frames)
            if idx.ndim != 1 or (idx.size and idx.dtype.kind not in "iu"):
                raise InputError(f"frames: expected a slice, an integer or a 1-D array of integers, got {frames!r}")
        idx = idx.astype(np.int64)
        if idx.size and (idx.min() < -n or idx.max() >= n):
            raise InputError(f"frames: index out of range for a cache of {n} frames")
        return np.where(idx < 0, idx + n, idx)

    def _decode(self, idx, field):
        v = self.vertex_count
        out = np.empty((idx.size, v, 3), dtype=np.float32)
        groups = self._groups_of(idx)
        touched = np.unique(groups)
        wheres = [np.flatnonzero(groups == g) for g in touched]
        # Groups whose frames are all asked for, in order, side by side in the result: decoded
        # in place (their slice of the result, else None).
        slots = [self._in_place(int(g), where, idx, out) if field == "positions" else None
                 for g, where in zip(touched, wheres)]
        k = 0
        while k < touched.size:  # one decode per group touched, the next one read ahead
            g, where = int(touched[k]), wheres[k]
            then = int(touched[k + 1]) if k + 1 < touched.size else None
            if slots[k] is not None and self.threads > 1 and then is not None and slots[k + 1] is not None:
                self._group_pair(g, then, slots[k], slots[k + 1],
                                 int(touched[k + 2]) if k + 2 < touched.size else None)
                k += 2
                continue
            k += 1
            if slots[k - 1] is not None:
                self._group(g, then=then, out=slots[k - 1])
                continue
            group = self._group(g, then=then)
            local = idx[where] - group.first_frame
            if field == "positions":
                out[where] = group.positions(local)
            else:
                out[where] = quantize.octahedral_decode(group.octahedral(local), self.header.normal_bits)
        return out

    def read(self, frames=None):
        """Positions of the frames asked for (slice, integer or indices) → (k, V, 3) float32."""
        return self._decode(self._frames_index(frames), "positions")

    def normals(self, frames=None):
        """Stored normals of those frames, or normals recomputed from the decoded positions."""
        idx = self._frames_index(frames)
        if self.has_normals:
            return self._decode(idx, "normals")
        return vertex_normals(self._decode(idx, "positions"), self.faces)

    def __getitem__(self, key):
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            return self.read(key)[0]
        return self.read(key)

    def __iter__(self):
        for i, (first, count) in enumerate(self.group_ranges()):
            yield from self._group(i).positions()

    def iter_groups(self):
        """Yield (first_frame, positions (n, V, 3)) one group at a time."""
        for i, (first, count) in enumerate(self.group_ranges()):
            yield first, self._group(i).positions()

    def close(self):
        for pending in self._parsed.values():
            pending.cancel()
        for pending in self._parsed.values():
            if not pending.cancelled():
                pending.exception()  # waits: a running read may be using the handle
        self._parsed.clear()
        self._handle.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def decode(path, frames=None, *, threads=None):
    """Decoded positions (F, V, 3) float32 of an .akc file; ``frames`` a slice or indices;
    ``threads`` as CacheReader's."""
    with CacheReader(path, threads=threads, prefetch=slice(None) if frames is None else frames) as reader:
        return reader.read(frames)


"""The .akc container: signature, CRC-checked chunks, the group index and the trailer.

Layout (normative, data_formats/akc.md §Container): signature, HEAD, FACE, [WELD] (version 3.0),
[UVS_], one GRUP per group, INDX, trailer. Every chunk is ``tag (4 bytes) · length (u64) · payload · crc32(u32)``,
little endian, the CRC-32 (zlib's polynomial) covering tag, length and payload. The trailer
(u64 offset of INDX, then b"AKCTAIL\\0") lets a writer stream groups out before it knows how
many there are, and a reader seek to any group through the index.
"""

import dataclasses
import struct
import zlib

import numpy as np

from animkit.errors import FormatError

from . import weld as welding
from .entropy import MAX_EXPANSION
from .quantize import grid_for

SIGNATURE = b"\x89AKC\r\n\x1a\n"
TRAILER_MAGIC = b"AKCTAIL\x00"
TRAILER = struct.Struct("<Q8s")
CHUNK_HEAD = struct.Struct("<4sQ")
CRC = struct.Struct("<I")
FLOAT32_MAX = float(np.finfo(np.float32).max)
#: Written by this version for a mesh without coincident vertices. 2.0 added the FACE chunk's
#: cache method (data_formats/akc.md §FACE); its files are otherwise laid out as 1.0's.
VERSION = (2, 0)
#: Written when some vertices are welded (§WELD): a 2.0 reader cannot ignore the WELD chunk (its
#: groups hold fewer vertices than the header's count), hence a new major.
WELDED_VERSION = (3, 0)
READABLE_MAJORS = (1, 2, 3)

# HEAD payload: version major, minor, V, T, keyframe interval, bits, flags, normal bits, reserved,
# lo[3], hi[3], step, error bound.
HEADER = struct.Struct("<HHIIIBBBB3d3ddd")
FLAG_NORMALS = 1
FLAG_UVS = 2
KNOWN_FLAGS = FLAG_NORMALS | FLAG_UVS

INDEX_HEAD = struct.Struct("<II")       # frame count, group count
INDEX_ENTRY = struct.Struct("<QII")     # GRUP chunk offset, first frame, frame count


@dataclasses.dataclass(frozen=True)
class Header:
    vertex_count: int
    triangle_count: int
    keyframe_interval: int
    bits: int
    flags: int
    normal_bits: int
    lo: tuple
    hi: tuple
    step: float
    error_bound: float
    version: tuple = VERSION
    #: the file's weld.Weld (version 3.0), set by read_layout once the WELD chunk is checked;
    #: not part of HEAD's bytes
    weld: object = dataclasses.field(default=None, compare=False, repr=False)

    @property
    def coded_vertex_count(self):
        """Vertices per frame in the positions streams: V' representatives when welded, else V."""
        return self.weld.coded_count if self.weld is not None else self.vertex_count

    def pack(self):
        return HEADER.pack(self.version[0], self.version[1], self.vertex_count, self.triangle_count,
                           self.keyframe_interval, self.bits, self.flags, self.normal_bits, 0,
                           *self.lo, *self.hi, self.step, self.error_bound)

    @classmethod
    def unpack(cls, payload):
        if len(payload) != HEADER.size:
            raise FormatError(f"HEAD: expected {HEADER.size} bytes, got {len(payload)}")
        (major, minor, v, t, g, bits, flags, nbits, reserved, *rest) = HEADER.unpack(payload)
        lo, hi, step, bound = tuple(rest[0:3]), tuple(rest[3:6]), rest[6], rest[7]
        if major not in READABLE_MAJORS:
            raise FormatError(f"HEAD: version {major}.{minor} is not supported (this reader: "
                              f"{' or '.join(f'{m}.x' for m in READABLE_MAJORS)})")
        if v < 1:
            raise FormatError("HEAD: vertex_count must be at least 1")
        if not 1 <= bits <= 16:
            raise FormatError(f"HEAD: bits must be 1..16, got {bits}")
        if flags & ~KNOWN_FLAGS or reserved:
            raise FormatError(f"HEAD: unknown flags {flags:#x} or reserved byte {reserved}")
        if flags & FLAG_NORMALS and not 2 <= nbits <= 16:
            raise FormatError(f"HEAD: normal_bits must be 2..16, got {nbits}")
        values = np.array(lo + hi + (step, bound))
        if not np.isfinite(values).all() or step < 0 or bound < 0 or any(h < l for l, h in zip(lo, hi)):
            raise FormatError("HEAD: grid lo/hi/step/error bound must be finite with lo <= hi, step >= 0")
        if np.abs(values[:6]).max() > FLOAT32_MAX:
            raise FormatError("HEAD: grid lo/hi beyond the float32 range (decoded points would be infinite)")
        # step and error_bound follow from lo, hi and bits (§Quantization); a header whose stored
        # values disagree was not written by an encoder, and a forged step could send every
        # decoded point to infinity while all CRCs match.
        grid = grid_for(lo, hi, bits)
        if step != grid.step or bound != grid.error_bound():
            raise FormatError(f"HEAD: step {step!r} / error bound {bound!r} do not follow from lo, hi and "
                              f"{bits} bits (expected {grid.step!r} / {grid.error_bound()!r})")
        return cls(v, t, g, bits, flags, nbits, lo, hi, step, bound, (major, minor))


def chunk(tag, payload):
    head = CHUNK_HEAD.pack(tag, len(payload))
    return head + payload + CRC.pack(zlib.crc32(payload, zlib.crc32(head)))


class ContainerWriter:
    """Writes chunks to a binary file object in order and remembers where each group went."""

    def __init__(self, handle, header, faces_payload, uvs_payload=None, weld_payload=None):
        if (weld_payload is not None) != (header.version[0] == WELDED_VERSION[0]):
            raise ValueError(f"a WELD chunk goes with version {WELDED_VERSION[0]} and only with it")
        self.handle = handle
        self.offset = 0
        self.groups = []
        self.frames = 0
        self._write(SIGNATURE)
        self._write(chunk(b"HEAD", header.pack()))
        self._write(chunk(b"FACE", faces_payload))
        if weld_payload is not None:
            self._write(chunk(b"WELD", weld_payload))
        if uvs_payload is not None:
            self._write(chunk(b"UVS_", uvs_payload))

    def _write(self, data):
        self.handle.write(data)
        self.offset += len(data)

    def add_group(self, payload, first_frame, frame_count):
        """Append one GRUP chunk (the bytes of codec.encode_group); groups must come in order."""
        if first_frame != self.frames:
            raise ValueError(f"group starts at frame {first_frame}, expected {self.frames}")
        self.groups.append((self.offset, first_frame, frame_count))
        self._write(chunk(b"GRUP", payload))
        self.frames += frame_count

    def finish(self):
        index = INDEX_HEAD.pack(self.frames, len(self.groups)) + b"".join(
            INDEX_ENTRY.pack(*g) for g in self.groups)
        at = self.offset
        self._write(chunk(b"INDX", index))
        self._write(TRAILER.pack(at, TRAILER_MAGIC))
        return self.offset


@dataclasses.dataclass(frozen=True)
class Layout:
    """What a reader learns from the fixed parts of a file, all validated against its size."""

    header: Header
    faces_payload: bytes
    uvs_payload: bytes | None
    frame_count: int
    groups: tuple  # ((offset, first_frame, frame_count), ...)
    sizes: dict    # bytes per part


def read_chunk(handle, offset, file_size, expected_tag):
    """Read and verify one chunk at ``offset``; returns (payload, end offset)."""
    name = expected_tag.decode("ascii")
    if offset + CHUNK_HEAD.size + CRC.size > file_size:
        raise FormatError(f"{name} chunk at byte {offset}: file ends after {file_size} bytes (truncated?)")
    handle.seek(offset)
    head = handle.read(CHUNK_HEAD.size)
    tag, length = CHUNK_HEAD.unpack(head)
    if tag != expected_tag:
        raise FormatError(f"chunk at byte {offset}: expected tag {expected_tag!r}, found {tag!r}")
    end = offset + CHUNK_HEAD.size + length + CRC.size
    if end > file_size:
        raise FormatError(f"{name} chunk at byte {offset}: its length {length} runs past the end of the "
                          f"{file_size}-byte file (truncated?)")
    payload = handle.read(length)
    (crc,) = CRC.unpack(handle.read(CRC.size))
    if crc != zlib.crc32(payload, zlib.crc32(head)):
        raise FormatError(f"{name} chunk at byte {offset}: CRC-32 mismatch (the file is corrupt)")
    return payload, end


def read_layout(handle, file_size):
    handle.seek(0)
    if file_size < len(SIGNATURE) + TRAILER.size or handle.read(len(SIGNATURE)) != SIGNATURE:
        raise FormatError("not an .akc file (signature missing) or truncated")
    handle.seek(file_size - TRAILER.size)
    index_at, magic = TRAILER.unpack(handle.read(TRAILER.size))
    if magic != TRAILER_MAGIC:
        raise FormatError("trailer missing: the file is truncated or was not finished")
    head, at = read_chunk(handle, len(SIGNATURE), file_size, b"HEAD")
    header = Header.unpack(head)
    faces, at = read_chunk(handle, at, file_size, b"FACE")
    sizes = {"header": len(SIGNATURE) + CHUNK_HEAD.size + HEADER.size + CRC.size,
             "faces": len(faces) + CHUNK_HEAD.size + CRC.size}
    weld_payload, coded_count = None, header.vertex_count
    if header.version[0] == WELDED_VERSION[0]:
        weld_payload, end = read_chunk(handle, at, file_size, b"WELD")
        # Only the counts now: V' is bounded by the groups below before the map is decoded.
        coded_count = welding.parse_head(weld_payload, header.vertex_count)[0]
        sizes["weld"] = end - at
        at = end
    uvs = None
    if header.flags & FLAG_UVS:
        uvs, end = read_chunk(handle, at, file_size, b"UVS_")
        sizes["uvs"] = end - at
        at = end
    first_group = at
    if not first_group <= index_at <= file_size - TRAILER.size:
        raise FormatError(f"trailer: index offset {index_at} outside the file")
    index, end = read_chunk(handle, index_at, file_size, b"INDX")
    if end != file_size - TRAILER.size:
        raise FormatError("INDX chunk must end where the trailer starts")
    if len(index) < INDEX_HEAD.size or (len(index) - INDEX_HEAD.size) % INDEX_ENTRY.size:
        raise FormatError(f"INDX: payload of {len(index)} bytes is not a whole number of entries")
    frame_count, group_count = INDEX_HEAD.unpack_from(index)
    if group_count != (len(index) - INDEX_HEAD.size) // INDEX_ENTRY.size:
        raise FormatError(f"INDX: says {group_count} groups but holds {(len(index) - 8) // 16}")
    groups = tuple(INDEX_ENTRY.iter_unpack(index[INDEX_HEAD.size:]))
    if not groups:
        # Writers never make empty files, and the group check below is what bounds V by the
        # file size before the FACE decoder and the traversal allocate per-vertex tables.
        raise FormatError("INDX: the file holds no group (at least one frame is required)")
    expect_offset, expect_frame = first_group, 0
    for i, (offset, first, count) in enumerate(groups):
        # Groups are contiguous chunks: the next one starts where this one's chunk header says it ends.
        if offset != expect_offset or first != expect_frame or count < 1:
            raise FormatError(f"INDX: group {i} (offset {offset}, first frame {first}, {count} frames) "
                              f"does not follow group {i - 1}")
        if header.keyframe_interval and count > header.keyframe_interval:
            raise FormatError(f"INDX: group {i} has {count} frames, more than the keyframe interval "
                              f"{header.keyframe_interval}")
        if offset + CHUNK_HEAD.size > index_at:
            raise FormatError(f"INDX: group {i} at byte {offset} lies past the index")
        handle.seek(offset + 4)
        (length,) = struct.unpack("<Q", handle.read(8))
        # The group's positions stream must decompress to 3·planes·count·V >= 3·count·V bytes, at
        # most MAX_EXPANSION times its size: this bounds V by the file size before any allocation.
        if 3 * count * coded_count > MAX_EXPANSION * length + 1024:
            raise FormatError(f"INDX: group {i} of {length} bytes cannot hold {count} frames of "
                              f"{coded_count} vertices")
        expect_offset = offset + CHUNK_HEAD.size + length + CRC.size
        expect_frame = first + count
    if expect_offset != index_at or expect_frame != frame_count:
        raise FormatError(f"INDX: groups cover frames 0..{expect_frame} and bytes up to {expect_offset}, "
                          f"but the file has {frame_count} frames and the index at byte {index_at}")
    sizes["groups"] = index_at - first_group
    sizes["index"] = file_size - index_at
    if weld_payload is not None:
        # V = V' + D: V' is bounded by the groups, D by the WELD chunk (its stream's expansion).
        header = dataclasses.replace(header, weld=welding.from_payload(weld_payload, header.vertex_count))
    return Layout(header, faces, uvs, frame_count, groups, sizes)

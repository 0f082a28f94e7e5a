"""A slow reference decoder of .akc versions 1.0, 2.0 and 3.0, written from data_formats/akc.md alone.

Plain Python integers and loops over vertices and frames, no NumPy in the decoding logic and no
code shared with the fast decoder (codec.py, predict.py, traversal.py), so that a test comparing
the two checks the fast decoder against the spec rather than against itself. Use it on small
files only (it is thousands of times slower).
"""

import math
import struct
import zlib

import numpy as np
import zstandard

from animkit.errors import FormatError


def _chunk(data, at, tag):
    if at + 16 > len(data):
        raise FormatError(f"reference: {tag} chunk truncated")
    found, length = struct.unpack_from("<4sQ", data, at)
    if found != tag:
        raise FormatError(f"reference: expected {tag}, found {found}")
    end = at + 12 + length
    if end + 4 > len(data):
        raise FormatError(f"reference: {tag} chunk truncated")
    (crc,) = struct.unpack_from("<I", data, end)
    if crc != zlib.crc32(data[at:end]):
        raise FormatError(f"reference: {tag} CRC mismatch")
    return data[at + 12:end], end + 4


def _unzstd(blob, size):
    out = zstandard.ZstdDecompressor().decompress(blob, max_output_size=size)
    if len(out) != size:
        raise FormatError("reference: stream size mismatch")
    return out


def _values(raw, count, planes, axes):
    """Byte planes → per-axis lists of signed integers (axis-major, low plane first)."""
    out = []
    for axis in range(axes):
        column = []
        for i in range(count):
            z = 0
            for p in range(planes):
                z |= raw[(axis * planes + p) * count + i] << (8 * p)
            column.append(-(z >> 1) - 1 if z & 1 else z >> 1)
        out.append(column)
    return out


def _faces_cache_method(payload, t, v):
    """§FACE, cache method: the 3T corner indices, corner by corner."""
    planes, count = payload[1], struct.unpack_from("<I", payload, 2)[0]
    raw = _unzstd(payload[6:], 3 * t + planes * count)
    symbols = raw[:3 * t]
    residuals = _values(raw[3 * t:], count, planes, 1)[0] if count else []
    history = {}            # vertex → every neighbour entry so far, oldest first
    first_seen = set()
    recent = []             # most recently used vertices, newest first, at most 4
    newest, taken = -1, 0
    explicit = [0, 0, 0]    # the last explicit vertex of each corner position
    out = []

    def neighbours(u):
        entries = history.get(u, [])
        window = entries[len(entries) - 16:] if len(entries) > 16 else entries
        distinct = []
        for w in window[::-1]:
            if w not in distinct:
                distinct.append(w)
        return distinct

    for j in range(3 * t):
        corner, s = j % 3, symbols[j]
        if s == 0:
            vertex = newest + 1
        elif 1 <= s <= 4:
            if s > len(recent):
                raise FormatError("reference: empty cache slot")
            vertex = recent[s - 1]
        elif 5 <= s <= 36:
            source = out[j - 1] if s <= 20 else out[j - 2]
            if corner == 0 or (s > 20 and corner != 2):
                raise FormatError("reference: neighbour symbol at the wrong corner")
            listed = neighbours(source)
            if (s - 5) % 16 >= len(listed):
                raise FormatError("reference: neighbour index past the list")
            vertex = listed[(s - 5) % 16]
        elif s == 255:
            if taken == count:
                raise FormatError("reference: too few residuals")
            vertex = (explicit[corner] + residuals[taken]) % 2**32
            explicit[corner] = vertex
            taken += 1
        else:
            raise FormatError("reference: unknown corner symbol")
        if vertex >= v:
            raise FormatError("reference: face index out of range")
        out.append(vertex)
        if vertex not in first_seen:
            first_seen.add(vertex)
            newest = vertex
        recent = [vertex] + [u for u in recent if u != vertex][:3]
        if corner == 2:
            tri = out[-3:]
            for k in range(3):
                a, b = tri[k], tri[(k + 1) % 3]
                if a != b:
                    history.setdefault(a, []).append(b)
                    history.setdefault(b, []).append(a)
    if taken != count:
        raise FormatError("reference: residuals left over")
    return out


def traversal(faces, vertex_count):
    """(order, level, neighbour lists, parallelogram lists) by §Traversal, one vertex at a time."""
    neighbours = [set() for _ in range(vertex_count)]
    for tri in faces:
        for k in range(3):
            a, b = tri[k], tri[(k + 1) % 3]
            if a != b:
                neighbours[a].add(b)
                neighbours[b].add(a)
    # Components: seed = smallest index; found by flood fill from each unlabelled vertex in order.
    seeds, seen = [], [False] * vertex_count
    for v in range(vertex_count):
        if not seen[v]:
            seeds.append(v)
            seen[v] = True
            stack = [v]
            while stack:
                u = stack.pop()
                for w in neighbours[u]:
                    if not seen[w]:
                        seen[w] = True
                        stack.append(w)
    by_edge = {}
    good = [t for t in faces if t[0] != t[1] and t[1] != t[2] and t[2] != t[0]]
    for tri in good:
        for k in range(3):
            v, a, b = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            by_edge.setdefault((min(a, b), max(a, b)), []).append((v, a, b))
    quads = []
    for corners in by_edge.values():
        for i, (v, a, b) in enumerate(corners):
            for j, (c, _, _) in enumerate(corners):
                if i != j and c != v:
                    quads.append((v, a, b, c))
    level = [-1] * vertex_count
    for s in seeds:
        level[s] = 0
    current = 0
    while min(level) < 0:
        current += 1
        new = {v for v, a, b, c in quads
               if level[v] < 0 and 0 <= level[a] < current and 0 <= level[b] < current and 0 <= level[c] < current}
        if not new:
            new = {w for u in range(vertex_count) if 0 <= level[u] < current for w in neighbours[u] if level[w] < 0}
        for v in new:
            level[v] = current
    order = sorted(range(vertex_count), key=lambda v: (level[v], v))
    lower = [[u for u in neighbours[v] if level[u] < level[v]] for v in range(vertex_count)]
    pars = [[] for _ in range(vertex_count)]
    for v, a, b, c in quads:
        if level[a] < level[v] and level[b] < level[v] and level[c] < level[v]:
            pars[v].append((a, b, c))
    return order, lower, pars


def _mean(total, count):
    return (2 * total + count) // (2 * count)


def _predict(values, v, mode, lower, pars):
    """Spatial prediction of vertex v from already decoded ``values`` (a dict vertex → int)."""
    if mode == 0:
        return 0
    if mode == 2 and pars[v]:
        return _mean(sum(values[a] + values[b] - values[c] for a, b, c in pars[v]), len(pars[v]))
    if lower[v]:
        return _mean(sum(values[u] for u in lower[v]), len(lower[v]))
    return 0


def _spatial(residuals, mode, order, lower, pars):
    values = {}
    for v in order:
        values[v] = residuals[v] + _predict(values, v, mode, lower, pars)
    return values


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _sub(u, v):
    return (u[0] - v[0], u[1] - v[1], u[2] - v[2])


def _frame(pa, pb, pc):
    pa, pb, pc = (tuple(float(c) for c in p) for p in (pa, pb, pc))  # binary64, as the spec says
    e1, e2 = _sub(pb, pa), _sub(pc, pa)
    m = _cross(e1, e2)
    length = math.sqrt(math.sqrt(_dot(m, m)))
    e3 = (m[0] / length, m[1] / length, m[2] / length) if length > 0 else (0.0, 0.0, 0.0)
    return e1, e2, e3, length


def _rigid_coefficients(key, v, pars):
    """(a, b, c, alpha, beta, gamma) of every usable triangle of v, from the keyframe."""
    out = []
    for a, b, c in pars[v]:
        e1, e2, e3, length = _frame(key[a], key[b], key[c])
        if length == 0:
            continue
        det = _dot(e1, _cross(e2, e3))
        d = _sub(tuple(map(float, key[v])), tuple(map(float, key[a])))
        out.append((a, b, c, _dot(d, _cross(e2, e3)) / det, _dot(e1, _cross(d, e3)) / det,
                    _dot(e1, _cross(e2, d)) / det))
    return out


def _rigid_predict(frame, key, v, coefficients, lower):
    """Prediction (3 integers) of v in a frame whose earlier levels are decoded."""
    if coefficients:
        total = [0, 0, 0]
        for a, b, c, al, be, ga in coefficients:
            e1, e2, e3, _ = _frame(frame[a], frame[b], frame[c])
            for i in range(3):
                p = float(frame[a][i]) + al * e1[i] + be * e2[i] + ga * e3[i]
                total[i] += int(min(max(round(p), -2.0**24), 2.0**24))
        return [_mean(t, len(coefficients)) for t in total]
    if lower[v]:
        return [key[v][i] + _mean(sum(frame[u][i] - key[u][i] for u in lower[v]), len(lower[v])) for i in range(3)]
    return list(key[v])


def _decode_rigid(group, stream, key_modes, motion, order, lower, pars, n, v):
    """Motion mode 3 (§Rigid motion): keyframe spatially, then every frame vertex by vertex."""
    for axis in range(3):
        key_res = {order[r]: stream[axis][r] for r in range(v)}
        x0 = _spatial(key_res, key_modes[axis], order, lower, pars)
        for vert in range(v):
            group[0][vert][axis] = x0[vert]
    keyi = [tuple(group[0][vert]) for vert in range(v)]
    coefficients = {vert: _rigid_coefficients(keyi, vert, pars) for vert in range(v)}
    orders = [m // 16 for m in motion]
    for r, vert in enumerate(order):
        prev_e, vel = [0, 0, 0], [0, 0, 0]
        for f in range(n):
            pred = _rigid_predict(group[f], keyi, vert, coefficients[vert], lower)
            if f == 0:
                pred0 = pred
                prev_e = [keyi[vert][i] - pred0[i] for i in range(3)]
                continue
            for i in range(3):
                y = stream[i][v + r * (n - 1) + (f - 1)]
                if orders[i] == 0:
                    e = y
                elif orders[i] == 1:
                    e = prev_e[i] + y
                else:
                    vel[i] += y
                    e = prev_e[i] + vel[i]
                prev_e[i] = e
                group[f][vert][i] = pred[i] + e


def _weld_map(payload, v):
    """§WELD: the coded index of every vertex (duplicates share their representative's)."""
    if len(payload) < 9:
        raise FormatError("reference: WELD too short")
    coded, count, planes = struct.unpack_from("<IIB", payload)
    if coded < 1 or count < 1 or coded + count != v or not 1 <= planes <= 4:
        raise FormatError("reference: WELD counts")
    gaps, spans = _values(_unzstd(payload[9:], 2 * planes * count), count, planes, 2)
    representative_of, previous = {}, -1
    for gap, span in zip(gaps, spans):
        if gap < 0 or span < 0:
            raise FormatError("reference: WELD negative value")
        duplicate = previous + 1 + gap
        representative_of[duplicate] = duplicate - 1 - span
        previous = duplicate
    if previous >= v or any(r < 0 or r in representative_of for r in representative_of.values()):
        raise FormatError("reference: WELD index")
    code, next_code = [0] * v, 0
    for vertex in range(v):
        if vertex in representative_of:
            code[vertex] = code[representative_of[vertex]]  # smaller: already numbered
        else:
            code[vertex] = next_code
            next_code += 1
    return code


def _read_fixed(path):
    """(file bytes, HEAD fields, triangles, coded index of each vertex or None) of a file:
    signature, HEAD, FACE and, in 3.0, WELD by the spec."""
    with open(path, "rb") as handle:
        data = handle.read()
    if data[:8] != b"\x89AKC\r\n\x1a\n":
        raise FormatError("reference: bad signature")
    head, at = _chunk(data, 8, b"HEAD")
    major, _, v, t = struct.unpack_from("<HHII", head)
    if major not in (1, 2, 3):
        raise FormatError("reference: unknown version")
    face_payload, at = _chunk(data, at, b"FACE")
    if major >= 2 and face_payload[0] == 0x81:
        flat = _faces_cache_method(face_payload, t, v)
    elif 1 <= face_payload[0] <= 4:
        planes = face_payload[0]
        deltas = _values(_unzstd(face_payload[1:], planes * 3 * t), 3 * t, planes, 1)[0]
        flat, running = [], 0
        for d in deltas:
            running += d
            flat.append(running)
    else:
        raise FormatError("reference: unknown FACE method")
    if any(not 0 <= i < v for i in flat):
        raise FormatError("reference: face index out of range")
    code = None
    if major == 3:
        weld_payload, at = _chunk(data, at, b"WELD")
        code = _weld_map(weld_payload, v)
    return data, head, [tuple(flat[3 * i:3 * i + 3]) for i in range(t)], code


def faces(path):
    """The triangles of an .akc file as int32 (T, 3), the slow way."""
    _, _, tris, _ = _read_fixed(path)
    return np.array(tris, dtype=np.int32).reshape(-1, 3)


def decode(path):
    """Every frame of an .akc file as float32 (F, V, 3), the slow way."""
    data, head, faces, code = _read_fixed(path)
    _, _, full_v, _, _, bits = struct.unpack_from("<HHIIIB", head)
    v = full_v
    if code is not None:
        # Welded: the groups hold the coded vertices, traversed along the welded triangles.
        v = max(code) + 1
        faces = [tuple(code[i] for i in tri) for tri in faces]
    lo = struct.unpack_from("<3d", head, 20)
    (step,) = struct.unpack_from("<d", head, 68)
    order, lower, pars = traversal(faces, v)
    index_at = struct.unpack_from("<Q", data, len(data) - 16)[0]
    index, _ = _chunk(data, index_at, b"INDX")
    frame_count, group_count = struct.unpack_from("<II", index)
    frames = []
    for g in range(group_count):
        offset, first, n = struct.unpack_from("<QII", index, 8 + 16 * g)
        payload, _ = _chunk(data, offset, b"GRUP")
        fields = struct.unpack_from("<II3B3BBB", payload)
        key, motion, planes = fields[2:5], fields[5:8], fields[8]
        (length,) = struct.unpack_from("<Q", payload, 16)
        stream = _values(_unzstd(payload[24:24 + length], 3 * planes * n * v), n * v, planes, 3)
        group = [[[0] * 3 for _ in range(v)] for _ in range(n)]
        if n > 1 and motion[0] % 16 == 3:
            _decode_rigid(group, stream, key, motion, order, lower, pars, n, v)
            frames.extend(group)
            continue
        for axis in range(3):
            column = stream[axis]
            # Stream order: keyframe residuals by rank, then motion residuals vertex-major by rank.
            key_res = {order[r]: column[r] for r in range(v)}
            x0 = _spatial(key_res, key[axis], order, lower, pars)
            for vert in range(v):
                group[0][vert][axis] = x0[vert]
            k, mode = motion[axis] // 16, motion[axis] % 16
            previous, velocity = dict(x0), {u: 0 for u in range(v)}
            for f in range(1, n):
                res = {order[r]: column[v + r * (n - 1) + (f - 1)] for r in range(v)}
                y = _spatial(res, mode, order, lower, pars)
                for vert in range(v):
                    if k == 0:
                        value = y[vert]
                    elif k == 1:
                        value = previous[vert] + y[vert]
                    else:
                        velocity[vert] += y[vert]
                        value = previous[vert] + velocity[vert]
                    group[f][vert][axis] = value
                    previous[vert] = value
        frames.extend(group)
    if code is not None:
        frames = [[frame[code[vertex]] for vertex in range(full_v)] for frame in frames]
    q = np.array(frames, dtype=np.float64).reshape(frame_count, full_v, 3)
    if ((q < 0) | (q > 2**bits - 1)).any():
        raise FormatError("reference: grid index out of range")
    return (np.array(lo) + q * step).astype(np.float32)

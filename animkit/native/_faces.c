/* The FACE chunk's "cache" method (data_formats/akc.md §FACE): each triangle corner coded
 * relative to what the decoder already knows, in the caller's triangle order and corner order.
 *
 * A corner's vertex is the next never-seen index, one of the 4 most recently used vertices, a
 * recent neighbour of the previous corner (or of corner 0), or an explicit difference from the
 * last explicit vertex at the same corner position (0, 1, 2). The algorithm is sequential per
 * corner, hence C; the pure-Python twin in animkit/cache/faces.py is the reference and a test
 * requires both to be equal. Per corner it does a few dozen instructions on registers and one or
 * two cache lines: a vertex's recent adjacency is a ring of 16 entries (one line), not a linked
 * list, and the cache's move-to-front and the neighbour lists' dedupe have no data-dependent
 * branches.
 *
 * Every index read from a payload is bounds-checked here (the decoder's input comes from files).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define CACHE 4
#define WINDOW 16
#define SYM_NEW 0
#define SYM_CACHE 1                          /* 1..4: cache slot (0 = most recent) */
#define SYM_NEAR_PREV (SYM_CACHE + CACHE)    /* 5..20: neighbour of the previous corner */
#define SYM_NEAR_FIRST (SYM_NEAR_PREV + WINDOW) /* 21..36: neighbour of corner 0 (corner 2 only) */
#define SYM_END (SYM_NEAR_FIRST + WINDOW)
#define SYM_EXPLICIT 255
#define EMPTY UINT32_MAX  /* an empty cache slot: no vertex (V <= 2^32 - 1) */

/* The decoder's tables. A vertex's adjacency matters only through its last WINDOW entries, so
 * each seen vertex owns a ring of WINDOW entries (one 64-byte line) and a count; rings are handed
 * out in first-seen order, at most min(V, 3T) of them. */
typedef struct {
    int32_t *slot;      /* per vertex: its ring, -1 = not seen yet */
    uint32_t *mark;     /* per vertex: the last neighbour query that listed it (dedupes a ring) */
    uint32_t *ring;     /* WINDOW entries per ring, entry (count - 1) mod WINDOW the newest */
    uint32_t *count;    /* per ring: entries ever added */
    void *block;
} Tables;

static int tables_init(Tables *s, Py_ssize_t vertices, Py_ssize_t triangles)
{
    const size_t V = (size_t)(vertices > 0 ? vertices : 1), T = (size_t)triangles;
    const size_t R = (V < 3 * T ? V : 3 * T) + 1;
    /* rings first, 64-byte aligned within the block (malloc gives 16) */
    char *p = malloc(R * WINDOW * sizeof(uint32_t) + 64 + R * sizeof(uint32_t) + 2 * V * sizeof(int32_t));
    s->block = p;
    if (!p) return -1;
    s->ring = (uint32_t *)(((uintptr_t)p + 63) & ~(uintptr_t)63);
    s->count = s->ring + R * WINDOW;
    s->slot = (int32_t *)(s->count + R);
    s->mark = (uint32_t *)(s->slot + V);
    memset(s->slot, 0xff, V * sizeof(int32_t));
    memset(s->mark, 0, V * sizeof(uint32_t));
    return 0;
}

/* The rest of the state lives in locals of the coding loop (registers: stores through the
 * tables cannot alias them), declared by RECENT and changed only by the macros below. */
#define RECENT                                                                                    \
    uint32_t c0 = EMPTY, c1 = EMPTY, c2 = EMPTY, c3 = EMPTY; /* the cache, most recent first */ \
    int cached = 0;                                                                             \
    int32_t rings = 0;                                                                          \
    int64_t last_new = -1;       /* the vertex most recently seen first; -1 before any */       \
    uint32_t last_explicit[3] = {0, 0, 0}; /* per corner position */                            \
    uint32_t query = 0           /* neighbour queries so far: at most 3T < 2^31, never wraps */

#define CACHED(i) ((i) == 0 ? c0 : (i) == 1 ? c1 : (i) == 2 ? c2 : c3)

/* The distinct neighbours among u's WINDOW most recent adjacency entries, most recent first,
 * into out[]; only the first `want` of them (the decoder needs the list up to one symbol's
 * index); their number into `found`. u has been seen (every corner is, before its triangle's
 * edges are added). A ring is walked newest first, each value kept at its first occurrence. */
#define NEAR(u, want, out, found)                                                                 \
    do {                                                                                        \
        const int32_t r_ = s.slot[u];                                                           \
        const uint32_t n_ = s.count[r_], *ring_ = s.ring + (size_t)r_ * WINDOW, q_ = ++query;  \
        const int entries_ = n_ < WINDOW ? (int)n_ : WINDOW;                                    \
        uint32_t at_ = n_;                                                                      \
        found = 0;                                                                              \
        for (int step_ = 0; step_ < entries_ && found < (want); step_++) {                     \
            const uint32_t w_ = ring_[--at_ % WINDOW];                                          \
            const int fresh_ = s.mark[w_] != q_;  /* branch-free: out[found] always written */ \
            s.mark[w_] = q_;                                                                    \
            (out)[found] = w_;                                                                  \
            found += fresh_;                                                                    \
        }                                                                                       \
    } while (0)

/* After a corner: first-seen bookkeeping (a new vertex gets the next ring) and move-to-front in
 * the cache, without branches: empty slots hold EMPTY, which no vertex equals, and slot i takes
 * slot i - 1's vertex when v was not among slots 0..i-1. Sets `ring_of` to v's ring. */
#define TOUCH(v, ring_of)                                                                         \
    do {                                                                                        \
        const int32_t old_ = s.slot[v], fresh_ = old_ < 0;                                      \
        s.count[rings] = 0;  /* the next ring (R > rings): reset whether or not it is taken */ \
        (ring_of) = fresh_ ? rings : old_;                                                      \
        s.slot[v] = (ring_of);                                                                  \
        rings += fresh_;                                                                        \
        last_new = fresh_ ? (int64_t)(v) : last_new;                                            \
        const int m1_ = c0 != (v), m2_ = m1_ & (c1 != (v)), m3_ = m2_ & (c2 != (v));            \
        cached += m3_ & (c3 != (v)) & (cached < CACHE);                                         \
        c3 = m3_ ? c2 : c3;                                                                     \
        c2 = m2_ ? c1 : c2;                                                                     \
        c1 = m1_ ? c0 : c1;                                                                     \
        c0 = (v);                                                                               \
    } while (0)

/* After a triangle: its edges (i0 i1), (i1 i2), (i2 i0), skipping degenerate ones, both ways;
 * r[k] is the ring of corner k's vertex. */
#define PUSH(r, y) (s.ring[(size_t)(r) * WINDOW + s.count[r]++ % WINDOW] = (y))
/* Both entries a vertex gets from a triangle of three distinct corners, in the order above. */
#define PUSH2(r, y, z)                                                                            \
    do {                                                                                        \
        uint32_t *line_ = s.ring + (size_t)(r) * WINDOW;                                        \
        const uint32_t n_ = s.count[r];                                                         \
        line_[n_ % WINDOW] = (y);                                                               \
        line_[(n_ + 1) % WINDOW] = (z);                                                         \
        s.count[r] = n_ + 2;                                                                    \
    } while (0)
#define ADD_EDGES(t, r)                                                                           \
    do {                                                                                        \
        if (t[0] != t[1] && t[1] != t[2] && t[2] != t[0]) {                                     \
            PUSH2(r[0], t[1], t[2]);                                                            \
            PUSH2(r[1], t[0], t[2]);                                                            \
            PUSH2(r[2], t[1], t[0]);                                                            \
        } else {                                                                                \
            if (t[0] != t[1]) { PUSH(r[0], t[1]); PUSH(r[1], t[0]); }                           \
            if (t[1] != t[2]) { PUSH(r[1], t[2]); PUSH(r[2], t[1]); }                           \
            if (t[2] != t[0]) { PUSH(r[2], t[0]); PUSH(r[0], t[2]); }                           \
        }                                                                                       \
    } while (0)

static int find(const uint32_t *list, int count, uint32_t v)
{
    for (int i = 0; i < count; i++)
        if (list[i] == v) return i;
    return -1;
}

/* Symbols (3T) and explicit residuals (int64, at most 3T); returns the residual count. The
 * wrapper guarantees 0 <= faces < vertices. */
static Py_ssize_t encode(const int64_t *faces, Py_ssize_t triangles, Tables s, uint8_t *symbols, int64_t *residuals)
{
    RECENT;
    Py_ssize_t explicit = 0;
    uint32_t near[WINDOW];
    for (Py_ssize_t t = 0; t < triangles; t++) {
        uint32_t tri[3];
        int32_t ring[3];
        for (int k = 0; k < 3; k++) tri[k] = (uint32_t)faces[3 * t + k];
        for (int k = 0; k < 3; k++) {
            const uint32_t v = tri[k], cache[CACHE] = {c0, c1, c2, c3};
            int sym = -1, j, n;
            if (s.slot[v] < 0 && (int64_t)v == last_new + 1) sym = SYM_NEW;
            else if ((j = find(cache, cached, v)) >= 0) sym = SYM_CACHE + j;
            if (sym < 0 && k >= 1) {
                NEAR(tri[k - 1], WINDOW, near, n);
                if ((j = find(near, n, v)) >= 0) sym = SYM_NEAR_PREV + j;
            }
            if (sym < 0 && k == 2) {
                NEAR(tri[0], WINDOW, near, n);
                if ((j = find(near, n, v)) >= 0) sym = SYM_NEAR_FIRST + j;
            }
            if (sym < 0) {
                sym = SYM_EXPLICIT;
                residuals[explicit++] = (int64_t)(int32_t)(v - last_explicit[k]);  /* wraps mod 2^32 */
                last_explicit[k] = v;
            }
            symbols[3 * t + k] = (uint8_t)sym;
            TOUCH(v, ring[k]);
        }
        ADD_EDGES(tri, ring);
    }
    return explicit;
}

/* Faces (3T uint32) from symbols and residuals; 0, or a negative code naming the first error
 * (its corner in *where). */
static int decode(const uint8_t *symbols, Py_ssize_t triangles, const int64_t *residuals, Py_ssize_t explicit,
                  uint32_t vertices, Tables s, uint32_t *faces, Py_ssize_t *where)
{
    RECENT;
    Py_ssize_t used = 0;
    uint32_t near[WINDOW];
    for (Py_ssize_t t = 0; t < triangles; t++) {
        uint32_t *tri = faces + 3 * t;
        int32_t ring[3];
        for (int k = 0; k < 3; k++) {
            const int sym = symbols[3 * t + k];
            int64_t v = -1;
            int n, i;
            if (sym == SYM_NEW) {
                v = last_new + 1;
            } else if (sym < SYM_NEAR_PREV) {
                i = sym - SYM_CACHE;
                if (i < cached) v = CACHED(i);
            } else if (sym < SYM_NEAR_FIRST) {
                i = sym - SYM_NEAR_PREV;
                if (k >= 1) {
                    NEAR(tri[k - 1], i + 1, near, n);
                    if (i < n) v = near[i];
                }
            } else if (sym < SYM_END) {
                i = sym - SYM_NEAR_FIRST;
                if (k == 2) {
                    NEAR(tri[0], i + 1, near, n);
                    if (i < n) v = near[i];
                }
            } else if (sym == SYM_EXPLICIT) {
                *where = 3 * t + k;
                if (used >= explicit) return -2;
                const int64_t r = residuals[used++];
                if (r < INT32_MIN || r > INT32_MAX) return -3;
                v = (uint32_t)(last_explicit[k] + (uint32_t)r);
                last_explicit[k] = (uint32_t)v;
            } else {
                *where = 3 * t + k;
                return -4;
            }
            if (v < 0 || v >= vertices) {
                *where = 3 * t + k;
                return v < 0 ? -5 : -6;
            }
            tri[k] = (uint32_t)v;
            TOUCH((uint32_t)v, ring[k]);
        }
        ADD_EDGES(tri, ring);
    }
    *where = used == explicit ? -1 : 3 * triangles;
    return used == explicit ? 0 : -7;
}

static int vertices_arg(long long vertices)
{
    return vertices >= 1 && vertices <= (long long)UINT32_MAX;
}

/* Ring numbers are int32: at most 3T of them. */
static int triangles_arg(Py_ssize_t triangles) { return triangles <= (INT32_MAX - 1) / 3; }

static PyObject *py_encode(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer faces, symbols, residuals;
    long long vertices;
    if (!PyArg_ParseTuple(args, "y*Lw*w*", &faces, &vertices, &symbols, &residuals)) return NULL;
    const Py_ssize_t triangles = faces.len / (3 * (Py_ssize_t)sizeof(int64_t));
    Py_ssize_t explicit = -1;
    int ok = vertices_arg(vertices) && triangles_arg(triangles) && faces.len == triangles * 3 * (Py_ssize_t)sizeof(int64_t) &&
             symbols.len == 3 * triangles && residuals.len == 3 * triangles * (Py_ssize_t)sizeof(int64_t);
    const int64_t *f = faces.buf;
    for (Py_ssize_t i = 0; ok && i < 3 * triangles; i++) ok = f[i] >= 0 && f[i] < vertices;
    if (ok) {
        Tables s;
        int mem = 0;
        Py_BEGIN_ALLOW_THREADS
        mem = tables_init(&s, (Py_ssize_t)vertices, triangles);
        if (mem == 0) explicit = encode(f, triangles, s, symbols.buf, residuals.buf);
        free(s.block);
        Py_END_ALLOW_THREADS
        if (mem) PyErr_NoMemory();
    } else {
        PyErr_SetString(PyExc_ValueError, "encode: faces must be 3T int64 in 0..V-1, symbols 3T bytes, residuals 3T int64");
    }
    PyBuffer_Release(&faces);
    PyBuffer_Release(&symbols);
    PyBuffer_Release(&residuals);
    return explicit < 0 ? NULL : PyLong_FromSsize_t(explicit);
}

static PyObject *py_decode(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer symbols, residuals, faces;
    long long vertices;
    if (!PyArg_ParseTuple(args, "y*y*Lw*", &symbols, &residuals, &vertices, &faces)) return NULL;
    const Py_ssize_t triangles = symbols.len / 3;
    const Py_ssize_t explicit = residuals.len / (Py_ssize_t)sizeof(int64_t);
    PyObject *result = NULL;
    if (vertices_arg(vertices) && triangles_arg(triangles) && symbols.len == 3 * triangles &&
        residuals.len == explicit * (Py_ssize_t)sizeof(int64_t) &&
        faces.len == 3 * triangles * (Py_ssize_t)sizeof(uint32_t)) {
        Tables s;
        int mem = 0, code = 0;
        Py_ssize_t where = -1;
        Py_BEGIN_ALLOW_THREADS
        mem = tables_init(&s, (Py_ssize_t)vertices, triangles);
        if (mem == 0)
            code = decode(symbols.buf, triangles, residuals.buf, explicit, (uint32_t)vertices, s, faces.buf, &where);
        free(s.block);
        Py_END_ALLOW_THREADS
        if (mem) PyErr_NoMemory();
        else result = Py_BuildValue("(in)", code, where);
    } else {
        PyErr_SetString(PyExc_ValueError, "decode: symbols 3T bytes, residuals int64, faces 3T uint32, 1 <= V < 2^32");
    }
    PyBuffer_Release(&symbols);
    PyBuffer_Release(&residuals);
    PyBuffer_Release(&faces);
    return result;
}

static PyMethodDef methods[] = {
    {"encode", py_encode, METH_VARARGS,
     "encode(faces int64, V, symbols out, residuals out) -> number of explicit residuals"},
    {"decode", py_decode, METH_VARARGS,
     "decode(symbols, residuals int64, V, faces uint32 out) -> (0 or a negative error code, corner)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_faces", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__faces(void) { return PyModule_Create(&module); }

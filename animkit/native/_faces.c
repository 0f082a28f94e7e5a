/* The FACE chunk's "cache" method (data_formats/akc.md §FACE): each triangle corner coded
 * relative to what the decoder already knows, in the caller's triangle order and corner order.
 *
 * A corner's vertex is the next never-seen index, one of the 4 most recently used vertices, a
 * recent neighbour of the previous corner (or of corner 0), or an explicit difference from the
 * last explicit vertex at the same corner position (0, 1, 2). The algorithm is sequential per corner, hence C; the pure-Python twin
 * in animkit/cache/faces.py is the reference and a test requires both to be equal.
 *
 * Every index read from a payload is bounds-checked here (the decoder's input comes from files).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <stdlib.h>

#define CACHE 4
#define WINDOW 16
#define SYM_NEW 0
#define SYM_CACHE 1                          /* 1..4: cache slot (0 = most recent) */
#define SYM_NEAR_PREV (SYM_CACHE + CACHE)    /* 5..20: neighbour of the previous corner */
#define SYM_NEAR_FIRST (SYM_NEAR_PREV + WINDOW) /* 21..36: neighbour of corner 0 (corner 2 only) */
#define SYM_END (SYM_NEAR_FIRST + WINDOW)
#define SYM_EXPLICIT 255

typedef struct {
    int64_t *head;      /* per vertex: its latest adjacency entry, -1 = none */
    int64_t *next;      /* per entry: the previous entry of the same vertex */
    uint32_t *value;    /* per entry: the neighbour */
    int64_t entries;
    uint8_t *seen;
    uint32_t cache[CACHE];
    int cached;
    int64_t last_new;   /* the vertex most recently seen for the first time; -1 before any */
    uint32_t last_explicit[3];  /* per corner position */
} State;

static int state_init(State *s, Py_ssize_t vertices, Py_ssize_t triangles)
{
    s->head = malloc((size_t)(vertices > 0 ? vertices : 1) * sizeof(int64_t));
    s->seen = calloc((size_t)(vertices > 0 ? vertices : 1), 1);
    s->next = malloc((size_t)(6 * triangles + 1) * sizeof(int64_t));
    s->value = malloc((size_t)(6 * triangles + 1) * sizeof(uint32_t));
    if (!s->head || !s->seen || !s->next || !s->value) return -1;
    for (Py_ssize_t i = 0; i < vertices; i++) s->head[i] = -1;
    s->entries = 0;
    s->cached = 0;
    s->last_new = -1;
    s->last_explicit[0] = s->last_explicit[1] = s->last_explicit[2] = 0;
    return 0;
}

static void state_free(State *s)
{
    free(s->head);
    free(s->seen);
    free(s->next);
    free(s->value);
}

/* The distinct neighbours among u's WINDOW most recent adjacency entries, most recent first;
 * only the first `want` of them (the decoder needs the list up to one symbol's index). */
static int candidates_upto(const State *s, uint32_t u, uint32_t *out, int want)
{
    int count = 0;
    int64_t e = s->head[u];
    for (int step = 0; step < WINDOW && e >= 0 && count < want; step++, e = s->next[e]) {
        const uint32_t w = s->value[e];
        int dup = 0;
        for (int i = 0; i < count && !dup; i++) dup = out[i] == w;
        if (!dup) out[count++] = w;
    }
    return count;
}

static int candidates(const State *s, uint32_t u, uint32_t *out) { return candidates_upto(s, u, out, WINDOW); }

/* After a corner: first-seen bookkeeping and move-to-front in the cache. */
static void touch(State *s, uint32_t v)
{
    if (!s->seen[v]) {
        s->seen[v] = 1;
        s->last_new = v;
    }
    int at = s->cached < CACHE ? s->cached : CACHE - 1;
    for (int i = 0; i < s->cached; i++)
        if (s->cache[i] == v) { at = i; break; }
    if (at == s->cached) s->cached++;
    for (int i = at; i > 0; i--) s->cache[i] = s->cache[i - 1];
    s->cache[0] = v;
}

static void push(State *s, uint32_t x, uint32_t y)
{
    s->value[s->entries] = y;
    s->next[s->entries] = s->head[x];
    s->head[x] = s->entries++;
}

/* After a triangle: its edges (i0 i1), (i1 i2), (i2 i0), skipping degenerate ones, both ways. */
static void add_edges(State *s, const uint32_t *t)
{
    for (int k = 0; k < 3; k++) {
        const uint32_t x = t[k], y = t[(k + 1) % 3];
        if (x != y) {
            push(s, x, y);
            push(s, y, x);
        }
    }
}

static int find(const uint32_t *list, int count, uint32_t v)
{
    for (int i = 0; i < count; i++)
        if (list[i] == v) return i;
    return -1;
}

/* Symbols (3T) and explicit residuals (int64, at most 3T); returns the residual count. The
 * wrapper guarantees 0 <= faces < vertices. */
static Py_ssize_t encode(const int64_t *faces, Py_ssize_t triangles, State *s, uint8_t *symbols, int64_t *residuals)
{
    Py_ssize_t explicit = 0;
    uint32_t near[WINDOW];
    for (Py_ssize_t t = 0; t < triangles; t++) {
        uint32_t tri[3];
        for (int k = 0; k < 3; k++) tri[k] = (uint32_t)faces[3 * t + k];
        for (int k = 0; k < 3; k++) {
            const uint32_t v = tri[k];
            int sym = -1, j;
            if (!s->seen[v] && (int64_t)v == s->last_new + 1) sym = SYM_NEW;
            else if ((j = find(s->cache, s->cached, v)) >= 0) sym = SYM_CACHE + j;
            else if (k >= 1 && (j = find(near, candidates(s, tri[k - 1], near), v)) >= 0) sym = SYM_NEAR_PREV + j;
            else if (k == 2 && (j = find(near, candidates(s, tri[0], near), v)) >= 0) sym = SYM_NEAR_FIRST + j;
            if (sym < 0) {
                sym = SYM_EXPLICIT;
                residuals[explicit++] = (int64_t)(int32_t)(v - s->last_explicit[k]);  /* wraps mod 2^32 */
                s->last_explicit[k] = v;
            }
            symbols[3 * t + k] = (uint8_t)sym;
            touch(s, v);
        }
        add_edges(s, tri);
    }
    return explicit;
}

/* Faces (3T uint32) from symbols and residuals; 0, or a negative code naming the first error. */
static int decode(const uint8_t *symbols, Py_ssize_t triangles, const int64_t *residuals, Py_ssize_t explicit,
                  uint32_t vertices, State *s, uint32_t *faces, Py_ssize_t *where)
{
    Py_ssize_t used = 0;
    uint32_t near[WINDOW];
    for (Py_ssize_t t = 0; t < triangles; t++) {
        uint32_t *tri = faces + 3 * t;
        for (int k = 0; k < 3; k++) {
            const int sym = symbols[3 * t + k];
            int64_t v = -1;
            *where = 3 * t + k;
            if (sym == SYM_NEW) {
                v = s->last_new + 1;
            } else if (sym < SYM_NEAR_PREV) {
                if (sym - SYM_CACHE < s->cached) v = s->cache[sym - SYM_CACHE];
            } else if (sym < SYM_NEAR_FIRST) {
                const int i = sym - SYM_NEAR_PREV;
                if (k >= 1 && i < candidates_upto(s, tri[k - 1], near, i + 1)) v = near[i];
            } else if (sym < SYM_END) {
                const int i = sym - SYM_NEAR_FIRST;
                if (k == 2 && i < candidates_upto(s, tri[0], near, i + 1)) v = near[i];
            } else if (sym == SYM_EXPLICIT) {
                if (used >= explicit) return -2;
                const int64_t r = residuals[used++];
                if (r < INT32_MIN || r > INT32_MAX) return -3;
                v = (uint32_t)(s->last_explicit[k] + (uint32_t)r);
                s->last_explicit[k] = (uint32_t)v;
            } else {
                return -4;
            }
            if (v < 0) return -5;
            if (v >= vertices) return -6;
            tri[k] = (uint32_t)v;
            touch(s, (uint32_t)v);
        }
        add_edges(s, tri);
    }
    *where = used == explicit ? -1 : 3 * triangles;
    return used == explicit ? 0 : -7;
}

static int vertices_arg(long long vertices)
{
    return vertices >= 1 && vertices <= (long long)UINT32_MAX;
}

static PyObject *py_encode(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer faces, symbols, residuals;
    long long vertices;
    if (!PyArg_ParseTuple(args, "y*Lw*w*", &faces, &vertices, &symbols, &residuals)) return NULL;
    const Py_ssize_t triangles = faces.len / (3 * (Py_ssize_t)sizeof(int64_t));
    Py_ssize_t explicit = -1;
    int ok = vertices_arg(vertices) && faces.len == triangles * 3 * (Py_ssize_t)sizeof(int64_t) &&
             symbols.len == 3 * triangles && residuals.len == 3 * triangles * (Py_ssize_t)sizeof(int64_t);
    const int64_t *f = faces.buf;
    for (Py_ssize_t i = 0; ok && i < 3 * triangles; i++) ok = f[i] >= 0 && f[i] < vertices;
    if (ok) {
        State s;
        int mem = 0;
        Py_BEGIN_ALLOW_THREADS
        mem = state_init(&s, (Py_ssize_t)vertices, triangles);
        if (mem == 0) explicit = encode(f, triangles, &s, symbols.buf, residuals.buf);
        state_free(&s);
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
    if (vertices_arg(vertices) && symbols.len == 3 * triangles &&
        residuals.len == explicit * (Py_ssize_t)sizeof(int64_t) &&
        faces.len == 3 * triangles * (Py_ssize_t)sizeof(uint32_t)) {
        State s;
        int mem = 0, code = 0;
        Py_ssize_t where = -1;
        Py_BEGIN_ALLOW_THREADS
        mem = state_init(&s, (Py_ssize_t)vertices, triangles);
        if (mem == 0)
            code = decode(symbols.buf, triangles, residuals.buf, explicit, (uint32_t)vertices, &s, faces.buf, &where);
        state_free(&s);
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

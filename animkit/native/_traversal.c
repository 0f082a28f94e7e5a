/* The decoding order of a mesh's vertices (data_formats/akc.md §Traversal): the same arrays as
 * the NumPy path of animkit.cache.traversal.build, element for element.
 *
 * Linear in the mesh, with no comparison sort on the hot path:
 * - corners are bucketed by vertex (a counting sort), each entry holding the corner's two other
 *   vertices, so a vertex's neighbours, triangles and parallelograms are one contiguous scan;
 * - edges are found by visiting the vertices in index order: an edge {u, w}, u < w, is named
 *   when u is visited, through a table stamped with u (no edge list sorted or searched); an edge
 *   keeps the XOR of its corners, which on a manifold edge gives each corner its opposite;
 * - the wavefront counts visited corners per triangle: a triangle whose three corners are
 *   visited completes the parallelograms of the vertices opposite its edges, so each level
 *   looks only at what the previous level added;
 * - a vertex's predictor lists are a handful of entries, put in order by insertion sort.
 * Work arrays are int32 (V and 6T below 2^31; the caller uses the NumPy path beyond) in one
 * allocation; the outputs are widened to int64 straight into the bytes objects returned.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef int32_t i32;
typedef int64_t i64;

/* Corner k of triangle t is named 4t + k (its triangle and position are a shift and a mask).
 * Per triangle, one 32-byte record holds its corners' vertices (slots 0..2) and across each
 * corner's edge the opposite vertex (slots 4..6): what completing a triangle reads, together. */
#define CORNER(t, k) (4 * (t) + (k))
#define TRI(c) ((c) >> 2)
#define VERTEX(c) ((c) + ((c) & ~3))     /* slot of corner c's vertex: 8t + k */
#define OPPOSITE(c) (VERTEX(c) + 4)      /* slot of its opposite vertex */
static const int NEXT[3] = {1, 2, 0};

/* A corner (v, a, b) as listed under v, and across its edge {a, b} the opposite vertex o. */
typedef struct {
    i32 a, b, o;
} Corner;

/* An edge {lo, hi} as listed under lo, and the corner opposite it. */
typedef struct {
    i32 hi, corner;
} Edge;

/* A parallelogram (a, b, c) of one vertex, in rank space. */
typedef struct {
    i32 a, b, c;
} Triple;

/* An opposite vertex when no other triangle has the edge; values <= OPP_GROUP name the edge's
 * group (OPP_GROUP - g) when three or more triangles share it. */
#define OPP_NONE (-1)
#define OPP_GROUP (-2)

/* Flags per vertex in the wavefront. */
#define VISITED 1
#define CANDIDATE 2  /* taken into the level being built */

typedef struct {
    Py_ssize_t V, T;
    i32 *tri;             /* 8T: per triangle its vertices and opposite vertices (see VERTEX) */
    unsigned char *hits;  /* T: corners of the triangle visited so far; starts at 4 when the
                             triangle repeats a vertex, so it never reaches 3 (no parallelograms) */
    i32 *vptr;            /* corners by vertex: vc[vptr[v]..vptr[v + 1]], in triangle order */
    Corner *vc;
    i32 *vtri;            /* the triangle of each vc entry */
    i32 *eptr;            /* edges by smaller end (distinct-corner triangles, with repeats) */
    Edge *edges;
    i32 *gptr, *grp;      /* per group, the opposite vertices of all its triangles */
    i32 *level, *log, *order, *rank, *level_starts;
    Py_ssize_t levels;
    i32 *nbr_ptr, *nbr_other;  /* by rank; nbr_other: the earlier neighbours' ranks, sorted */
    Py_ssize_t nbr_count;
    i64 *par_ptr;
    Triple *par;               /* malloc'd apart: its size is known only at the end */
    Py_ssize_t par_count, par_cap;
    i32 *s0, *s1, *s2;         /* scratch, max(V, 3T) + 2 entries each */
    unsigned char *flags;
    void *block;
} Build;

/* Offsets from counts stored two slots ahead: on entry ptr[i + 2] is the count of i; after it
 * ptr[i + 1] is the start of i, and filling item by item with ptr[i + 1]++ leaves ptr[i + 1] at
 * its end, i.e. the usual offsets ptr[0..n]. */
static void shifted_prefix(i32 *ptr, Py_ssize_t n)
{
    ptr[0] = ptr[1] = 0;
    for (Py_ssize_t i = 2; i < n + 2; i++) ptr[i] += ptr[i - 1];
}

/* Every work array from one block (one allocation, which malloc hands back warm to the next
 * call). Scratch arrays are per vertex or per edge (at most 3T edges). */
static int carve(Build *b)
{
    const size_t V = (size_t)b->V, T = (size_t)b->T, S = (V > 3 * T ? V : 3 * T) + 2;
    const size_t ints = 8 * T + 2 * (V + 2) + 9 * T + 3 * T + 6 * T + 3 * T + 5 * V + 2 + (V + 1) + 6 * T + 3 * S;
    char *p = malloc((V + 1) * sizeof(i64) + ints * sizeof(i32) + T + V + 64);
    if (!p) return -1;
    b->block = p;
    b->par_ptr = (i64 *)p;
    i32 *q = (i32 *)(p + (((V + 1) * sizeof(i64) + 31) & ~(size_t)31));  /* records on 32 bytes */
#define TAKE(field, count) (b->field = (void *)q, q += (count))
    TAKE(tri, 8 * T);
    TAKE(vptr, V + 2);
    TAKE(eptr, V + 2);
    TAKE(vc, 3 * 3 * T);
    TAKE(vtri, 3 * T);
    TAKE(edges, 2 * 3 * T);
    TAKE(grp, 3 * T);
    TAKE(level, V);
    TAKE(log, V + 1);
    TAKE(order, V);
    TAKE(rank, V);
    TAKE(level_starts, V + 1);
    TAKE(nbr_ptr, V + 1);
    TAKE(nbr_other, 6 * T);
    TAKE(s0, S);
    TAKE(s1, S);
    TAKE(s2, S);
#undef TAKE
    b->hits = (unsigned char *)q;
    b->flags = b->hits + T;
    return 0;
}

/* 1. Corners by vertex and edges by smaller end (counting sorts); -2 if a face index is outside
 * 0..V-1. */
static int corners_by_vertex(Build *b, const i64 *faces)
{
    const Py_ssize_t T = b->T, V = b->V;
    /* every array through a local: with -fno-strict-aliasing a store may alias *b */
    i32 *tri = b->tri, *vptr = b->vptr, *eptr = b->eptr, *vtri = b->vtri;
    unsigned char *hits = b->hits;
    Edge *edges = b->edges;
    memset(vptr, 0, (size_t)(V + 2) * sizeof(i32));
    memset(eptr, 0, (size_t)(V + 2) * sizeof(i32));
    for (Py_ssize_t t = 0; t < T; t++) {
        const i64 x = faces[3 * t], y = faces[3 * t + 1], z = faces[3 * t + 2];
        if (((uint64_t)x >= (uint64_t)V) | ((uint64_t)y >= (uint64_t)V) | ((uint64_t)z >= (uint64_t)V)) return -2;
        const int good = x != y && y != z && z != x;
        tri[8 * t] = (i32)x;
        tri[8 * t + 1] = (i32)y;
        tri[8 * t + 2] = (i32)z;
        tri[8 * t + 4] = tri[8 * t + 5] = tri[8 * t + 6] = OPP_NONE;  /* good ones get their edge */
        hits[t] = good ? 0 : 4;
        vptr[x + 2]++;
        vptr[y + 2]++;
        vptr[z + 2]++;
        /* the edges opposite corners 0, 1, 2 under their smaller ends (none when not good) */
        eptr[(y < z ? y : z) + 2] += good;
        eptr[(z < x ? z : x) + 2] += good;
        eptr[(x < y ? x : y) + 2] += good;
    }
    shifted_prefix(vptr, V);
    shifted_prefix(eptr, V);
    Corner *vc = b->vc;
    for (i32 t = 0; t < (i32)T; t++) {
        const i32 x = tri[8 * t], y = tri[8 * t + 1], z = tri[8 * t + 2];
        i32 e;
        e = vptr[x + 1]++; vc[e] = (Corner){y, z, CORNER(t, 0)}; vtri[e] = t;
        e = vptr[y + 1]++; vc[e] = (Corner){z, x, CORNER(t, 1)}; vtri[e] = t;
        e = vptr[z + 1]++; vc[e] = (Corner){x, y, CORNER(t, 2)}; vtri[e] = t;
        if (hits[t]) continue;
        const i32 ends[3][2] = {{y, z}, {z, x}, {x, y}};
        for (int k = 0; k < 3; k++) {
            const i32 lo = ends[k][0] < ends[k][1] ? ends[k][0] : ends[k][1];
            edges[eptr[lo + 1]++] = (Edge){ends[k][0] ^ ends[k][1] ^ lo, CORNER(t, k)};
        }
    }
    return 0;
}

/* Union-find links: the root of a set is its smallest vertex (the larger root is linked
 * under the smaller), which is the seed §Traversal asks for. */
static i32 root(i32 *parent, i32 v)
{
    while (parent[v] != v) {
        parent[v] = parent[parent[v]];  /* path halving */
        v = parent[v];
    }
    return v;
}

static void unite(i32 *parent, i32 u, i32 w)
{
    u = root(parent, u);
    w = root(parent, w);
    if (u < w) parent[w] = u;
    else parent[u] = w;
}

/* 2. Edges of the triangles with three distinct corners and, across each, the opposite
 * vertices; components. Visiting u = 0, 1, ... through the edges listed under it, an edge
 * {u, w} is new exactly when the stamp table has not seen w since u began: each edge gets its
 * group without sorting or searching (and without branches). A group keeps its corner count
 * and the XOR of its corners, which for the usual two corners gives either one from the other. */
static void opposites(Build *b)
{
    const i32 V = (i32)b->V, T = (i32)b->T;
    const i32 *eptr = b->eptr;
    const Edge *edges = b->edges;
    const unsigned char *hits = b->hits;
    i32 *tri = b->tri, *stamp = b->s0, *gid = b->s1, *count = b->s2, *parent = b->level;  /* level: parents first */
    i32 *xor = b->grp, *lo_of = b->nbr_other, *hi_of = b->nbr_other + 3 * T;  /* free until later */
    for (i32 v = 0; v < V; v++) {
        stamp[v] = -1;
        gid[v] = 0;  /* read (and discarded) before a vertex is first stamped */
        parent[v] = v;
    }
    i32 G = 0;
    for (i32 u = 0; u < V; u++)
        for (i32 e = eptr[u]; e < eptr[u + 1]; e++) {
            const i32 w = edges[e].hi, x = edges[e].corner, fresh = stamp[w] != u;
            const i32 g = fresh ? G : gid[w];
            stamp[w] = u;
            gid[w] = g;
            const i32 n = fresh ? 0 : count[g], acc = fresh ? 0 : xor[g];
            count[g] = n + 1;
            xor[g] = acc ^ x;
            lo_of[G] = u;  /* kept when the edge is new */
            hi_of[G] = w;
            G += fresh;
            tri[OPPOSITE(x)] = g;  /* the group, for now */
        }
    for (i32 g = 0; g < G; g++) unite(parent, lo_of[g], hi_of[g]);
    for (i32 t = 0; t < T; t++) {
        const i32 *r = tri + 8 * t;
        if (hits[t])  /* a repeated corner: its edges only connect (its opposites are OPP_NONE) */
            for (int k = 0; k < 3; k++)
                if (r[k] != r[NEXT[k]]) unite(parent, r[k], r[NEXT[k]]);
    }
    /* Each corner's opposite vertex, into its triangle's record and its corner entry (the lists
     * read it with the corner), in one pass over the corner entries (each corner is one). */
    Corner *vc = b->vc;
    int non_manifold = 0;
    for (Py_ssize_t e = 0; e < 3 * (Py_ssize_t)T; e++) {
        const i32 i = vc[e].o, g = tri[OPPOSITE(i)];
        i32 o = OPP_NONE;
        if (g >= 0) {
            const i32 n = count[g];
            non_manifold |= n > 2;
            o = n == 2 ? tri[VERTEX(xor[g] ^ i)] : n == 1 ? OPP_NONE : OPP_GROUP - g;
        }
        vc[e].o = tri[OPPOSITE(i)] = o;
    }
    if (!non_manifold) return;
    /* Edges of three or more triangles: their opposite vertices by edge (CSR in gptr = s2). */
    i32 *gptr = b->s2;
    memset(gptr, 0, (size_t)(G + 2) * sizeof(i32));
    for (i32 t = 0; t < T; t++)
        for (int k = 0; k < 3; k++)
            if (tri[8 * t + 4 + k] <= OPP_GROUP) gptr[OPP_GROUP - tri[8 * t + 4 + k] + 2]++;
    shifted_prefix(gptr, G);
    for (i32 t = 0; t < T; t++)
        for (int k = 0; k < 3; k++)
            if (tri[8 * t + 4 + k] <= OPP_GROUP) xor[gptr[OPP_GROUP - tri[8 * t + 4 + k] + 1]++] = tri[8 * t + k];
    b->gptr = gptr;
}

/* The vertices opposite an edge in all the triangles of a non-manifold edge (group o). */
#define FOR_GROUP(b, o, w, body)                                                                  \
    do {                                                                                        \
        const i32 g_ = OPP_GROUP - (o);                                                         \
        for (i32 j_ = (b)->gptr[g_]; j_ < (b)->gptr[g_ + 1]; j_++) {                            \
            const i32 w = (b)->grp[j_];                                                          \
            body;                                                                               \
        }                                                                                       \
    } while (0)

/* Adds w to the level being built (at log[top + n]) unless visited or taken: branch-free, the
 * slot is always written and kept when taken (at most V - top are, so log[V] is the last). */
#define OFFER(w, ok)                                                                              \
    do {                                                                                        \
        const i32 take_ = (ok) & !flags[w];                                                     \
        flags[w] |= (unsigned char)(take_ * CANDIDATE);                                         \
        log[top + n] = (w);                                                                     \
        n += take_;                                                                             \
    } while (0)

/* 3. Levels, written one after another into log[]. A parallelogram (v, a, b, c) completes when
 * the triangle (c, a, b) has its three corners visited; so each vertex a level adds counts
 * itself into its triangles, and a triangle reaching 3 makes the vertices v != c opposite each
 * of its edges the next level's candidates. The fallback (unvisited neighbours of visited
 * vertices) is computed only when a level has no candidate, from the vertices visited since the
 * previous fallback, which took every unvisited neighbour of the vertices before. So the loop
 * is O(V + T) whatever the level count. Returns -1 if a level comes out empty (impossible:
 * every component has a seed). */
static int levels(Build *b)
{
    const i32 V = (i32)b->V;
    const i32 *tri = b->tri, *vptr = b->vptr, *vtri = b->vtri;
    const Corner *vc = b->vc;
    i32 *level = b->level, *log = b->log;
    unsigned char *flags = b->flags, *hits = b->hits;
    i32 top = 0;
    for (i32 v = 0; v < V; v++) {
        const int seed = level[v] == v;  /* level holds the union-find parents */
        flags[v] = seed ? VISITED : 0;
        if (seed) log[top++] = v;
    }
    for (i32 v = 0; v < V; v++) level[v] = flags[v] ? 0 : -1;
    i32 cur = 0, fallback_from = 0, L = 0;
    while (top < V) {
        i32 n = 0;
        for (i32 i = cur; i < top; i++) {
            const i32 u = log[i];
            for (i32 e = vptr[u]; e < vptr[u + 1]; e++) {
                const i32 t = vtri[e];
                if (++hits[t] != 3) continue;
                const i32 *r = tri + 8 * t;
                for (int k = 0; k < 3; k++) {
                    const i32 o = r[4 + k], c = r[k];
                    if (o >= 0) OFFER(o, o != c);
                    else if (o <= OPP_GROUP) FOR_GROUP(b, o, w, OFFER(w, w != c));
                }
            }
        }
        if (n == 0) {
            for (i32 i = fallback_from; i < top; i++) {
                const i32 u = log[i];
                for (i32 e = vptr[u]; e < vptr[u + 1]; e++) {
                    OFFER(vc[e].a, 1);
                    OFFER(vc[e].b, 1);
                }
            }
            fallback_from = top;
        }
        if (n == 0) return -1;
        L++;
        for (i32 i = top; i < top + n; i++) {
            level[log[i]] = L;
            flags[log[i]] = VISITED;
        }
        cur = top;
        top += n;
    }
    b->levels = L + 1;
    return 0;
}

/* 4. Order by (level, vertex index): a counting sort by level, stable in index order. */
static void order_by_level(Build *b)
{
    const i32 V = (i32)b->V;
    i32 *starts = b->s1, *level = b->level;  /* the shifted offsets need levels + 2 entries */
    memset(starts, 0, (size_t)(b->levels + 2) * sizeof(i32));
    for (i32 v = 0; v < V; v++) starts[level[v] + 2]++;
    shifted_prefix(starts, b->levels);
    memcpy(b->level_starts, starts + 1, (size_t)(b->levels + 1) * sizeof(i32));  /* the starts, then V */
    for (i32 v = 0; v < V; v++) {
        const i32 r = starts[level[v] + 1]++;
        b->rank[v] = r;
        b->order[r] = v;
    }
}


/* Short lists (a vertex's entries) by insertion sort, long ones (a fan's hub) by qsort. */
static int cmp_i32(const void *x, const void *y)
{
    const i32 a = *(const i32 *)x, b = *(const i32 *)y;
    return (a > b) - (a < b);
}

static inline int triple_less(const Triple *x, const Triple *y)
{
    if (x->a != y->a) return x->a < y->a;
    if (x->b != y->b) return x->b < y->b;
    return x->c < y->c;
}

static int cmp_triple(const void *x, const void *y) { return triple_less(y, x) - triple_less(x, y); }

static inline int rank_less(const i32 *x, const i32 *y) { return *x < *y; }

/* sort_<name>(v, n): insertion sort up to `cutoff` entries (the usual handful), qsort beyond. */
#define DEFINE_SORT(name, T, less, cmp, cutoff)                                                    \
    static void sort_##name(T *v, Py_ssize_t n)                                                 \
    {                                                                                           \
        if (n > (cutoff)) {                                                                     \
            qsort(v, (size_t)n, sizeof(T), cmp);                                                \
            return;                                                                             \
        }                                                                                       \
        for (Py_ssize_t i = 1; i < n; i++) {                                                    \
            const T x = v[i];                                                                   \
            Py_ssize_t j = i - 1;                                                               \
            for (; j >= 0 && less(&x, &v[j]); j--) v[j + 1] = v[j];                             \
            v[j + 1] = x;                                                                       \
        }                                                                                       \
    }

DEFINE_SORT(ranks, i32, rank_less, cmp_i32, 32)
DEFINE_SORT(triples, Triple, triple_less, cmp_triple, 16)

/* Room for `more` parallelograms; -1 when out of memory. */
static int reserve(Build *b, Py_ssize_t more)
{
    if (b->par_count + more <= b->par_cap) return 0;
    const Py_ssize_t cap = 2 * b->par_cap + more;
    Triple *grown = realloc(b->par, (size_t)cap * sizeof(Triple));
    if (!grown) return -1;
    b->par = grown;
    b->par_cap = cap;
    return 0;
}

/* 5. Predictor lists, vertex by vertex in rank order: the neighbours of earlier levels (a
 * neighbour met at two corners is stamped) by (rank, other rank), and the complete
 * parallelograms of earlier levels by (rank, a, b, c): for each corner (v, a, b) of v whose a
 * and b are earlier, every vertex c != v of an earlier level opposite the edge {a, b}.
 * Returns -1 when out of memory. */
static int predictor_lists(Build *b)
{
    const i32 V = (i32)b->V;
    const i32 *vptr = b->vptr, *level = b->level, *rank = b->rank, *order = b->order;
    const Corner *vc = b->vc;
    i32 *other = b->nbr_other, *stamp = b->s0, *nbr_ptr = b->nbr_ptr, nc = 0;
    i64 *par_ptr = b->par_ptr;
    Py_ssize_t pc = 0;  /* b->par_count, kept in a register: stores through pointers may alias b */
    for (i32 v = 0; v < V; v++) stamp[v] = -1;
    for (i32 r = 0; r < V; r++) {
        const i32 v = order[r], lv = level[v], nstart = nc;
        const Py_ssize_t pstart = pc;
        nbr_ptr[r] = nstart;
        par_ptr[r] = pstart;
        b->par_count = pc;
        if (reserve(b, vptr[v + 1] - vptr[v])) return -1;  /* one per corner on manifold edges */
        Triple *par = b->par;
        for (i32 e = vptr[v]; e < vptr[v + 1]; e++) {
            const Corner c = vc[e];
            const i32 la = level[c.a], lb = level[c.b], ra = rank[c.a], rb = rank[c.b];
            /* branch-free: each slot is written always and kept when taken (nc < 2e + 2) */
            const i32 sa = stamp[c.a], take_a = (la < lv) & (sa != r);
            stamp[c.a] = take_a ? r : sa;
            other[nc] = ra;
            nc += take_a;
            const i32 sb = stamp[c.b], take_b = (lb < lv) & (sb != r);
            stamp[c.b] = take_b ? r : sb;
            other[nc] = rb;
            nc += take_b;
            const i32 ab = (la < lv) & (lb < lv), o = c.o;  /* o < 0 for a repeated corner */
            if (o >= 0) {
                const Triple q = {ra, rb, rank[o]};
                par[pc] = q;
                pc += ab & (o != v) & (level[o] < lv);
            } else if (o <= OPP_GROUP && ab) {
                const i32 g = OPP_GROUP - o;
                b->par_count = pc;
                if (reserve(b, b->gptr[g + 1] - b->gptr[g] + vptr[v + 1] - e)) return -1;
                par = b->par;
                FOR_GROUP(b, o, w, {
                    par[pc].a = ra;
                    par[pc].b = rb;
                    par[pc].c = rank[w];
                    pc += (w != v) & (level[w] < lv);
                });
            }
        }
        sort_ranks(other + nstart, nc - nstart);
        sort_triples(par + pstart, pc - pstart);
    }
    nbr_ptr[V] = nc;
    b->nbr_count = nc;
    par_ptr[V] = pc;
    b->par_count = pc;
    return 0;
}

/* Faces (T, 3) int64: 0, -1 (out of memory) or -2 (an index outside 0..V-1). */
static int build(Build *b, const i64 *faces)
{
    if (carve(b)) return -1;
    b->par_cap = 3 * b->T + 64;  /* about one per corner on a closed mesh; grown when needed */
    b->par = malloc((size_t)b->par_cap * sizeof(Triple));
    if (!b->par) return -1;
    if (corners_by_vertex(b, faces)) return -2;
    opposites(b);
    if (levels(b)) return -1;
    order_by_level(b);
    return predictor_lists(b);
}

/* Output arrays: int64 bytes objects filled (widened) with the GIL released. */
enum { ORDER, LEVEL_STARTS, NBR_PTR, NBR_RANK, NBR_OTHER, PAR_PTR, PAR_RANK, PAR_A, PAR_B, PAR_C, OUTPUTS };

static void widen(i64 *dst, const i32 *src, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++) dst[i] = src[i];
}

static void fill_outputs(const Build *b, i64 *const dst[OUTPUTS])
{
    const i32 V = (i32)b->V;
    widen(dst[ORDER], b->order, V);
    widen(dst[LEVEL_STARTS], b->level_starts, b->levels + 1);
    widen(dst[NBR_PTR], b->nbr_ptr, V + 1);
    widen(dst[NBR_OTHER], b->nbr_other, b->nbr_count);
    memcpy(dst[PAR_PTR], b->par_ptr, (size_t)(V + 1) * sizeof(i64));
    for (i32 r = 0; r < V; r++) {
        for (i32 e = b->nbr_ptr[r]; e < b->nbr_ptr[r + 1]; e++) dst[NBR_RANK][e] = r;
        for (i64 e = b->par_ptr[r]; e < b->par_ptr[r + 1]; e++) dst[PAR_RANK][e] = r;
    }
    for (Py_ssize_t e = 0; e < b->par_count; e++) {
        dst[PAR_A][e] = b->par[e].a;
        dst[PAR_B][e] = b->par[e].b;
        dst[PAR_C][e] = b->par[e].c;
    }
}

/* traversal(faces (T, 3) int64, V) -> (order, level_starts, nbr_ptr, nbr_rank, nbr_other, par_ptr,
 * par_rank, par_a, par_b, par_c) as bytes of int64 (the ptr arrays: CSR offsets by rank). */
static PyObject *py_traversal(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer faces;
    Py_ssize_t V;
    if (!PyArg_ParseTuple(args, "y*n", &faces, &V)) return NULL;
    if (V < 1 || V > INT32_MAX - 2 || faces.len % 24 || faces.len / 24 > INT32_MAX / 6) {
        PyBuffer_Release(&faces);
        PyErr_SetString(PyExc_ValueError, "traversal: expected (T, 3) int64 faces, 1 <= V < 2^31 - 2 and 6T < 2^31");
        return NULL;
    }
    Build b;
    memset(&b, 0, sizeof(b));
    b.V = V;
    b.T = faces.len / 24;
    int status;
    Py_BEGIN_ALLOW_THREADS
    status = build(&b, faces.buf);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&faces);
    PyObject *result = NULL;
    if (status == -2) {
        PyErr_SetString(PyExc_ValueError, "traversal: face index outside 0..V-1");
    } else if (status < 0) {
        PyErr_NoMemory();
    } else {
        const Py_ssize_t sizes[OUTPUTS] = {V, b.levels + 1, V + 1, b.nbr_count, b.nbr_count, V + 1,
                                           b.par_count, b.par_count, b.par_count, b.par_count};
        PyObject *parts[OUTPUTS] = {NULL};
        i64 *dst[OUTPUTS];
        int ok = 1;
        for (int i = 0; i < OUTPUTS && ok; i++) {
            parts[i] = PyBytes_FromStringAndSize(NULL, sizes[i] * (Py_ssize_t)sizeof(i64));
            ok = parts[i] != NULL;
            if (ok) dst[i] = (i64 *)PyBytes_AS_STRING(parts[i]);
        }
        if (ok) {
            Py_BEGIN_ALLOW_THREADS
            fill_outputs(&b, dst);
            Py_END_ALLOW_THREADS
            result = PyTuple_New(OUTPUTS);
        }
        for (int i = 0; i < OUTPUTS; i++) {
            if (result) PyTuple_SET_ITEM(result, i, parts[i]);
            else Py_XDECREF(parts[i]);
        }
    }
    free(b.block);
    free(b.par);
    return result;
}

static PyMethodDef methods[] = {
    {"traversal", py_traversal, METH_VARARGS, "traversal(faces, V) -> int64 bytes of the decoding order and lists"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_traversal", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__traversal(void) { return PyModule_Create(&module); }

/* Skinning kernels of animkit.anim.skinning: LBS, DQS and CoR fused into one pass per vertex.
 *
 * The NumPy path makes ~20-45 passes over (F, V) arrays per call (blend, rotate, reorder); here
 * each vertex reads its few non-zero influences once per frame and writes its point (and
 * normal) once. Influences arrive as a CSR matrix built by the skin plan: per vertex the
 * compact joints with a non-zero weight (zero-weight slots never reach the kernel) and the
 * pivot, the joint of largest |weight| whose hemisphere the blended quaternions follow.
 * Joint data is laid out frame-minor so that one vertex's work over a block of frames is
 * contiguous loops the compiler vectorizes (its joints and weights are the same in every
 * frame). Every kernel computes in the points' type T, like the NumPy path: float32 points,
 * weights and joint data give 4 SIMD lanes, twice float64's (LBS kernel measured at ~13 ns per
 * vertex-frame against ~23 ns in double on CesiumMan and the 35k chain); float64 stays float64.
 *
 * The Python wrapper prepares contiguous buffers; every length and every index is checked
 * here again before any read (a wrong buffer raises ValueError, never reads out of bounds).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "parallel.h"

typedef struct {
    Py_ssize_t vertices, joints, frames;
    const int64_t *start;   /* (V + 1,) CSR: vertex v's influences are [start[v], start[v + 1]) */
    const int32_t *joint;   /* (nnz,) compact joint index, in [0, joints) */
    const void *weight;     /* (nnz,) non-zero weights, used as given, in the points' type */
    const int32_t *pivot;   /* (V,) compact joint of the largest |weight| */
} Influences;

/* ----- buffers ------------------------------------------------------------------------- */

#define MAX_BUFFERS 16

typedef struct {
    Py_buffer view[MAX_BUFFERS];
    int count;
} Buffers;

static void release(Buffers *b)
{
    for (int i = 0; i < b->count; i++) PyBuffer_Release(&b->view[i]);
    b->count = 0;
}

/* The contiguous buffer of ``obj`` (NULL data and length 0 for None when ``optional``),
 * required to hold exactly ``bytes`` bytes. Returns the data pointer, or NULL with an
 * exception set (``*ok`` says which NULL it is). */
static void *take(Buffers *b, PyObject *obj, int writable, Py_ssize_t bytes, const char *name, int optional, int *ok)
{
    *ok = 0;
    if (obj == Py_None && optional) {
        *ok = 1;
        return NULL;
    }
    if (b->count == MAX_BUFFERS) {
        PyErr_SetString(PyExc_RuntimeError, "_skin: too many buffers");
        return NULL;
    }
    Py_buffer *view = &b->view[b->count];
    if (PyObject_GetBuffer(obj, view, (writable ? PyBUF_WRITABLE : 0) | PyBUF_C_CONTIGUOUS) < 0) return NULL;
    b->count++;
    if (view->len != bytes) {
        PyErr_Format(PyExc_ValueError, "_skin: %s holds %zd bytes, expected %zd", name, view->len, bytes);
        return NULL;
    }
    *ok = 1;
    return view->buf;
}

/* Reads the CSR influences and checks their structure and every joint index. */
static int take_influences(Buffers *b, Influences *in, PyObject *start, PyObject *joint, PyObject *weight,
                           PyObject *pivot, Py_ssize_t vertices, Py_ssize_t joints, Py_ssize_t frames,
                           Py_ssize_t item)
{
    int ok;
    if (vertices < 0 || joints < 0 || frames < 0) {
        PyErr_SetString(PyExc_ValueError, "_skin: negative size");
        return 0;
    }
    /* The largest buffer the sizes imply, (F, V, 3) doubles or (J, 12, F) doubles, must not overflow. */
    const Py_ssize_t limit = PY_SSIZE_T_MAX / 128;
    if (vertices >= limit || joints >= limit || (frames && (vertices > limit / frames || joints > limit / frames))) {
        PyErr_SetString(PyExc_ValueError, "_skin: sizes too large");
        return 0;
    }
    in->vertices = vertices;
    in->joints = joints;
    in->frames = frames;
    in->start = take(b, start, 0, (vertices + 1) * (Py_ssize_t)sizeof(int64_t), "start", 0, &ok);
    if (!ok) return 0;
    const int64_t nnz = in->start[vertices];
    if (in->start[0] != 0 || nnz < 0 || nnz > PY_SSIZE_T_MAX / 8) {
        PyErr_SetString(PyExc_ValueError, "_skin: start must run from 0 to the influence count");
        return 0;
    }
    for (Py_ssize_t v = 0; v < vertices; v++) {
        if (in->start[v + 1] < in->start[v]) {
            PyErr_SetString(PyExc_ValueError, "_skin: start must not decrease");
            return 0;
        }
    }
    in->joint = take(b, joint, 0, (Py_ssize_t)nnz * (Py_ssize_t)sizeof(int32_t), "joint", 0, &ok);
    if (!ok) return 0;
    in->weight = take(b, weight, 0, (Py_ssize_t)nnz * item, "weight", 0, &ok);
    if (!ok) return 0;
    for (int64_t e = 0; e < nnz; e++) {
        if (in->joint[e] < 0 || in->joint[e] >= joints) {
            PyErr_SetString(PyExc_ValueError, "_skin: joint index out of range");
            return 0;
        }
    }
    in->pivot = take(b, pivot, 0, vertices * (Py_ssize_t)sizeof(int32_t), "pivot", 1, &ok);
    if (!ok) return 0;
    if (in->pivot != NULL) {
        for (Py_ssize_t v = 0; v < vertices; v++) {  /* read only for vertices with influences */
            if (in->start[v + 1] > in->start[v] && (in->pivot[v] < 0 || in->pivot[v] >= joints)) {
                PyErr_SetString(PyExc_ValueError, "_skin: pivot joint out of range");
                return 0;
            }
        }
    }
    return 1;
}

/* Per-vertex arrays (F or 1 frames, V, 3) of points or normals, and their frame stride. */
static void *take_vertices(Buffers *b, PyObject *obj, int writable, const Influences *in, int per_frame,
                           Py_ssize_t item, const char *name, int optional, int *ok, Py_ssize_t *stride)
{
    const Py_ssize_t frames = per_frame ? in->frames : 1;
    *stride = per_frame ? in->vertices * 3 : 0;
    return take(b, obj, writable, frames * in->vertices * 3 * item, name, optional, ok);
}

/* ----- per-vertex math over a block of frames, in T (the points' type) ----------------------
 *
 * Joint data is frame-minor: entry c of joint j at frame f is data[(j * C + c) * F + f] (C = 12
 * for 3x4 row-major [A t], 9 for 3x3, 8 for dual quaternions, 4 for quaternions). A vertex's
 * joints and weights are the same in every frame, so the work of one vertex over FB frames is
 * loops over contiguous frames that the compiler vectorizes; per-vertex values live in
 * (components, FB) local arrays. */

#define FB 16

/* The per-vertex helpers are inlined into every kernel that calls them, whatever the compiler's
 * estimate of their size: each kernel's AVX2 copy then runs them as AVX2 code too. Out of line
 * they stayed baseline SSE code called from AVX2 code (a call per vertex-block, the vector
 * registers spilled, SSE/AVX transitions): DQS's apply and normalization ran that way, and a
 * same-row test with float compares made the CoR kernel 3x slower on the 35k chain. */
#define HELPER inline __attribute__((always_inline))

#define MATH(T)                                                                                                         \
                                                                                                                        \
/* acc[c] += w (A x + t)[c] over the frames of the block, ``r`` = joint's 3x4 entries at f0. */                         \
static HELPER void add_affine_##T(T *restrict acc, const T *restrict r, Py_ssize_t F, T w,                              \
                              const T *restrict x, int fb)                                                              \
{                                                                                                                       \
    for (int c = 0; c < 3; c++) {                                                                                       \
        const T *r0 = r + 4 * c * F, *r1 = r0 + F, *r2 = r1 + F, *r3 = r2 + F;                                          \
        T *a = acc + c * FB;                                                                                            \
        for (int i = 0; i < fb; i++) a[i] += w * (r0[i] * x[i] + r1[i] * x[FB + i] + r2[i] * x[2 * FB + i] + r3[i]);    \
    }                                                                                                                   \
}                                                                                                                       \
                                                                                                                        \
/* add_affine for a point x that is the same in every frame (bind-pose points, CoR centers):                            \
 * the weighted point is formed once and the loop reads only the joint's entries. */                                    \
static HELPER void add_affine_at_##T(T *restrict acc, const T *restrict r, Py_ssize_t F, T w,                           \
                                 const T x[3], int fb)                                                                  \
{                                                                                                                       \
    const T x0 = w * x[0], x1 = w * x[1], x2 = w * x[2];                                                                \
    for (int c = 0; c < 3; c++) {                                                                                       \
        const T *r0 = r + 4 * c * F, *r1 = r0 + F, *r2 = r1 + F, *r3 = r2 + F;                                          \
        T *a = acc + c * FB;                                                                                            \
        for (int i = 0; i < fb; i++) a[i] += r0[i] * x0 + r1[i] * x1 + r2[i] * x2 + r3[i] * w;                          \
    }                                                                                                                   \
}                                                                                                                       \
                                                                                                                        \
/* add_linear for an x that is the same in every frame. */                                                              \
static HELPER void add_linear_at_##T(T *restrict acc, const T *restrict r, Py_ssize_t F, int row, T w,                  \
                                 const T x[3], int fb)                                                                  \
{                                                                                                                       \
    const T x0 = w * x[0], x1 = w * x[1], x2 = w * x[2];                                                                \
    for (int c = 0; c < 3; c++) {                                                                                       \
        const T *r0 = r + row * c * F, *r1 = r0 + F, *r2 = r1 + F;                                                      \
        T *a = acc + c * FB;                                                                                            \
        for (int i = 0; i < fb; i++) a[i] += r0[i] * x0 + r1[i] * x1 + r2[i] * x2;                                      \
    }                                                                                                                   \
}                                                                                                                       \
                                                                                                                        \
/* acc[c] += w (A x)[c] for the 3x3 A whose row c starts at entry ``row * c`` (row = 3 for a                            \
 * 3x3, 4 for the linear part of a 3x4). */                                                                             \
static HELPER void add_linear_##T(T *restrict acc, const T *restrict r, Py_ssize_t F, int row, T w,                     \
                              const T *restrict x, int fb)                                                              \
{                                                                                                                       \
    for (int c = 0; c < 3; c++) {                                                                                       \
        const T *r0 = r + row * c * F, *r1 = r0 + F, *r2 = r1 + F;                                                      \
        T *a = acc + c * FB;                                                                                            \
        for (int i = 0; i < fb; i++) a[i] += w * (r0[i] * x[i] + r1[i] * x[FB + i] + r2[i] * x[2 * FB + i]);            \
    }                                                                                                                   \
}                                                                                                                       \
                                                                                                                        \
/* acc[c] += w s Q[c] for ``width`` components, s = -1 in the frames where the joint's                                  \
 * quaternion (its first 4 components) lies in the other hemisphere than the pivot's ``p``                              \
 * (q and -q are one rotation; Kavan et al.'s antipodality rule). */                                                    \
static HELPER void add_aligned_##T(T *restrict acc, int width, const T *restrict r, const T *restrict p,                \
                               Py_ssize_t F, T w, int fb)                                                               \
{                                                                                                                       \
    T sw[FB];                                                                                                           \
    if (r == p) { /* the pivot itself: always in its own hemisphere */                                                  \
        for (int i = 0; i < fb; i++) sw[i] = w;                                                                         \
    } else {                                                                                                            \
        for (int i = 0; i < fb; i++) {                                                                                  \
            const T side = r[i] * p[i] + r[F + i] * p[F + i] + r[2 * F + i] * p[2 * F + i] + r[3 * F + i] * p[3 * F + i];\
            sw[i] = side < 0 ? -w : w;                                                                                  \
        }                                                                                                               \
    }                                                                                                                   \
    for (int c = 0; c < width; c++)                                                                                     \
        for (int i = 0; i < fb; i++) acc[c * FB + i] += sw[i] * r[c * F + i];                                           \
}                                                                                                                       \
                                                                                                                        \
/* out = the rigid motion of (not necessarily unit) dual quaternions (q, d) applied to p:                               \
 * R(q) p + t, t the vector part of 2 d q* / |q|^2. With e = q_v × p + d_v:                                             \
 * p' = p + s (w e + q_v × e - d_w q_v), s = 2/|q|^2 (a zero q, a blend whose weights                                   \
 * cancel, leaves p where it is). ``d`` holds 4 rows FB apart. */                                                       \
static HELPER void dual_quaternion_apply_##T(const T *restrict q, const T *restrict d, const T *restrict p,             \
                                             T *restrict out, int fb)                                                   \
{                                                                                                                       \
    for (int i = 0; i < fb; i++) {                                                                                      \
        const T x = q[i], y = q[FB + i], z = q[2 * FB + i], w = q[3 * FB + i];                                          \
        const T p0 = p[i], p1 = p[FB + i], p2 = p[2 * FB + i];                                                          \
        const T n2 = x * x + y * y + z * z + w * w;                                                                     \
        /* |q|^2 below the smallest normal (a zero q, weights that cancel): s = 2/(|q|^2 + 1) times   \
         * terms of q that vanish (p stays put) instead of an overflow; no branch (vectorizes) */     \
        const T s = 2 / (n2 + (n2 < (sizeof(T) == sizeof(float) ? FLT_MIN : DBL_MIN)));                   \
        const T e0 = y * p2 - z * p1 + d[i];                                                                            \
        const T e1 = z * p0 - x * p2 + d[FB + i];                                                                       \
        const T e2 = x * p1 - y * p0 + d[2 * FB + i];                                                                   \
        const T f0 = y * e2 - z * e1, f1 = z * e0 - x * e2, f2 = x * e1 - y * e0;                                       \
        const T dw = d[3 * FB + i];                                                                                     \
        out[i] = p0 + s * (w * e0 + f0 - dw * x);                                                                       \
        out[FB + i] = p1 + s * (w * e1 + f1 - dw * y);                                                                  \
        out[2 * FB + i] = p2 + s * (w * e2 + f2 - dw * z);                                                              \
    }                                                                                                                   \
}                                                                                                                       \
                                                                                                                        \
static const T no_translation_##T[4 * FB];                                                                              \
                                                                                                                        \
/* out = v rotated by the (not necessarily unit) quaternions q: the motion with d = 0,                                  \
 * v + s (w c + q_v × c), c = q_v × v (animkit.math.quat.rotate). */                                                    \
static HELPER void rotate_##T(const T *restrict q, const T *restrict v, T *restrict out, int fb)                        \
{                                                                                                                       \
    dual_quaternion_apply_##T(q, no_translation_##T, v, out, fb);                                                       \
}                                                                                                                       \
                                                                                                                        \
/* acc[c] += w r[c] for ``width`` components over the frames of the block. */                                       \
static HELPER void add_scaled_##T(T *restrict acc, int width, const T *restrict r, Py_ssize_t F, T w, int fb)          \
{                                                                                                                       \
    for (int c = 0; c < width; c++)                                                                                     \
        for (int i = 0; i < fb; i++) acc[c * FB + i] += w * r[c * F + i];                                               \
}                                                                                                                       \
                                                                                                                        \
/* n through the inverse transpose of the 3x3 matrices a (9, FB) (cofactors / det). Returns 0                           \
 * if one is singular by animkit.math.xform's test (|det| <= 1e-14 max|a|^3, det finite): the                           \
 * caller then reports the error through the NumPy path. */                                                             \
static HELPER int inverse_transpose_apply_##T(const T *restrict a, const T *restrict n, T *restrict out,                \
                                          int fb)                                                                       \
{                                                                                                                       \
    int regular = 1;                                                                                                    \
    for (int i = 0; i < fb; i++) {                                                                                      \
        double m[9], scale = 0; /* in double, whatever T: the singularity test is xform's */                            \
        for (int k = 0; k < 9; k++) {                                                                                   \
            m[k] = a[k * FB + i];                                                                                       \
            scale = fmax(scale, fabs(m[k]));                                                                            \
        }                                                                                                               \
        const double c00 = m[4] * m[8] - m[5] * m[7], c01 = m[5] * m[6] - m[3] * m[8], c02 = m[3] * m[7] - m[4] * m[6]; \
        const double c10 = m[2] * m[7] - m[1] * m[8], c11 = m[0] * m[8] - m[2] * m[6], c12 = m[1] * m[6] - m[0] * m[7]; \
        const double c20 = m[1] * m[5] - m[2] * m[4], c21 = m[2] * m[3] - m[0] * m[5], c22 = m[0] * m[4] - m[1] * m[3]; \
        const double det = m[0] * c00 + m[1] * c01 + m[2] * c02;                                                        \
        if (!(fabs(det) > 1e-14 * scale * scale * scale) && isfinite(det)) regular = 0;                                 \
        const double n0 = n[i], n1 = n[FB + i], n2 = n[2 * FB + i];                                                     \
        out[i] = (c00 * n0 + c01 * n1 + c02 * n2) / det;                                                                \
        out[FB + i] = (c10 * n0 + c11 * n1 + c12 * n2) / det;                                                           \
        out[2 * FB + i] = (c20 * n0 + c21 * n1 + c22 * n2) / det;                                                       \
    }                                                                                                                   \
    return regular;                                                                                                     \
}                                                                                                                       \
                                                                                                                        \
static HELPER void unit_##T(T *restrict n, int fb)                                                                      \
{                                                                                                                       \
    for (int i = 0; i < fb; i++) {                                                                                      \
        const T length = sqrt(n[i] * n[i] + n[FB + i] * n[FB + i] + n[2 * FB + i] * n[2 * FB + i]);                     \
        const T s = length > 0 ? 1 / length : 1;                                                                        \
        n[i] *= s;                                                                                                      \
        n[FB + i] *= s;                                                                                                 \
        n[2 * FB + i] *= s;                                                                                             \
    }                                                                                                                   \
}                                                                                                                       \
                                                                                                                        \
static HELPER void zero_##T(T *restrict a, int components)                                                              \
{                                                                                                                       \
    for (int i = 0; i < components * FB; i++) a[i] = 0;                                                                 \
}                                                                                                                       \
                                                                                                                        \
/* A one-influence vertex moved by its joint's [R t] rows ``r`` (row stride ``stride``), weight 1:             \
 * y = R x + t, and ny = R nx unless ``nx`` is NULL (DQS: UsdSkel moves such vertices rigidly). */                     \
static HELPER void move_rigidly_##T(T *restrict y, T *restrict ny, const T *restrict r, Py_ssize_t stride,              \
                                    const T *restrict x, const T *restrict nx, int fb)                                  \
{                                                                                                                       \
    zero_##T(y, 3);                                                                                                     \
    add_affine_##T(y, r, stride, 1, x, fb);                                                                             \
    if (nx != NULL) {                                                                                                   \
        zero_##T(ny, 3);                                                                                                \
        add_linear_##T(ny, r, stride, 4, 1, nx, fb);                                                                    \
    }                                                                                                                   \
}                                                                                                                       \
                                                                                                                        

MATH(float)
MATH(double)

/* ----- kernels, one per point type --------------------------------------------------------- */

/* Frames [f0, f0 + fb) of vertex v of (F or 1, V, 3) ``src`` (frame stride ``stride``, 0 when
 * one set serves every frame) into the local (3, FB) ``dst``. */
#define LOAD(dst, src, stride)                                                                      \
    for (int i = 0; i < fb; i++)                                                                    \
        for (int c = 0; c < 3; c++) (dst)[c * FB + i] = (src)[(f0 + i) * (stride) + 3 * v + c]
/* The local (3, FB) ``src`` into the block's (FB, VB, 3) tile ``dst`` (see below). */
#define STORE(dst, src)                                                                             \
    for (int i = 0; i < fb; i++)                                                                    \
        for (int c = 0; c < 3; c++) (dst)[(i * VB + v - v0) * 3 + c] = (src)[c * FB + i]

/* The points (and, with normals, the renormalized normals) of vertex v into the tiles. */
#define STORE_RESULTS(T, y, ny)                                                                     \
    STORE(tile, y);                                                                                 \
    if (n != NULL) {                                                                                \
        unit_##T(ny, fb);                                                                           \
        STORE(tile_n, ny);                                                                          \
    }

/* DQS: vertex v's points (and normals) of the block into x (nx); a vertex without influences stays
 * where it is, as in UsdSkel (normal renormalized), and the loop goes on to the next. */
#define LOAD_KEEPING_WEIGHTLESS(T)                                                                  \
    LOAD(x, p, pstride);                                                                            \
    if (n != NULL) { LOAD(nx, n, nstride); }                                                        \
    if (last == first) {                                                                            \
        STORE(tile, x);                                                                             \
        if (n != NULL) { unit_##T(nx, fb); STORE(tile_n, nx); }                                     \
        continue;                                                                                   \
    }

/* Vertices per tile: results go to a (FB, VB, 3) tile first and then to the (F, V, 3) output
 * one contiguous run per frame, instead of 3 values a frame apart per vertex. */
#define VB 32

/* The body runs for every vertex v in [vlo, vhi) (a thread's share, see parallel_tiles;
 * influences [first, last)) of every block of frames
 * [f0, f0 + fb); it leaves its results in ``tile`` (and ``tile_n``), copied out per block. Its
 * frame loops run over ``lanes`` frames: fb, a constant in full blocks (the loops unroll).
 * With ``padded`` joint data (whole blocks of FB frames, see BLOCKS)
 * a last, partial block computes a constant 8 or FB lanes too, of which fb are stored. */
#define VERTICES(in, ...)                                                                           \
    (void)lanes;                                                                                    \
    for (Py_ssize_t v = v0; v < v1; v++) {                                                          \
        const int64_t first = (in)->start[v], last = (in)->start[v + 1];                            \
        __VA_ARGS__                                                                                 \
    }
#define FOR_FRAME_BLOCKS_AND_VERTICES(in, T, out, out_n, padded, ...)                               \
    const Py_ssize_t F = (in)->frames, vo = (in)->vertices * 3;                                     \
    T tile[FB * VB * 3], tile_n[FB * VB * 3];                                                       \
    for (Py_ssize_t f0 = 0; f0 < F; f0 += FB) {                                                     \
        const int fb = F - f0 < FB ? (int)(F - f0) : FB;                                            \
        for (Py_ssize_t v0 = vlo; v0 < vhi; v0 += VB) {                                             \
            const Py_ssize_t v1 = v0 + VB < vhi ? v0 + VB : vhi;                                    \
            if (fb == FB) {                                                                         \
                const int fb = FB, lanes = FB;                                                      \
                VERTICES(in, __VA_ARGS__)                                                           \
            } else if ((padded) && fb <= 8) {                                                       \
                const int lanes = 8;                                                                \
                VERTICES(in, __VA_ARGS__)                                                           \
            } else if (padded) {                                                                    \
                const int lanes = FB;                                                               \
                VERTICES(in, __VA_ARGS__)                                                           \
            } else {                                                                                \
                const int lanes = fb;                                                               \
                VERTICES(in, __VA_ARGS__)                                                           \
            }                                                                                       \
            for (int i = 0; i < fb; i++) {                                                          \
                memcpy((out) + (f0 + i) * vo + 3 * v0, tile + i * VB * 3, (size_t)(v1 - v0) * 3 * sizeof(T)); \
                if ((out_n) != NULL)                                                                \
                    memcpy((out_n) + (f0 + i) * vo + 3 * v0, tile_n + i * VB * 3,                   \
                           (size_t)(v1 - v0) * 3 * sizeof(T));                                      \
            }                                                                                       \
        }                                                                                           \
    }

/* ----- SIMD ---------------------------------------------------------------------------------
 *
 * Every kernel exists three times: compiled for the baseline x86-64 (SSE2, 4 float lanes), as
 * its *_avx2 copy (``target("avx2")``, 8 float lanes) and as its *_avx512 copy (AVX-512 F, DQ,
 * BW, VL: 16 float lanes, 32 vector registers); ``simd_level`` picks one at run time (the
 * highest the CPU has, from __builtin_cpu_supports at import; switchable by simd() for tests).
 * The arithmetic per lane is the same in all (no FMA: -ffp-contract=off, and neither target
 * enables it), so the copies give bit-identical results. The CoR kernel's hot path uses GCC's
 * vector extensions to keep its seven blend sums in registers across the influences: 32-byte
 * vectors (8 floats or 4 doubles; two SSE2 operations each in the baseline copy), 64-byte ones
 * in the AVX-512 copy (a block's 16 float frames in one register). CesiumMan, float32, one
 * thread, ms a call, AVX2 -> AVX-512 copies: LBS 1.22 -> 1.01, CoR 1.82 -> 1.60, DQS 1.81 -> 1.73. */
#define VLOAD(dst, src) memcpy(&(dst), (src), sizeof(dst))
#define VSTORE(dst, src) memcpy((dst), &(src), sizeof(src))
#define AVX2_TARGET __attribute__((target("avx2")))
#define AVX512_TARGET __attribute__((target("avx512f,avx512dq,avx512bw,avx512vl")))

/* The instruction set the kernels run: a level, each one's CPU having the ones below it. */
enum { BASELINE, AVX2, AVX512 };
static const char *const level_names[] = {"baseline", "avx2", "avx512"};
static int simd_level = BASELINE;

/* Kernel ``name``'s copy for the current level. */
#define PICK(name) (simd_level == AVX512 ? name##_avx512 : simd_level == AVX2 ? name##_avx2 : name)

/* ----- threads ------------------------------------------------------------------------------
 *
 * One call may split its vertex tiles (VB vertices) between threads: thread k skins the
 * contiguous tiles [k N / threads, (k + 1) N / threads) over every frame block and writes only
 * their rows of the outputs, so every output element is computed by the same arithmetic for any
 * thread count (bit-identical results). Share 0 runs on the calling thread: one thread is the
 * serial code path. A thread that cannot be started has its share run by the caller. Calls with
 * fewer than MIN_SHARE vertex-frames per thread stay serial: measured on 2 cores, LBS with 2
 * threads lost 5-8% on CesiumMan at 20-26k vertex-frames (6-8 frames) and won 1.4x from ~33k
 * (10 frames; 1.7x at 48 frames), random 4-influence rigs from 16k (1.16x). */
#define MAX_THREADS 16
#define MIN_SHARE 16384

typedef void (*ShareFn)(void *job, Py_ssize_t vlo, Py_ssize_t vhi, int worker);

/* The threads a call over ``in`` uses: at most ``threads`` (clamped to 1..MAX_THREADS), one
 * vertex tile per thread, MIN_SHARE vertex-frames per thread. */
static int threads_for(int threads, const Influences *in)
{
    const Py_ssize_t tiles = (in->vertices + VB - 1) / VB;
    const Py_ssize_t work = in->vertices * (in->frames > 0 ? in->frames : 1);
    if (threads > MAX_THREADS) threads = MAX_THREADS;
    if (threads > tiles) threads = (int)tiles;
    if (threads > work / MIN_SHARE) threads = (int)(work / MIN_SHARE);
    return threads < 1 ? 1 : threads;
}

/* A share of tiles [lo, hi) (parallel.h slices tiles) as the vertices [lo VB, min(hi VB, V)). */
typedef struct {
    ShareFn fn;
    void *job;
    Py_ssize_t vertices;
} TileJob;

static void run_tiles(void *ctx, Py_ssize_t lo, Py_ssize_t hi, int worker)
{
    const TileJob *t = ctx;
    hi *= VB;
    t->fn(t->job, lo * VB, hi < t->vertices ? hi : t->vertices, worker);
}

static void parallel_tiles(ShareFn fn, void *job, const Influences *in, int threads)
{
    TileJob t = {fn, job, in->vertices};
    parallel_slices(run_tiles, &t, 0, (in->vertices + VB - 1) / VB, threads_for(threads, in));
}

/* The arguments of one kernel call, shared by its threads (typed pointers: see each kernel). */
typedef struct {
    const Influences *in;
    const void *m, *dq, *stretch, *aligned, *normal_m;
    const int32_t *pair;
    const double *centers;
    const void *center, *offset; /* CoR: centers in T and bind-pose offsets v - p* (cor_centers) */
    const void *p, *n;
    Py_ssize_t pstride, nstride;
    void *out, *out_n;
    const int32_t *slot;      /* CoR: (V,) cache slot of the vertex's weight row, -1 for none */
    Py_ssize_t slots;
    int translate, normalize;
    int regular[MAX_THREADS]; /* DQS: per share, 0 if a blended stretch is singular */
} Job;

/* Blocks of FB frames (the last one padded) of joint data prepared by blocks (prepare_joints),
 * and joint j's entries (C per joint) of the current block f0. */
#define BLOCKS(F) (((F) + FB - 1) / FB)
#define JOINT_ROWS(width) ((width) == 4 ? 16 : 12)
#define PAIR_ROWS(width) ((width) == 4 ? 1 : 8)
#define BLOCK(data, C, j) ((data) + ((Py_ssize_t)(j) * NB + f0 / FB) * (C) * FB)

/* A joint's entries at frame f0 (``C`` entries per joint). */
#define JOINT(data, C, j) ((data) + (Py_ssize_t)(j) * (C) * F + f0)

/* LBS of points (3x4 [A t]) or normals (3x3 inverse transposes, then renormalized). */
#define LINEAR(T, SUF, ATTR)                                                                        \
    static ATTR void linear_##T##SUF(const Influences *in, const T *m, int translate, const T *p,        \
                           Py_ssize_t pstride, T *out, int normalize, Py_ssize_t vlo, Py_ssize_t vhi) \
    {                                                                                               \
        T *const out_n = NULL; /* one output */                                                     \
        T x[3 * FB], y[3 * FB];                                                                \
        const T *wt = in->weight;                                                                   \
        FOR_FRAME_BLOCKS_AND_VERTICES(in, T, out, out_n, 0, {                                          \
            const T *at = x; /* the point of every frame, or NULL: one per frame in x */       \
            if (pstride == 0) {                                                                     \
                x[0] = p[3 * v], x[1] = p[3 * v + 1], x[2] = p[3 * v + 2];                          \
            } else {                                                                                \
                LOAD(x, p, pstride);                                                                \
                at = NULL;                                                                          \
            }                                                                                       \
            zero_##T(y, 3);                                                                             \
            for (int64_t e = first; e < last; e++) {                                                \
                const T w = wt[e];                                                     \
                if (translate) {                                                                    \
                    const T *r = JOINT(m, 12, in->joint[e]);                                   \
                    if (at) add_affine_at_##T(y, r, F, w, at, fb); else add_affine_##T(y, r, F, w, x, fb);  \
                } else {                                                                            \
                    const T *r = JOINT(m, 9, in->joint[e]);                                    \
                    if (at) add_linear_at_##T(y, r, F, 3, w, at, fb); else add_linear_##T(y, r, F, 3, w, x, fb); \
                }                                                                                   \
            }                                                                                       \
            if (normalize) unit_##T(y, fb);                                                             \
            STORE(tile, y);                                                                         \
        })                                                                                          \
    }                                                                                               \

#define LINEAR_SHARE(T)                                                                             \
    static void linear_share_##T(void *job, Py_ssize_t vlo, Py_ssize_t vhi, int worker)             \
    {                                                                                               \
        const Job *j = job;                                                                         \
        (void)worker;                                                                               \
        PICK(linear_##T)(j->in, j->m, j->translate, j->p, j->pstride, j->out, \
                                                    j->normalize, vlo, vhi);                        \
    }

/* DQS the way UsdSkel does it: stretch (scale/shear, 3x3 per joint, or NULL) blended linearly
 * and applied first, then the blended rigid dual quaternion; one-influence vertices move by
 * their joint's rigid 3x4 [R t] (no blend, no normalization); weightless vertices stay put.
 * Normals: the inverse transpose of the blended stretch, then the rotation. Returns 0 if a
 * blended stretch is singular (normals only). */
#define DUAL_QUATERNION(T, SUF, ATTR)                                                               \
    static ATTR int dual_quaternion_##T##SUF(const Influences *in, const T *dq, const T *rigid,     \
                                   const T *stretch, const T *p, Py_ssize_t pstride,           \
                                   const T *n, Py_ssize_t nstride, T *out, T *out_n,                \
                                   Py_ssize_t vlo, Py_ssize_t vhi)                                  \
    {                                                                                               \
        T x[3 * FB], s[3 * FB], y[3 * FB], b[8 * FB], a[9 * FB];                               \
        T nx[3 * FB] = {0}, ns[3 * FB] = {0}, ny[3 * FB] = {0};                                \
        int regular = 1;                                                                            \
        const T *wt = in->weight;                                                                   \
        FOR_FRAME_BLOCKS_AND_VERTICES(in, T, out, out_n, 0, {                                                         \
            LOAD_KEEPING_WEIGHTLESS(T);                                                             \
            const T *src = x, *nsrc = nx;                                                      \
            if (stretch != NULL) {                                                                  \
                zero_##T(s, 3);                                                                         \
                for (int64_t e = first; e < last; e++)                                              \
                    add_linear_##T(s, JOINT(stretch, 9, in->joint[e]), F, 3, wt[e], x, fb);     \
                src = s;                                                                            \
                if (n != NULL) {                                                                    \
                    zero_##T(a, 9);                                                                     \
                    for (int64_t e = first; e < last; e++) {                                        \
                        const T *r = JOINT(stretch, 9, in->joint[e]), w = wt[e];       \
                        for (int k = 0; k < 9; k++)                                                 \
                            for (int i = 0; i < fb; i++) a[k * FB + i] += w * r[k * F + i];         \
                    }                                                                               \
                    regular &= inverse_transpose_apply_##T(a, nx, ns, fb);                              \
                    nsrc = ns;                                                                      \
                }                                                                                   \
            }                                                                                       \
            if (last - first == 1) {                                                                \
                move_rigidly_##T(y, ny, JOINT(rigid, 12, in->joint[first]), F, src, n ? nsrc : NULL, fb); \
            } else {                                                                                \
                const T *pivot = JOINT(dq, 8, in->pivot[v]);                                   \
                zero_##T(b, 8);                                                                         \
                for (int64_t e = first; e < last; e++)                                              \
                    add_aligned_##T(b, 8, JOINT(dq, 8, in->joint[e]), pivot, F, wt[e], fb);     \
                dual_quaternion_apply_##T(b, b + 4 * FB, src, y, fb);                                               \
                if (n != NULL) rotate_##T(b, nsrc, ny, fb);                                          \
            }                                                                                       \
            STORE_RESULTS(T, y, ny);                                                                \
        })                                                                                          \
        return regular;                                                                             \
    }                                                                                               \

#define DUAL_QUATERNION_SHARE(T)                                                                    \
    static void dual_quaternion_share_##T(void *job, Py_ssize_t vlo, Py_ssize_t vhi, int worker)    \
    {                                                                                               \
        Job *j = job;                                                                               \
        j->regular[worker] = PICK(dual_quaternion_##T)(         \
            j->in, j->dq, j->m, j->stretch, j->p, j->pstride, j->n, j->nstride, j->out, j->out_n, vlo, vhi); \
    }

/* ----- per-call joint data of the CoR kernel ------------------------------------------------
 *
 * The kernel takes the used joints' skinning transforms as given, (F, J, 4, 4) double, and
 * prepares here, once per call, what its vertices read: the [A t] rows frame-minor in T, and
 * per (joint, pivot) pair of the influences the joint's rotation quaternion flipped into the
 * pivot's hemisphere (Kavan et al.'s antipodality rule: q and -q are one rotation), so that no
 * vertex-frame tests a hemisphere. The pairs (joint of influence e, pivot of its vertex) come
 * from the skin plan; there are few (CesiumMan: 91 for 7645 influences). */

typedef struct {
    const double *xforms;   /* (F, J, 4, 4) row-major */
    const double *quats;    /* (F, J, 4) rotation quaternions, or NULL: computed from xforms */
    const int32_t *pair;    /* (nnz,) pair of influence e, in [0, count) */
    const int32_t *pairs;   /* (count, 2) joint, pivot */
    Py_ssize_t count;
    double tolerance;       /* skinning.RIGID_TOLERANCE */
    int width;              /* 4: rotation quaternions (CoR); 8: rigid dual quaternions (DQS), every
                             * joint then required to be a rotation (its singles move by [A t]) */
} Joints;

/* Every pair index the kernel reads (those of vertices with two or more influences) and every
 * pair's joints in range. */
static int check_pairs(const Influences *in, const Joints *j)
{
    for (Py_ssize_t v = 0; v < in->vertices; v++) {
        if (in->start[v + 1] - in->start[v] < 2) continue;
        for (int64_t e = in->start[v]; e < in->start[v + 1]; e++) {
            if (j->pair[e] < 0 || j->pair[e] >= j->count) {
                PyErr_SetString(PyExc_ValueError, "_skin: pair index out of range");
                return 0;
            }
        }
    }
    for (Py_ssize_t p = 0; p < 2 * j->count; p++) {
        if (j->pairs[p] < 0 || j->pairs[p] >= in->joints) {
            PyErr_SetString(PyExc_ValueError, "_skin: pair joint out of range");
            return 0;
        }
    }
    return 1;
}

/* Whether center ``c`` (3 values) is neither finite nor all NaN (a NaN row means "no center"). */
static inline int bad_center(const double *c)
{
    if (isfinite(c[0] + c[1] + c[2])) return 0; /* all three finite: the usual case */
    const int nans = isnan(c[0]) + isnan(c[1]) + isnan(c[2]);
    return (nans != 0 && nans != 3) || isinf(c[0]) || isinf(c[1]) || isinf(c[2]);
}

/* GCC keeps a loop of sqrt (errno) or of floating-point selects (traps assumed) scalar; neither
 * matters to a kernel that reads no errno and runs with traps off (the results are the same
 * bits), so the loops of joint_quaternions are compiled without both assumptions. */
#if defined(__GNUC__) && !defined(__clang__)
#define VECTORIZABLE_MATH __attribute__((optimize("no-math-errno", "no-trapping-math")))
#else
#define VECTORIZABLE_MATH
#endif

/* Frames per pass of joint_quaternions (its work space: 12 QCH doubles). */
#define QCH 64

/* The rotation quaternions (4, F) frame-minor into ``q`` of joint j's frames of (F, J, 4, 4)
 * ``xforms``, or 0 if a frame's 3x3 part is not a rotation within ``tolerance`` (max |A^T A - I|,
 * the test of skinning._joint_rotations, and det > 0; NaN included), by quat.from_matrix's
 * arithmetic: the largest component from its square (eqs. 4.47-4.51, the "1" taken as
 * cbrt(det)), the others from off-diagonal sums and differences, normalized. cbrt(det) is the
 * Taylor series to e^3 for |det - 1| < 1e-4 (its remainder (10/243) e^4 is below double
 * round-off; libm's cbrt cost a fifth of a small CoR call), libm's otherwise. The passes over a
 * joint's frames are branch-free (every candidate computed, then selected: with traps assumed,
 * a computation inside a ?: keeps the loop scalar), so each instruction-set copy runs them in
 * its vectors (one joint-frame at a time this took ~1.6% of a CoR call on CesiumMan). */
#define JOINT_QUATERNIONS(SUF, ATTR)                                                                \
    static ATTR VECTORIZABLE_MATH int joint_quaternions##SUF(const double *xforms, Py_ssize_t J,     \
                                                             Py_ssize_t j, Py_ssize_t F,            \
                                                             double tolerance, double *q)           \
    {                                                                                               \
        double a[9][QCH], det[QCH], one[QCH], norm2[QCH];                                           \
        int bad = 0, far = 0;                                                                       \
        for (Py_ssize_t f0 = 0; f0 < F; f0 += QCH) {                                                \
            const int count = F - f0 < QCH ? (int)(F - f0) : QCH;                                   \
            for (int i = 0; i < count; i++) {                                                       \
                const double *x = xforms + ((f0 + i) * J + j) * 16;                                 \
                for (int r = 0; r < 3; r++)                                                         \
                    for (int c = 0; c < 3; c++) a[3 * r + c][i] = x[4 * r + c];                     \
            }                                                                                       \
            for (int i = 0; i < count; i++) { /* the rotation test and the series for cbrt(det) */ \
                const double m00 = a[0][i], m01 = a[1][i], m02 = a[2][i], m10 = a[3][i], m11 = a[4][i]; \
                const double m12 = a[5][i], m20 = a[6][i], m21 = a[7][i], m22 = a[8][i];            \
                const double g00 = m00 * m00 + m10 * m10 + m20 * m20, g11 = m01 * m01 + m11 * m11 + m21 * m21; \
                const double g22 = m02 * m02 + m12 * m12 + m22 * m22, g01 = m00 * m01 + m10 * m11 + m20 * m21; \
                const double g02 = m00 * m02 + m10 * m12 + m20 * m22, g12 = m01 * m02 + m11 * m12 + m21 * m22; \
                const double d = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) +     \
                                 m02 * (m10 * m21 - m11 * m20), e = d - 1;                          \
                bad |= !(fabs(g00 - 1) <= tolerance) | !(fabs(g11 - 1) <= tolerance) |              \
                       !(fabs(g22 - 1) <= tolerance) | !(fabs(g01) <= tolerance) |                  \
                       !(fabs(g02) <= tolerance) | !(fabs(g12) <= tolerance) | !(d > 0);            \
                far |= !(fabs(e) < 1e-4);                                                           \
                det[i] = d, one[i] = 1 + e * (1.0 / 3 + e * (-1.0 / 9 + e * (5.0 / 81)));           \
            }                                                                                       \
            if (bad) return 0; /* a reflection: quat.from_matrix names it */                        \
            for (int i = 0; i < count && far; i++) /* rare: a determinant the series does not fit */ \
                if (!(fabs(det[i] - 1) < 1e-4)) one[i] = cbrt(det[i]);                             \
            for (int i = 0; i < count; i++) {                                                       \
                const double m00 = a[0][i], m01 = a[1][i], m02 = a[2][i], m10 = a[3][i], m11 = a[4][i]; \
                const double m12 = a[5][i], m20 = a[6][i], m21 = a[7][i], m22 = a[8][i];            \
                const double o = one[i], trace = m00 + m11 + m22;                                   \
                const double wx = m21 - m12, wy = m02 - m20, wz = m10 - m01, xy = m01 + m10, xz = m02 + m20; \
                const double yz = m12 + m21, ax = o + m00 - m11 - m22, ay = o - m00 + m11 - m22;    \
                const double az = o - m00 - m11 + m22, aw = o + trace;                              \
                const int bx = (m00 > m11) & (m00 > m22) & (m00 > trace);                           \
                const int by = !bx & (m11 > m22) & (m11 > trace), bz = !bx & !by & (m22 > trace);   \
                const double q0 = bx ? ax : by ? xy : bz ? xz : wx, q1 = bx ? xy : by ? ay : bz ? yz : wy; \
                const double q2 = bx ? xz : by ? yz : bz ? az : wz, q3 = bx ? wx : by ? wy : bz ? wz : aw; \
                norm2[i] = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3;                                   \
                q[f0 + i] = q0, q[F + f0 + i] = q1, q[2 * F + f0 + i] = q2, q[3 * F + f0 + i] = q3; \
            }                                                                                       \
            for (int i = 0; i < count; i++) {                                                       \
                const double inverse = 1 / sqrt(norm2[i]);                                          \
                for (int c = 0; c < 4; c++) q[c * F + f0 + i] *= inverse;                           \
            }                                                                                       \
        }                                                                                           \
        return 1;                                                                                   \
    }
JOINT_QUATERNIONS(, )
JOINT_QUATERNIONS(_avx2, AVX2_TARGET)
JOINT_QUATERNIONS(_avx512, AVX512_TARGET)

/* Joint data by blocks of FB frames (NB = BLOCKS(F), the last one padded with zeros), in T: the
 * entries a vertex reads in a block are at constant offsets from one pointer per influence.
 * Width 4 (CoR): ``m`` (J, NB, 16, FB) holds each joint's [A t] rows and its rotation quaternion,
 * ``aligned`` (count, NB, 1, FB) each pair's sign (-1 where the joint's quaternion lies in the
 * other hemisphere than its pivot's): a vertex reads its joints' 1 KB blocks and a sign row per
 * influence, where per-pair aligned quaternions took 2.4x the joints' data (CesiumMan: 91 pairs of
 * 19 joints). Width 8 (DQS): ``m`` (J, NB, 12, FB) the [A t] rows, ``aligned`` (count, NB, 8, FB)
 * the pairs' aligned dual quaternions (q, ½ (t, 0) q) (dualquat.from_rigid's formula). ``rot`` is work space
 * (J, width, F) in double. Returns 0 if a quaternion is to be computed here and a joint is not a
 * rotation (with width 8: any joint). */
#define PREPARE_JOINTS(T)                                                                           \
    static int prepare_joints_##T(const Joints *jd, Py_ssize_t J, Py_ssize_t F, T *m, T *aligned,   \
                                  double *rot)                                                      \
    {                                                                                               \
        const Py_ssize_t NB = BLOCKS(F);                                                            \
        const int width = jd->width, every = width == 8;                                            \
        const int rows = JOINT_ROWS(width), per_pair = PAIR_ROWS(width);                            \
        memset(m, 0, sizeof(T) * (size_t)(J * rows * NB * FB));                                     \
        memset(aligned, 0, sizeof(T) * (size_t)(jd->count * per_pair * NB * FB));                   \
        for (Py_ssize_t j = 0; j < J; j++) { /* a joint's frames at a time: contiguous rows */      \
            double *qj = rot + j * width * F;                                                       \
            const int quaternions = jd->quats != NULL || jd->count || every;                        \
            if (jd->quats != NULL) {                                                                \
                for (Py_ssize_t f = 0; f < F; f++)                                                  \
                    for (int c = 0; c < 4; c++) qj[c * F + f] = jd->quats[(f * J + j) * 4 + c];     \
            } else if (quaternions && !PICK(joint_quaternions)(jd->xforms, J, j, F, jd->tolerance, qj)) { \
                return 0;                                                                           \
            }                                                                                       \
            for (Py_ssize_t f = 0; f < F; f++) {                                                    \
                const double *a = jd->xforms + (f * J + j) * 16;                                    \
                T *mj = m + (j * NB + f / FB) * rows * FB + f % FB;                                 \
                for (int c = 0; c < 12; c++) mj[c * FB] = (T)a[c];                                  \
                if (every) { /* ½ (t, 0) q: vector ½ (w t + t × q_v), scalar -½ t · q_v */          \
                    const double tx = a[3], ty = a[7], tz = a[11];                                  \
                    const double x = qj[f], y = qj[F + f], z = qj[2 * F + f], w = qj[3 * F + f];   \
                    qj[4 * F + f] = 0.5 * (w * tx + (ty * z - tz * y));                             \
                    qj[5 * F + f] = 0.5 * (w * ty + (tz * x - tx * z));                             \
                    qj[6 * F + f] = 0.5 * (w * tz + (tx * y - ty * x));                             \
                    qj[7 * F + f] = 0.5 * -(tx * x + ty * y + tz * z);                              \
                }                                                                                   \
                for (int c = 0; c < 4 && rows == 16; c++) mj[(12 + c) * FB] = quaternions ? (T)qj[c * F + f] : 0; \
            }                                                                                       \
        }                                                                                           \
        for (Py_ssize_t p = 0; p < jd->count; p++) {                                                \
            const double *q = rot + jd->pairs[2 * p] * width * F, *r = rot + jd->pairs[2 * p + 1] * width * F; \
            T *out = aligned + p * NB * per_pair * FB;                                              \
            for (Py_ssize_t f = 0; f < F; f++) {                                                    \
                const double side = q[f] * r[f] + q[F + f] * r[F + f] + q[2 * F + f] * r[2 * F + f] + \
                                    q[3 * F + f] * r[3 * F + f];                                    \
                const double s = q != r && side < 0 ? -1 : 1;                                       \
                if (per_pair == 1) /* the sign only: the quaternion is the joint's (in m) */        \
                    out[f / FB * FB + f % FB] = (T)s;                                               \
                for (int c = 0; c < width && per_pair > 1; c++)                                     \
                    out[(f / FB * width + c) * FB + f % FB] = (T)(s * q[c * F + f]);                \
            }                                                                                       \
        }                                                                                           \
        return 1;                                                                                   \
    }

/* Vertices u and v have the same influences (joints, pairs, weights: non-zero and finite, so ==
 * is identity) and the same center (finite), so the same LBS(p*) and rotation: the CoR group
 * cache's test, which makes any slot value safe (a wrong one only costs sharing). Plain loops:
 * rows have a few entries, and four memcmp calls per vertex-block cost more than the test. */
#define SAME_ROW(T)                                                                                 \
    static HELPER int same_row_##T(const Influences *in, const int32_t *pair, const double *centers, \
                                   Py_ssize_t u, Py_ssize_t v)                                      \
    {                                                                                               \
        const int64_t a = in->start[u], b = in->start[v], k = in->start[u + 1] - a;                 \
        const T *w = in->weight;                                                                    \
        if (in->start[v + 1] - b != k) return 0;                                                    \
        for (int64_t e = 0; e < k; e++)                                                             \
            if (in->joint[a + e] != in->joint[b + e] || pair[a + e] != pair[b + e] || w[a + e] != w[b + e]) \
                return 0;                                                                           \
        return centers[3 * u] == centers[3 * v] && centers[3 * u + 1] == centers[3 * v + 1] &&      \
               centers[3 * u + 2] == centers[3 * v + 2];                                            \
    }

SAME_ROW(float)
SAME_ROW(double)

/* CoR (Le & Hodgins 2016): a vertex with two or more influences and a center p* (not NaN) moves
 * to LBS(p*) + R(q)(v - p*), q the pivot-aligned blend of the joints' rotation quaternions
 * (one pass over the influences blends both), and its normal rotates by R(q); every other vertex
 * is skinned by LBS (normals by the blended inverse transposes). Normals are renormalized.
 * ``m`` (J, NB, 16, FB) [A t] and quaternions and ``aligned`` (P, NB, 1, FB) signs come from
 * prepare_joints (width 4): influence e blends its joint's quaternion times the sign of its
 * (joint, pivot) pair ``pair[e]``, which puts it in the pivot's hemisphere, so the blend is 4
 * multiply-adds per influence and frame and no vertex-frame tests a hemisphere. The rotation is
 * applied to the unnormalized blend as quat.rotate does, u + s (w c + q_v × c) with c = q_v × u
 * and s = 2/|q|^2 (exact for any non-zero q, no square root, no matrix; a q below the smallest
 * normal number, a blend whose weights cancel, leaves u unrotated, as in the NumPy path): 33
 * operations a point and frame against 42 for forming R and applying it (63 against 57 with a
 * normal too, the rarer call). The blends stay in
 * registers from the influences to the rotated point (a second pass over a tile's vertices for
 * the rotations, the blends staged in memory, measured no faster). The job's ``center`` and
 * ``offset`` (V, 3) hold the centers and the bind-pose offsets v - p* in T (cor_centers, once
 * per call, not once per vertex and frame block). LBS(p*), q and s depend only on the vertex's influences and
 * center, so vertices with the same weight row (``slot`` >= 0, the plan's groups; same_row
 * confirms) share them: the first one of a frame block computes them into the per-share
 * ``cache``, the others read them (``role`` per vertex of the share, found once per call by
 * share_roles, since every block visits the vertices in the same order); both then rotate alike,
 * so a shared row gives every vertex the bits it gets alone. The padded rows let every block
 * compute a constant number of lanes, a whole number of vectors. */
#define COR_CACHE_ROWS 8 /* per slot and frame of a block: LBS(p*) (3), q (4), s */
#define COR_VERTICES(T, SUF, ATTR, BYTES)                                                           \
    static ATTR void cor_vertices_##T##SUF(const Job *j, T *cache, const signed char *role,        \
                                           Py_ssize_t vlo, Py_ssize_t vhi)                          \
    {                                                                                               \
        typedef T V __attribute__((vector_size(BYTES)));                                            \
        enum { W = BYTES / sizeof(T) };                                                             \
        const Influences *in = j->in;                                                               \
        const int32_t *pair = j->pair, *slot = j->slot;                                             \
        const T *m = j->m, *aligned = j->aligned, *normal_m = j->normal_m, *p = j->p, *n = j->n;    \
        const T *center = j->center, *offset = j->offset;                                          \
        const Py_ssize_t pstride = j->pstride, nstride = j->nstride;                                \
        T *out = j->out, *out_n = j->out_n;                                                         \
        const T tiny = sizeof(T) == sizeof(float) ? FLT_MIN : DBL_MIN;                              \
        T x[3 * FB] = {0}, y[3 * FB], nx[3 * FB] = {0}, ny[3 * FB] = {0};                           \
        const T *wt = in->weight;                                                                   \
        const Py_ssize_t NB = BLOCKS(in->frames);                                                   \
        FOR_FRAME_BLOCKS_AND_VERTICES(in, T, out, out_n, 1, {                                       \
            const T *c = center + 3 * v;                                                            \
            if (n != NULL) { LOAD(nx, n, nstride); }                                                \
            if (last - first >= 2 && !isnan(c[0])) {                                                \
                if (pstride != 0) LOAD(x, p, pstride);                                              \
                T *row = role != NULL && role[v - vlo] != ALONE ? cache + slot[v] * COR_CACHE_ROWS * FB : NULL; \
                const int shared = row != NULL && role[v - vlo] == SHARES;                          \
                for (int i = 0; i < lanes; i += W) {                                                \
                    V y0 = {0}, y1 = {0}, y2 = {0}, q0 = {0}, q1 = {0}, q2 = {0}, q3 = {0}, s;      \
                    V r0, r1, r2, r3;                                                               \
                    if (shared) {                                                                   \
                        VLOAD(y0, row + i), VLOAD(y1, row + FB + i), VLOAD(y2, row + 2 * FB + i);   \
                        VLOAD(q0, row + 3 * FB + i), VLOAD(q1, row + 4 * FB + i);                   \
                        VLOAD(q2, row + 5 * FB + i), VLOAD(q3, row + 6 * FB + i);                   \
                        VLOAD(s, row + 7 * FB + i);                                                 \
                    } else {                                                                        \
                        for (int64_t e = first; e < last; e++) {                                    \
                            const T w = wt[e], x0 = w * c[0], x1 = w * c[1], x2 = w * c[2];         \
                            const T *r = BLOCK(m, 16, in->joint[e]) + i;                            \
                            VLOAD(r0, r), VLOAD(r1, r + FB), VLOAD(r2, r + 2 * FB), VLOAD(r3, r + 3 * FB); \
                            y0 += r0 * x0 + r1 * x1 + r2 * x2 + r3 * w;                             \
                            VLOAD(r0, r + 4 * FB), VLOAD(r1, r + 5 * FB), VLOAD(r2, r + 6 * FB);    \
                            VLOAD(r3, r + 7 * FB);                                                  \
                            y1 += r0 * x0 + r1 * x1 + r2 * x2 + r3 * w;                             \
                            VLOAD(r0, r + 8 * FB), VLOAD(r1, r + 9 * FB), VLOAD(r2, r + 10 * FB);   \
                            VLOAD(r3, r + 11 * FB);                                                 \
                            y2 += r0 * x0 + r1 * x1 + r2 * x2 + r3 * w;                             \
                            V ws;                                                                   \
                            VLOAD(ws, BLOCK(aligned, 1, pair[e]) + i);                              \
                            ws *= w; /* the weight, negated where the pair's hemispheres differ */  \
                            VLOAD(r0, r + 12 * FB), VLOAD(r1, r + 13 * FB), VLOAD(r2, r + 14 * FB); \
                            VLOAD(r3, r + 15 * FB);                                                 \
                            q0 += ws * r0, q1 += ws * r1, q2 += ws * r2, q3 += ws * r3;             \
                        }                                                                           \
                        const V n2 = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3;                         \
                        s = 2 / (n2 - __builtin_convertvector(n2 < tiny, V)); /* n2 + 1 if tiny */  \
                        if (row != NULL) {                                                          \
                            VSTORE(row + i, y0), VSTORE(row + FB + i, y1), VSTORE(row + 2 * FB + i, y2); \
                            VSTORE(row + 3 * FB + i, q0), VSTORE(row + 4 * FB + i, q1);             \
                            VSTORE(row + 5 * FB + i, q2), VSTORE(row + 6 * FB + i, q3);             \
                            VSTORE(row + 7 * FB + i, s);                                            \
                        }                                                                           \
                    }                                                                               \
                    V u0, u1, u2;                                                                   \
                    if (pstride == 0) { /* bind pose: one offset v - p* for every frame */          \
                        const T *o = offset + 3 * v;                                                \
                        u0 = o[0] - (V){0}, u1 = o[1] - (V){0}, u2 = o[2] - (V){0}; /* keeps -0 */ \
                    } else {                                                                        \
                        VLOAD(u0, x + i), VLOAD(u1, x + FB + i), VLOAD(u2, x + 2 * FB + i);         \
                        u0 -= c[0], u1 -= c[1], u2 -= c[2];                                         \
                    }                                                                               \
                    V c0 = q1 * u2 - q2 * u1, c1 = q2 * u0 - q0 * u2, c2 = q0 * u1 - q1 * u0;       \
                    y0 += u0 + s * (q3 * c0 + (q1 * c2 - q2 * c1));                                 \
                    y1 += u1 + s * (q3 * c1 + (q2 * c0 - q0 * c2));                                 \
                    y2 += u2 + s * (q3 * c2 + (q0 * c1 - q1 * c0));                                 \
                    VSTORE(y + i, y0), VSTORE(y + FB + i, y1), VSTORE(y + 2 * FB + i, y2);          \
                    if (n != NULL) {                                                                \
                        VLOAD(u0, nx + i), VLOAD(u1, nx + FB + i), VLOAD(u2, nx + 2 * FB + i);      \
                        c0 = q1 * u2 - q2 * u1, c1 = q2 * u0 - q0 * u2, c2 = q0 * u1 - q1 * u0;     \
                        u0 += s * (q3 * c0 + (q1 * c2 - q2 * c1));                                  \
                        u1 += s * (q3 * c1 + (q2 * c0 - q0 * c2));                                  \
                        u2 += s * (q3 * c2 + (q0 * c1 - q1 * c0));                                  \
                        VSTORE(ny + i, u0), VSTORE(ny + FB + i, u1), VSTORE(ny + 2 * FB + i, u2);   \
                    }                                                                               \
                }                                                                                   \
            } else {                                                                                \
                zero_##T(y, 3);                                                                     \
                if (pstride == 0) {                                                                 \
                    const T at[3] = {p[3 * v], p[3 * v + 1], p[3 * v + 2]};                         \
                    for (int64_t e = first; e < last; e++)                                          \
                        add_affine_at_##T(y, BLOCK(m, 16, in->joint[e]), FB, wt[e], at, lanes);     \
                } else {                                                                            \
                    LOAD(x, p, pstride);                                                            \
                    for (int64_t e = first; e < last; e++)                                          \
                        add_affine_##T(y, BLOCK(m, 16, in->joint[e]), FB, wt[e], x, lanes);         \
                }                                                                                   \
                if (n != NULL) {                                                                    \
                    zero_##T(ny, 3);                                                                \
                    for (int64_t e = first; e < last; e++)                                          \
                        add_linear_##T(ny, JOINT(normal_m, 9, in->joint[e]), F, 3, wt[e], nx, fb);  \
                }                                                                                   \
            }                                                                                       \
            STORE_RESULTS(T, y, ny);                                                                \
        })                                                                                          \
    }

/* The largest group cache a share allocates (slots of COR_CACHE_ROWS FB values: 8.4 MB of
 * doubles); weight rows beyond it are not shared. */
#define MAX_SLOTS (1 << 13)

/* A CoR vertex's part in its share's group cache: it computes alone, fills its row's slot (the
 * first vertex of the share with that slot) or applies what the slot holds (same_row confirms). */
enum { ALONE, FILLS, SHARES };

#define CENTER_OF_ROTATION(T)                                                                       \
    /* The role of every vertex of [vlo, vhi) (those the kernel blends: two or more influences and \
     * a center), or 0 without a cache (``first`` is work space, ``slots`` entries). Found once   \
     * per call (a test per vertex and frame block: the chain's CoR 5-12% slower, CesiumMan 0-3%). */ \
    static int share_roles_##T(const Job *j, Py_ssize_t slots, Py_ssize_t vlo, Py_ssize_t vhi,     \
                               signed char *role, Py_ssize_t *first)                               \
    {                                                                                               \
        const Influences *in = j->in;                                                               \
        if (slots <= 0 || role == NULL || first == NULL || j->slot == NULL) return 0;               \
        for (Py_ssize_t s = 0; s < slots; s++) first[s] = -1;                                       \
        for (Py_ssize_t v = vlo; v < vhi; v++) {                                                    \
            const Py_ssize_t s = j->slot[v];                                                        \
            role[v - vlo] = ALONE;                                                                  \
            if (in->start[v + 1] - in->start[v] < 2 || isnan(j->centers[3 * v]) || s < 0 || s >= slots) \
                continue;                                                                           \
            if (first[s] < 0) {                                                                     \
                first[s] = v;                                                                       \
                role[v - vlo] = FILLS;                                                              \
            } else if (same_row_##T(in, j->pair, j->centers, first[s], v)) {                        \
                role[v - vlo] = SHARES;                                                             \
            }                                                                                       \
        }                                                                                           \
        return 1;                                                                                   \
    }                                                                                               \
                                                                                                    \
    static void cor_share_##T(void *job, Py_ssize_t vlo, Py_ssize_t vhi, int worker)                \
    {                                                                                               \
        const Job *j = job;                                                                         \
        (void)worker;                                                                               \
        Py_ssize_t slots = j->slots < MAX_SLOTS ? j->slots : MAX_SLOTS;                             \
        T *cache = slots > 0 ? malloc(sizeof(T) * (size_t)slots * COR_CACHE_ROWS * FB) : NULL;      \
        Py_ssize_t *first = slots > 0 ? malloc(sizeof(Py_ssize_t) * (size_t)slots) : NULL;         \
        signed char *role = slots > 0 ? malloc((size_t)(vhi - vlo)) : NULL;                         \
        const int sharing = cache != NULL && share_roles_##T(j, slots, vlo, vhi, role, first);     \
        PICK(cor_vertices_##T)(j, cache, sharing ? role : NULL, vlo, vhi); /* else per vertex: the same results */ \
        free(cache);                                                                                \
        free(first);                                                                                \
        free(role);                                                                                 \
    }

/* DQS of rigid joints with the joint data prepared here (prepare_joints, width 8): influence e
 * blends the dual quaternion of its (joint, pivot) pair, already in the pivot's hemisphere (no
 * per vertex-frame test); one-influence vertices move by their joint's [A t] (a rotation); the
 * rest as dual_quaternion. */
#define RIGID_DUAL_QUATERNION(T, SUF, ATTR)                                                         \
    static ATTR void rigid_dual_quaternion_##T##SUF(const Job *j, Py_ssize_t vlo, Py_ssize_t vhi)   \
    {                                                                                               \
        const Influences *in = j->in;                                                               \
        const int32_t *pair = j->pair;                                                              \
        const T *m = j->m, *dq = j->aligned, *p = j->p, *n = j->n;                                  \
        const Py_ssize_t pstride = j->pstride, nstride = j->nstride;                                \
        T *out = j->out, *out_n = j->out_n;                                                         \
        T x[3 * FB] = {0}, y[3 * FB], b[8 * FB];                                                    \
        T nx[3 * FB] = {0}, ny[3 * FB] = {0};                                                       \
        const T *wt = in->weight;                                                                   \
        const Py_ssize_t NB = BLOCKS(in->frames);                                                   \
        FOR_FRAME_BLOCKS_AND_VERTICES(in, T, out, out_n, 1, {                                       \
            LOAD_KEEPING_WEIGHTLESS(T);                                                             \
            if (last - first == 1) {                                                                \
                move_rigidly_##T(y, ny, BLOCK(m, 12, in->joint[first]), FB, x, n ? nx : NULL, lanes); \
            } else {                                                                                \
                zero_##T(b, 8);                                                                     \
                for (int64_t e = first; e < last; e++)                                              \
                    add_scaled_##T(b, 8, BLOCK(dq, 8, pair[e]), FB, wt[e], lanes);                  \
                dual_quaternion_apply_##T(b, b + 4 * FB, x, y, lanes);                              \
                if (n != NULL) rotate_##T(b, nx, ny, lanes);                                        \
            }                                                                                       \
            STORE_RESULTS(T, y, ny);                                                                \
        })                                                                                          \
    }

#define RIGID_DUAL_QUATERNION_CALL(T)                                                               \
    static void rigid_dual_quaternion_share_##T(void *job, Py_ssize_t vlo, Py_ssize_t vhi, int worker) \
    {                                                                                               \
        (void)worker;                                                                               \
        PICK(rigid_dual_quaternion_##T)(job, vlo, vhi);   \
    }

#define KERNELS(T)                                                                                  \
    LINEAR(T, , )                                                                                   \
    LINEAR(T, _avx2, AVX2_TARGET)                                                                   \
    LINEAR(T, _avx512, AVX512_TARGET)                                                                   \
    LINEAR_SHARE(T)                                                                                 \
    DUAL_QUATERNION(T, , )                                                                          \
    DUAL_QUATERNION(T, _avx2, AVX2_TARGET)                                                          \
    DUAL_QUATERNION(T, _avx512, AVX512_TARGET)                                                          \
    DUAL_QUATERNION_SHARE(T)                                                                        \
    PREPARE_JOINTS(T)                                                                               \
    COR_VERTICES(T, , , 32)                                                                             \
    COR_VERTICES(T, _avx2, AVX2_TARGET, 32)                                                             \
    COR_VERTICES(T, _avx512, AVX512_TARGET, 64)                                                             \
    CENTER_OF_ROTATION(T)                                                                           \
    RIGID_DUAL_QUATERNION(T, , )                                                                    \
    RIGID_DUAL_QUATERNION(T, _avx2, AVX2_TARGET)                                                    \
    RIGID_DUAL_QUATERNION(T, _avx512, AVX512_TARGET)                                                    \
    RIGID_DUAL_QUATERNION_CALL(T)

KERNELS(float)
KERNELS(double)

/* A kernel that prepares its own joint data (CoR, rigid DQS): prepare_joints into job->m and
 * job->aligned, then ``share`` over the vertices. -1 when done; -2 when a quaternion is to be
 * computed and a joint is not a rotation (nothing written); -3 when out of memory. */
static Py_ssize_t prepared_call(const Influences *in, const Joints *jd, Job *job, ShareFn share, int threads,
                                int is_double)
{
    const Py_ssize_t J = in->joints, F = in->frames, item = is_double ? sizeof(double) : sizeof(float);
    const Py_ssize_t rows = J * JOINT_ROWS(jd->width) * BLOCKS(F) * FB;
    char *m = malloc((size_t)(item * (rows + jd->count * PAIR_ROWS(jd->width) * BLOCKS(F) * FB)) + 1);
    double *rot = malloc(sizeof(double) * (size_t)(J * jd->width * F) + 1);
    Py_ssize_t status = -3;
    if (m != NULL && rot != NULL) {
        char *aligned = m + item * rows;
        status = -2;
        if (is_double ? prepare_joints_double(jd, J, F, (double *)m, (double *)aligned, rot)
                      : prepare_joints_float(jd, J, F, (float *)m, (float *)aligned, rot)) {
            job->pair = jd->pair, job->m = m, job->aligned = aligned;
            parallel_tiles(share, job, in, threads);
            status = -1;
        }
    }
    free(m);
    free(rot);
    return status;
}

/* ----- Python entry points ----------------------------------------------------------------- */

#define INFLUENCE_ARGS "OOOOnnn"

static PyObject *py_linear(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *start, *joint, *weight, *pivot, *mats, *points, *out;
    Py_ssize_t vertices, joints, frames;
    int translate, per_frame, is_double, normalize, threads = 1;
    if (!PyArg_ParseTuple(args, INFLUENCE_ARGS "OpOpOpp|i", &start, &joint, &weight, &pivot, &vertices, &joints,
                          &frames, &mats, &translate, &points, &per_frame, &out, &is_double, &normalize, &threads))
        return NULL;
    Buffers b = {.count = 0};
    Influences in;
    const Py_ssize_t item = is_double ? sizeof(double) : sizeof(float);
    int ok = take_influences(&b, &in, start, joint, weight, pivot, vertices, joints, frames, item);
    const Py_ssize_t entries = translate ? 12 : 9;
    Py_ssize_t pstride = 0, ostride = 0;
    const void *m = ok ? take(&b, mats, 0, frames * joints * entries * item, "mats", 0, &ok) : NULL;
    const void *p = ok ? take_vertices(&b, points, 0, &in, per_frame, item, "points", 0, &ok, &pstride) : NULL;
    void *o = ok ? take_vertices(&b, out, 1, &in, 1, item, "out", 0, &ok, &ostride) : NULL;
    if (!ok) {
        release(&b);
        return NULL;
    }
    Job job = {.in = &in, .m = m, .translate = translate, .p = p, .pstride = pstride, .out = o,
               .normalize = normalize};
    Py_BEGIN_ALLOW_THREADS
    parallel_tiles(is_double ? linear_share_double : linear_share_float, &job, &in, threads);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

/* The per-vertex buffers of a blending kernel: points, normals (or NULL), outputs. */
typedef struct {
    const void *p, *n;
    void *o, *on;
    Py_ssize_t pstride, nstride;
} Vertices;

/* Everything a blending kernel's entry point holds: buffers, influences, vertices, the type. */
typedef struct {
    Buffers b;
    Influences in;
    Vertices x;
    Py_ssize_t item;
    int is_double;
} Blend;

/* A kernel-specific buffer after the shared arguments: ``entries`` values per unit of ``per``
 * ('j': joint and frame, 'v': vertex, 'e': influence, 'n': any number of units, counted into
 * ``units``), each ``item`` bytes (0: the points' type); None allowed when ``optional``. */
typedef struct {
    Py_ssize_t entries;
    char per;
    Py_ssize_t item;
    const char *name;
    int optional;
} Extra;

/* Parses the arguments the blending kernels (DQS, CoR) share, (start, joint, weight, pivot, V,
 * J, F, points, per_frame_points, normals, per_frame_normals, out, out_n, is_double), then one
 * buffer per ``extra`` into ``data``; takes every buffer (influences with their pivots, points,
 * optional normals, outputs: out_n required with normals). Arguments after the buffers are
 * left to the caller. Returns 0 with an exception set. */
#define BLEND_ARGS 14

static int take_blend_inputs(PyObject *args, const Extra *extra, Py_ssize_t count, Py_ssize_t tail, Blend *k,
                             const void **data, Py_ssize_t *units)
{
    PyObject *start, *joint, *weight, *pivot, *points, *normals, *out, *out_n;
    Py_ssize_t vertices, joints, frames, ostride = 0;
    int per_frame_points, per_frame_normals;
    if (PyTuple_GET_SIZE(args) != BLEND_ARGS + count + tail) {
        PyErr_Format(PyExc_TypeError, "_skin: expected %zd arguments", BLEND_ARGS + count + tail);
        return 0;
    }
    PyObject *head = PyTuple_GetSlice(args, 0, BLEND_ARGS);
    if (head == NULL) return 0;
    int ok = PyArg_ParseTuple(head, INFLUENCE_ARGS "OpOpOOp", &start, &joint, &weight, &pivot, &vertices, &joints,
                              &frames, &points, &per_frame_points, &normals, &per_frame_normals, &out, &out_n,
                              &k->is_double);
    Py_DECREF(head);  /* the objects stay alive: ``args`` holds them */
    if (!ok) return 0;
    const Py_ssize_t item = k->item = k->is_double ? sizeof(double) : sizeof(float);
    Influences *in = &k->in;
    Vertices *x = &k->x;
    ok = take_influences(&k->b, in, start, joint, weight, pivot, vertices, joints, frames, item);
    if (ok && in->pivot == NULL) {
        PyErr_SetString(PyExc_ValueError, "_skin: blending needs the pivot joints");
        return 0;
    }
    x->p = ok ? take_vertices(&k->b, points, 0, in, per_frame_points, item, "points", 0, &ok, &x->pstride) : NULL;
    x->n = ok ? take_vertices(&k->b, normals, 0, in, per_frame_normals, item, "normals", 1, &ok, &x->nstride) : NULL;
    x->o = ok ? take_vertices(&k->b, out, 1, in, 1, item, "out", 0, &ok, &ostride) : NULL;
    x->on = ok ? take_vertices(&k->b, out_n, 1, in, 1, item, "out_n", x->n == NULL, &ok, &ostride) : NULL;
    if (ok && x->n == NULL) x->on = NULL;
    for (Py_ssize_t i = 0; ok && i < count; i++) {
        const Extra *xi = &extra[i];
        PyObject *obj = PyTuple_GET_ITEM(args, BLEND_ARGS + i);
        const Py_ssize_t bytes = (xi->item ? xi->item : item) * xi->entries;
        Py_ssize_t size = xi->per == 'j' ? frames * joints : xi->per == 'v' ? vertices : in->start[vertices];
        if (xi->per == 'n') { /* the count is the buffer's */
            Py_buffer view;
            if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS) < 0) return 0;
            size = view.len / bytes;
            PyBuffer_Release(&view);
            if (size > PY_SSIZE_T_MAX / 128 / (frames + 1)) {
                PyErr_Format(PyExc_ValueError, "_skin: %s too large", xi->name);
                return 0;
            }
            units[i] = size;
        }
        data[i] = take(&k->b, obj, 0, size * bytes, xi->name, xi->optional, &ok);
    }
    return ok;
}

/* dual_quaternion(<shared>, dq, rigid, stretch or None) -> False if a blended stretch is singular. */
static PyObject *py_dual_quaternion(PyObject *self, PyObject *args)
{
    (void)self;
    static const Extra extra[] = {{8, 'j', 0, "dq", 0}, {12, 'j', 0, "rigid", 0}, {9, 'j', 0, "stretch", 1}};
    const void *d[3];
    Py_ssize_t units[3];
    Blend k = {.b = {.count = 0}};
    int threads = 1;
    if (!take_blend_inputs(args, extra, 3, 1, &k, d, units) ||
        (threads = (int)PyLong_AsLong(PyTuple_GET_ITEM(args, PyTuple_GET_SIZE(args) - 1)), PyErr_Occurred())) {
        release(&k.b);
        return NULL;
    }
    Job job = {.in = &k.in, .dq = d[0], .m = d[1], .stretch = d[2], .p = k.x.p, .pstride = k.x.pstride, .n = k.x.n,
               .nstride = k.x.nstride, .out = k.x.o, .out_n = k.x.on};
    for (int i = 0; i < MAX_THREADS; i++) job.regular[i] = 1;
    int regular = 1;
    Py_BEGIN_ALLOW_THREADS
    parallel_tiles(k.is_double ? dual_quaternion_share_double : dual_quaternion_share_float, &job, &k.in, threads);
    for (int i = 0; i < MAX_THREADS; i++) regular &= job.regular[i];
    Py_END_ALLOW_THREADS
    release(&k.b);
    return PyBool_FromLong(regular);
}

/* The tail of a call's arguments: an int at ``from_end`` from the end (the thread count). */
static int int_argument(PyObject *args, Py_ssize_t from_end, int *ok)
{
    const long value = *ok ? PyLong_AsLong(PyTuple_GET_ITEM(args, PyTuple_GET_SIZE(args) - from_end)) : 0;
    if (*ok && PyErr_Occurred()) *ok = 0;
    return value > INT_MAX ? INT_MAX : value < INT_MIN ? INT_MIN : (int)value;
}

/* The arguments of a kernel that prepares its joints: the shared ones (take_blend_inputs), then
 * ``count`` buffers starting with xforms, quats or None, pair, pairs (into ``data``), then ``tail``
 * values ending with tolerance and threads; the pairs checked. Returns 0 with an exception set. */
static int take_joint_inputs(PyObject *args, const Extra *extra, Py_ssize_t count, Py_ssize_t tail, Blend *k,
                             const void **data, Joints *joints, int width, int *threads)
{
    Py_ssize_t units[8] = {0};
    int ok = take_blend_inputs(args, extra, count, tail, k, data, units);
    const double tolerance = ok ? PyFloat_AsDouble(PyTuple_GET_ITEM(args, PyTuple_GET_SIZE(args) - 2)) : 0;
    if (ok && PyErr_Occurred()) ok = 0;
    *threads = int_argument(args, 1, &ok);
    *joints = (Joints){.xforms = data[0], .quats = data[1], .pair = data[2], .pairs = data[3], .count = units[3],
                       .tolerance = tolerance, .width = width};
    return ok && check_pairs(&k->in, joints);
}

/* The end of a joint-preparing kernel's call: its buffers released, its status (-3: no memory). */
static PyObject *status_result(Blend *k, Py_ssize_t status)
{
    release(&k->b);
    if (status == -3) return PyErr_NoMemory();
    return PyLong_FromSsize_t(status);
}

#define JOINT_EXTRAS                                                                                \
    {16, 'j', sizeof(double), "xforms", 0}, {4, 'j', sizeof(double), "quats", 1},                   \
    {1, 'e', sizeof(int32_t), "pair", 0}, {2, 'n', sizeof(int32_t), "pairs", 0}

/* The CoR kernel's per-call center data (V, 3) each, in the points' type: the centers, and
 * with bind-pose points (``pstride`` 0) the offsets v - p* (each vertex and frame block read
 * them converted, instead of converting and subtracting anew), the centers checked in the same
 * pass. NULL with ``*bad`` the first vertex whose center is neither finite nor all NaN, or
 * with ``*bad`` -1 without memory. */
#define COR_CENTERS(T)                                                                              \
    static T *cor_centers_##T(const double *centers, const T *p, Py_ssize_t pstride, Py_ssize_t vertices, \
                              Py_ssize_t *bad)                                                      \
    {                                                                                               \
        T *c = malloc(sizeof(T) * (size_t)(6 * vertices) + 1);                                      \
        *bad = -1;                                                                                  \
        if (c == NULL) return NULL;                                                                 \
        T *o = c + 3 * vertices;                                                                    \
        for (Py_ssize_t v = 0; v < vertices; v++) {                                                 \
            if (bad_center(centers + 3 * v)) {                                                      \
                *bad = v;                                                                           \
                free(c);                                                                            \
                return NULL;                                                                        \
            }                                                                                       \
            for (Py_ssize_t k = 3 * v; k < 3 * v + 3; k++) {                                        \
                c[k] = (T)centers[k];                                                               \
                o[k] = pstride == 0 ? p[k] - c[k] : 0;                                              \
            }                                                                                       \
        }                                                                                           \
        return c;                                                                                   \
    }
COR_CENTERS(float)
COR_CENTERS(double)

/* center_of_rotation(<shared>, xforms, quats or None, pair, pairs, normal_mats (None without
 * normals), centers, slot or None, slots, tolerance, threads) -> -1 when done; -2 when quats is
 * None and a joint is not a rotation within ``tolerance`` (the caller passes the polar
 * rotations' quaternions); v >= 0 when vertex v's center is neither finite nor all NaN (nothing
 * is written in either case). ``slot`` (V,) int32: the group cache slot of each vertex's weight
 * row in [0, slots), or -1 (any value is safe: the kernel shares only rows it finds equal). */
static PyObject *py_center_of_rotation(PyObject *self, PyObject *args)
{
    (void)self;
    static const Extra extra[] = {JOINT_EXTRAS, {9, 'j', 0, "normal_mats", 1}, {3, 'v', sizeof(double), "centers", 0},
                                  {1, 'v', sizeof(int32_t), "slot", 1}};
    const void *d[7];
    Blend k = {.b = {.count = 0}};
    Joints joints;
    int threads = 1;
    int ok = take_joint_inputs(args, extra, 7, 3, &k, d, &joints, 4, &threads);
    const int slots = int_argument(args, 3, &ok);
    if (ok && k.x.n != NULL && d[4] == NULL) {
        PyErr_SetString(PyExc_ValueError, "_skin: normals need normal_mats");
        ok = 0;
    }
    if (!ok) {
        release(&k.b);
        return NULL;
    }
    Job job = {.in = &k.in, .normal_m = d[4], .centers = d[5], .slot = d[6], .slots = slots, .p = k.x.p,
               .pstride = k.x.pstride, .n = k.x.n, .nstride = k.x.nstride, .out = k.x.o, .out_n = k.x.on};
    Py_ssize_t status;
    Py_BEGIN_ALLOW_THREADS
    const Py_ssize_t V = k.in.vertices;
    Py_ssize_t bad;
    void *center = k.is_double ? (void *)cor_centers_double(d[5], k.x.p, k.x.pstride, V, &bad)
                               : (void *)cor_centers_float(d[5], k.x.p, k.x.pstride, V, &bad);
    if (center == NULL) {
        status = bad >= 0 ? bad : -3;
    } else {
        job.center = center, job.offset = (char *)center + 3 * V * k.item;
        status = prepared_call(&k.in, &joints, &job, k.is_double ? cor_share_double : cor_share_float, threads,
                               k.is_double);
    }
    free(center);
    Py_END_ALLOW_THREADS
    return status_result(&k, status);
}

/* rigid_dual_quaternion(<shared>, xforms, None, pair, pairs, tolerance, threads) -> -1 when done,
 * -2 when a joint is not a rotation within ``tolerance`` (nothing written: the caller prepares
 * the stretch and calls dual_quaternion). */
static PyObject *py_rigid_dual_quaternion(PyObject *self, PyObject *args)
{
    (void)self;
    static const Extra extra[] = {JOINT_EXTRAS};
    const void *d[4];
    Blend k = {.b = {.count = 0}};
    Joints joints;
    int threads = 1;
    if (!take_joint_inputs(args, extra, 4, 2, &k, d, &joints, 8, &threads) ||
        (joints.quats != NULL && (PyErr_SetString(PyExc_ValueError, "_skin: rigid DQS makes its own quaternions"), 1))) {
        release(&k.b);
        return NULL;
    }
    Job job = {.in = &k.in, .p = k.x.p, .pstride = k.x.pstride, .n = k.x.n, .nstride = k.x.nstride, .out = k.x.o,
               .out_n = k.x.on};
    Py_ssize_t status;
    Py_BEGIN_ALLOW_THREADS
    status = prepared_call(&k.in, &joints, &job,
                           k.is_double ? rigid_dual_quaternion_share_double : rigid_dual_quaternion_share_float,
                           threads, k.is_double);
    Py_END_ALLOW_THREADS
    return status_result(&k, status);
}

/* simd([name]) -> the kernels' instruction set, "baseline", "avx2" or "avx512"; with a name,
 * switches to it first (ValueError for one this CPU lacks). For tests: all give the same bits. */
static int cpu_has(int level)
{
    return level == BASELINE || (level == AVX2 && __builtin_cpu_supports("avx2")) ||
           (level == AVX512 && __builtin_cpu_supports("avx2") && __builtin_cpu_supports("avx512f") &&
            __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512bw") &&
            __builtin_cpu_supports("avx512vl"));
}

static PyObject *py_simd(PyObject *self, PyObject *args)
{
    (void)self;
    const char *name = NULL;
    if (!PyArg_ParseTuple(args, "|s", &name)) return NULL;
    if (name != NULL) {
        int level = BASELINE;
        while (level <= AVX512 && strcmp(name, level_names[level]) != 0) level++;
        if (level > AVX512) {
            PyErr_Format(PyExc_ValueError, "_skin: unknown instruction set %s (expected baseline, avx2 or avx512)",
                         name);
            return NULL;
        }
        if (!cpu_has(level)) {
            PyErr_Format(PyExc_ValueError, "_skin: this CPU has no %s", name);
            return NULL;
        }
        simd_level = level;
    }
    return PyUnicode_FromString(level_names[simd_level]);
}

static PyMethodDef methods[] = {
    {"linear", py_linear, METH_VARARGS,
     "linear(start, joint, weight, pivot, V, J, F, mats, translate, points, per_frame, out, is_double, "
     "normalize[, threads]): LBS of points (4x4 mats) or normals (3x3)"},
    {"dual_quaternion", py_dual_quaternion, METH_VARARGS,
     "dual_quaternion(start, joint, weight, pivot, V, J, F, points, per_frame, normals, per_frame_normals, out, "
     "out_n, is_double, dq, rigid, stretch, threads) -> False if a blended stretch is singular"},
    {"center_of_rotation", py_center_of_rotation, METH_VARARGS,
     "center_of_rotation(start, joint, weight, pivot, V, J, F, points, per_frame, normals, per_frame_normals, "
     "out, out_n, is_double, mats, quats, pair, pairs, normal_mats, centers, slot, slots, tolerance, threads)"},
    {"rigid_dual_quaternion", py_rigid_dual_quaternion, METH_VARARGS,
     "rigid_dual_quaternion(start, joint, weight, pivot, V, J, F, points, per_frame, normals, per_frame_normals, "
     "out, out_n, is_double, mats, None, pair, pairs, tolerance, threads) -> -1, or -2 if a joint is not a rotation"},
    {"simd", py_simd, METH_VARARGS, "simd([name]) -> 'baseline', 'avx2' or 'avx512' (switched to name first)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, .m_name = "_skin", .m_size = -1, .m_methods = methods};

PyMODINIT_FUNC PyInit__skin(void)
{
    __builtin_cpu_init();
    simd_level = cpu_has(AVX512) ? AVX512 : cpu_has(AVX2) ? AVX2 : BASELINE;
    return PyModule_Create(&module);
}

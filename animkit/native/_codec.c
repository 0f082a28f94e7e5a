/* Kernels of the .akc codec (animkit.cache): spatial/temporal/rigid prediction over
 * whole groups, byte planes and dequantization, each one pass in C instead of one NumPy pass
 * per traversal level.
 *
 * Every kernel does the arithmetic of its NumPy twin in animkit/cache (the reference, kept as
 * the fallback) so that both are bit-equal, and data_formats/akc.md is the normative definition
 * of both. Integer arithmetic wraps modulo 2^64 as NumPy's int64 does (only a hostile file gets
 * there, and then both paths compute the same garbage and reject it by range); it is done on
 * unsigned types, so there is no undefined behaviour. The rigid predictor's binary64 operations
 * are written in the spec's order; the build disables FMA contraction (-ffp-contract=off), and
 * sqrt and rint are correctly rounded IEEE operations.
 *
 * Index arrays are never trusted: a predictor list entry must name an earlier rank, CSR offsets
 * must be monotone and inside the list, a face index must be in 0..V-1; a violation raises
 * ValueError before anything is read out of bounds. Loops run without the GIL.
 *
 * Threads (decode_group, rigid_predict_all): a group's frames are split between threads after
 * the keyframe pass (akc.md §Rigid motion: frame t's prediction reads only frame t), so each
 * thread runs every level for its frames; in the decoder the only synchronisation before the
 * join is on the ranks' anchors (coefficients, E_0), which the thread holding frame 0 computes
 * and the others wait for (rigid_split). A rigid group decoded on one thread can hand the
 * later frames of its remaining ranks to a thread that becomes free (late frame stealing, the
 * Steal slot), on the same anchors. Every value is computed by the same operations whichever
 * thread computes it, so the result does not depend on the thread count or on the split.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <sched.h>
#include <stdatomic.h>
#include <string.h>

#include "parallel.h"

typedef int64_t i64;
typedef uint64_t u64;
typedef int32_t i32;
_Static_assert(sizeof(double) == sizeof(i64), "the rigid decoder shares one work buffer");

static inline i64 wadd(i64 a, i64 b) { return (i64)((u64)a + (u64)b); }
static inline i64 wsub(i64 a, i64 b) { return (i64)((u64)a - (u64)b); }

/* floor(a / b) for b > 0. */
static inline i64 floordiv(i64 a, i64 b)
{
    i64 q = a / b;
    if (a % b != 0 && a < 0) q--;
    return q;
}

/* predict.rounded_mean: floor((2 total + count) / (2 count)), count >= 1. */
static inline i64 rounded_mean(i64 total, i64 count)
{
    return floordiv(wadd(wadd(total, total), count), 2 * count);
}

/* predict._Means, the spatial modes' mean: counts 1 and 2 by the same shortcut as NumPy. */
static inline i64 spatial_mean(i64 total, i64 count)
{
    if (count == 1) return total;
    if (count == 2) return floordiv(wadd(total, 1), 2);
    return rounded_mean(total, count);
}

/* ---------------------------------------------------------------------------------------------
 * Predictor lists (CSR by rank) and their validation.
 */
typedef struct {
    Py_ssize_t V;
    const i64 *nptr, *nother;        /* neighbours of earlier levels: nother[nptr[r]..nptr[r+1]] */
    const i64 *pptr, *pa, *pb, *pc;  /* complete parallelograms (a, b, c) of rank r */
} Lists;

/* Offsets monotone from 0 to the list length; every entry an earlier rank. */
static int check_lists(const Lists *L, Py_ssize_t nlen, Py_ssize_t plen)
{
    if (L->nptr[0] != 0 || L->pptr[0] != 0 || L->nptr[L->V] != nlen || L->pptr[L->V] != plen) return 0;
    for (Py_ssize_t r = 0; r < L->V; r++) {
        if (L->nptr[r + 1] < L->nptr[r] || L->pptr[r + 1] < L->pptr[r]) return 0;
        for (i64 e = L->nptr[r]; e < L->nptr[r + 1]; e++)
            if (L->nother[e] < 0 || L->nother[e] >= r) return 0;
        for (i64 e = L->pptr[r]; e < L->pptr[r + 1]; e++)
            if (L->pa[e] < 0 || L->pa[e] >= r || L->pb[e] < 0 || L->pb[e] >= r || L->pc[e] < 0 || L->pc[e] >= r)
                return 0;
    }
    return 1;
}

/* ---------------------------------------------------------------------------------------------
 * Residuals from byte planes (akc.md §Residual coding, §Group decoding): per axis, P planes of
 * N = n*V values; value i of the stream is the keyframe residual of rank i for i < V, and the
 * motion residual of rank r, frame t >= 1, at V + r*(n-1) + t-1 (vertex-major motion).
 */
typedef struct {
    const unsigned char *raw;
    int P;
    Py_ssize_t N, V, n;
} Planes;

static inline i64 unzigzag(u64 z) { return (i64)(z >> 1) ^ -(i64)(z & 1); }

#if defined(__GNUC__)
#define ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define ALWAYS_INLINE inline
#endif

/* Zigzagged value i of a stream part whose P planes are N bytes apart. */
static ALWAYS_INLINE u64 plane_z(const unsigned char *p, Py_ssize_t N, int P, Py_ssize_t i)
{
    u64 z = p[i];
    if (P > 1) z |= (u64)p[N + i] << 8;
    if (P > 2) z |= (u64)p[2 * N + i] << 16;
    if (P > 3) z |= (u64)p[3 * N + i] << 24;
    return z;
}

/* count consecutive stream values from index i of an axis into dst[0], dst[3], dst[6], ... */
static inline void plane_values(const Planes *s, int axis, Py_ssize_t i, Py_ssize_t count, i64 *dst)
{
    const Py_ssize_t N = s->N;
    const unsigned char *p = s->raw + (Py_ssize_t)axis * s->P * N + i;
    switch (s->P) {  /* one loop per plane count, so each is a plain unrolled gather */
    case 1:
        for (Py_ssize_t j = 0; j < count; j++) dst[3 * j] = unzigzag(plane_z(p, N, 1, j));
        break;
    case 2:
        for (Py_ssize_t j = 0; j < count; j++) dst[3 * j] = unzigzag(plane_z(p, N, 2, j));
        break;
    case 3:
        for (Py_ssize_t j = 0; j < count; j++) dst[3 * j] = unzigzag(plane_z(p, N, 3, j));
        break;
    default:
        for (Py_ssize_t j = 0; j < count; j++) dst[3 * j] = unzigzag(plane_z(p, N, 4, j));
    }
}

/* Residuals of rank r, frames t0..t1-1, into dst[(t - t0)*3 + axis]. */
static void plane_row(const Planes *s, Py_ssize_t r, Py_ssize_t t0, Py_ssize_t t1, i64 *dst)
{
    for (int a = 0; a < 3; a++) {
        Py_ssize_t t = t0;
        if (t == 0) {
            plane_values(s, a, r, 1, dst + a);
            t = 1;
        }
        if (t < t1) plane_values(s, a, s->V + r * (s->n - 1) + t - 1, t1 - t, dst + (t - t0) * 3 + a);
    }
}

/* ---------------------------------------------------------------------------------------------
 * Spatial modes (akc.md §Spatial modes) over rank-major values z (V, n, D): row r holds the n*D
 * values of rank r. Frame 0 uses key[axis], frames 1.. use motion[axis]. Only frames t0..t1-1
 * are touched. Decoding (sign +1, out == in): out[r] = residual[r] + the prediction from the
 * earlier, already reconstructed rows, the residuals taken from ``planes`` when it is given
 * (D = 3), else from out itself; encoding (sign -1): out[r] = in[r] - the prediction from in.
 */
static void spatial_pass(const i64 *in, i64 *out, const Planes *planes, const Lists *L, Py_ssize_t n, int D,
                         const int *key, const int *motion, Py_ssize_t t0, Py_ssize_t t1, int sign, i64 *acc_p,
                         i64 *acc_n)
{
    const Py_ssize_t row = n * D, width = (t1 - t0) * D;
    /* Which modes frames t0..t1-1 use: frame 0 the key modes, the others the motion modes. */
    int uses_par = 0, uses_avg = 0;
    for (int a = 0; a < D; a++) {
        const int modes[2] = {t0 == 0 ? key[a] : motion[a], t1 > 1 ? motion[a] : key[a]};
        for (int k = 0; k < 2; k++) {
            uses_par |= modes[k] == 2;
            uses_avg |= modes[k] == 1;
        }
    }
    for (Py_ssize_t r = 0; r < L->V; r++) {
        const i64 np_ = L->pptr[r + 1] - L->pptr[r], nn = L->nptr[r + 1] - L->nptr[r];
        const i64 *src = in + r * row + t0 * D;
        i64 *dst = out + r * row + t0 * D;
        if (planes) plane_row(planes, r, t0, t1, dst);
        if (np_ == 0 && nn == 0) {  /* a seed: predicted 0 in every mode */
            if (dst != src) memcpy(dst, src, width * sizeof(i64));
            continue;
        }
        if (uses_par && np_ > 0) {
            memset(acc_p, 0, width * sizeof(i64));
            for (i64 e = L->pptr[r]; e < L->pptr[r + 1]; e++) {
                const i64 *ya = in + L->pa[e] * row + t0 * D, *yb = in + L->pb[e] * row + t0 * D,
                          *yc = in + L->pc[e] * row + t0 * D;
                for (Py_ssize_t j = 0; j < width; j++) acc_p[j] = wadd(acc_p[j], wsub(wadd(ya[j], yb[j]), yc[j]));
            }
        }
        /* The average: its own mode, and the parallelogram mode's fallback when P(v) is empty. */
        if (nn > 0 && (uses_avg || (uses_par && np_ == 0))) {
            memset(acc_n, 0, width * sizeof(i64));
            for (i64 e = L->nptr[r]; e < L->nptr[r + 1]; e++) {
                const i64 *yo = in + L->nother[e] * row + t0 * D;
                for (Py_ssize_t j = 0; j < width; j++) acc_n[j] = wadd(acc_n[j], yo[j]);
            }
        }
        for (Py_ssize_t t = t0; t < t1; t++) {
            const int *modes = t == 0 ? key : motion;
            for (int a = 0; a < D; a++) {
                const Py_ssize_t j = (t - t0) * D + a;
                i64 pred = 0;
                if (modes[a] == 2 && np_ > 0)
                    pred = spatial_mean(acc_p[j], np_);
                else if ((modes[a] == 1 || modes[a] == 2) && nn > 0)
                    pred = spatial_mean(acc_n[j], nn);
                dst[j] = sign > 0 ? wadd(src[j], pred) : wsub(src[j], pred);
            }
        }
    }
}

/* ---------------------------------------------------------------------------------------------
 * Rigid motion (akc.md §Rigid motion), on rank-major frames x (V, n, 3).
 */
#define RIGID_CLAMP 16777216.0 /* 2^24 */
#define TWO_52 4503599627370496.0
#define EXACT_INT ((i64)1 << 53)

typedef struct {
    double *coef;        /* (E, 3) alpha, beta, gamma */
    unsigned char *usable;
    i64 *count;          /* usable triangles per rank */
} Rigid;

static inline void cross3(const double *u, const double *v, double *m)
{
    m[0] = u[1] * v[2] - u[2] * v[1];
    m[1] = u[2] * v[0] - u[0] * v[2];
    m[2] = u[0] * v[1] - u[1] * v[0];
}

static inline double dot3(const double *u, const double *v) { return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]; }

/* The rigid kernels read frames as binary64 grid indices (exact below 2^53, converted once per
 * value instead of once per use; the spec converts before any arithmetic, too), laid out rank by
 * rank and axis by axis: X(r, a, t) = x[(3 r + a) n + t], so one coordinate of a triangle corner
 * in consecutive frames is contiguous and the per-frame loops below run two frames at a time. */
#define XAT(x, n, r, a) ((x) + (3 * (Py_ssize_t)(r) + (a)) * (n))

/* Coefficients of ranks r0..r1-1 from the keyframe (frame 0 of x), as
 * predict.RigidMotion.__init__; each rank's depend on the keyframe alone. */
static void rigid_coefficients(const double *x, Py_ssize_t n, const Lists *L, Rigid *R, Py_ssize_t r0, Py_ssize_t r1)
{
    for (Py_ssize_t r = r0; r < r1; r++) {
        R->count[r] = 0;
        for (i64 e = L->pptr[r]; e < L->pptr[r + 1]; e++) {
            double pv[3], pa[3], e1[3], e2[3], m[3], e3[3], d[3], c23[3], tmp[3];
            for (int i = 0; i < 3; i++) {
                pa[i] = XAT(x, n, L->pa[e], i)[0];
                e1[i] = XAT(x, n, L->pb[e], i)[0] - pa[i];
                e2[i] = XAT(x, n, L->pc[e], i)[0] - pa[i];
                pv[i] = XAT(x, n, r, i)[0];
            }
            cross3(e1, e2, m);
            const double length = sqrt(sqrt(dot3(m, m)));
            const int ok = length > 0;
            const double divisor = ok ? length : 1.0;
            for (int i = 0; i < 3; i++) {
                e3[i] = m[i] / divisor;
                d[i] = pv[i] - pa[i];
            }
            cross3(e2, e3, c23);
            const double det = ok ? dot3(e1, c23) : 1.0;
            double *c = R->coef + 3 * e;
            c[0] = dot3(d, c23) / det;
            cross3(d, e3, tmp);
            c[1] = dot3(e1, tmp) / det;
            cross3(e2, d, tmp);
            c[2] = dot3(e1, tmp) / det;
            R->usable[e] = (unsigned char)ok;
            R->count[r] += ok;
        }
    }
}

/* clamp(roundeven(p), -2^24, 2^24). Clamping first gives the same value and keeps |p| < 2^52,
 * where adding and removing 2^52 (with p's sign) rounds to the nearest integer, ties to even,
 * in IEEE arithmetic: no libm call. A NaN (impossible: the operands are integers below 2^64, so
 * nothing overflows) would clamp to -2^24. */
static inline double to_grid(double p)
{
    p = p > -RIGID_CLAMP ? p : -RIGID_CLAMP;
    p = p < RIGID_CLAMP ? p : RIGID_CLAMP;
    const double big = copysign(TWO_52, p);
    return (p + big) - big;
}

/* One frame of one triangle (a, b, c): the spec's operations in its order, the rounded and
 * clamped prediction added to total[0], total[w], total[2 w] (x, y, z). */
static inline void rigid_point(const double *const xa[3], const double *const xb[3], const double *const xc[3],
                               const double *c, Py_ssize_t t, Py_ssize_t w, double *total)
{
    double pa[3], e1[3], e2[3];
    for (int i = 0; i < 3; i++) {
        pa[i] = xa[i][t];
        e1[i] = xb[i][t] - pa[i];
        e2[i] = xc[i][t] - pa[i];
    }
    const double m0 = e1[1] * e2[2] - e1[2] * e2[1];
    const double m1 = e1[2] * e2[0] - e1[0] * e2[2];
    const double m2 = e1[0] * e2[1] - e1[1] * e2[0];
    double l = m0 * m0;
    l += m1 * m1;
    l += m2 * m2;
    /* m.m is an integer, so the root is 0 or >= 1 (NumPy: maximum(length, 1)) */
    l = sqrt(sqrt(l));
    l = l < 1.0 ? 1.0 : l;
    const double m[3] = {m0, m1, m2};
    for (int i = 0; i < 3; i++) {
        double p = c[0] * e1[i] + pa[i];
        p += c[1] * e2[i];
        p += c[2] * (m[i] / l);
        total[i * w] += to_grid(p);
    }
}

#if defined(__GNUC__) && defined(__SSE2__) && !defined(__clang__)
/* Two frames per step with SSE2 (every x86-64 CPU): GCC's vector extensions for the arithmetic
 * and its SSE2 builtins for the square root, min and max, so no errno check (which keeps GCC
 * from vectorizing sqrt() at -fmath-errno) is in the way. Each lane does exactly the IEEE
 * operations of rigid_point: sqrtpd is correctly rounded like sqrt(), and maxpd(p, b) /
 * minpd(p, b) are p > b ? p : b / p < b ? p : b lane by lane, as to_grid writes them. */
#define RIGID_SIMD 1
typedef double v2d __attribute__((vector_size(16)));
typedef long long v2i __attribute__((vector_size(16)));
typedef float v4f __attribute__((vector_size(16)));

static inline v2d v2_load(const double *p)
{
    v2d v;
    memcpy(&v, p, sizeof(v));
    return v;
}

static inline void v2_add_store(double *p, v2d v)
{
    v2d old;
    memcpy(&old, p, sizeof(old));
    old += v;
    memcpy(p, &old, sizeof(old));
}

static inline v2d v2_to_grid(v2d p)
{
    const v2d lo = {-RIGID_CLAMP, -RIGID_CLAMP}, hi = {RIGID_CLAMP, RIGID_CLAMP}, two52 = {TWO_52, TWO_52};
    const v2i sign = {INT64_MIN, INT64_MIN};
    p = __builtin_ia32_maxpd(p, lo);
    p = __builtin_ia32_minpd(p, hi);
    const v2d big = (v2d)(((v2i)p & sign) | (v2i)two52);
    return (p + big) - big;
}
#endif

#ifdef RIGID_SIMD
/* Two frames (lanes) of one triangle: the rounded, clamped predictions p[0..2] (x, y, z) from the
 * corners' coordinates a, b, c (per axis, both frames), the spec's operations in its order. */
static ALWAYS_INLINE void rigid_lanes(const v2d a[3], const v2d b[3], const v2d c[3], const double *coef, v2d p[3])
{
    const v2d alpha = {coef[0], coef[0]}, beta = {coef[1], coef[1]}, gamma = {coef[2], coef[2]}, one = {1.0, 1.0};
    const v2d e1x = b[0] - a[0], e1y = b[1] - a[1], e1z = b[2] - a[2];
    const v2d e2x = c[0] - a[0], e2y = c[1] - a[1], e2z = c[2] - a[2];
    const v2d m0 = e1y * e2z - e1z * e2y;
    const v2d m1 = e1z * e2x - e1x * e2z;
    const v2d m2 = e1x * e2y - e1y * e2x;
    v2d l = m0 * m0;
    l += m1 * m1;
    l += m2 * m2;
    l = __builtin_ia32_sqrtpd(__builtin_ia32_sqrtpd(l));
    l = __builtin_ia32_maxpd(l, one);  /* l < 1 ? 1 : l, l never NaN */
    v2d q = alpha * e1x + a[0];
    q += beta * e2x;
    q += gamma * (m0 / l);
    p[0] = v2_to_grid(q);
    q = alpha * e1y + a[1];
    q += beta * e2y;
    q += gamma * (m1 / l);
    p[1] = v2_to_grid(q);
    q = alpha * e1z + a[2];
    q += beta * e2z;
    q += gamma * (m2 / l);
    p[2] = v2_to_grid(q);
}
#endif

/* Frames 0..w-1 of the triangle whose corner coordinates start at xa[i], xb[i], xc[i] (axis i),
 * accumulated into total (3, w): exact, as long as fewer than 2^29 values of |q| <= 2^24 are
 * summed (rigid_predict flushes long before). */
static void rigid_triangle(const double *const xa[3], const double *const xb[3], const double *const xc[3],
                           const double *c, Py_ssize_t w, double *total)
{
    Py_ssize_t t = 0;
#ifdef RIGID_SIMD
    v2d a[3], b[3], cc[3], p[3];
    for (; t + 2 <= w; t += 2) {
        for (int i = 0; i < 3; i++) {
            a[i] = v2_load(xa[i] + t);
            b[i] = v2_load(xb[i] + t);
            cc[i] = v2_load(xc[i] + t);
        }
        rigid_lanes(a, b, cc, c, p);
        for (int i = 0; i < 3; i++) v2_add_store(total + i * w + t, p[i]);
    }
    if (t < w) {  /* an odd last frame in both lanes: the same operations, one lane kept */
        for (int i = 0; i < 3; i++) {
            a[i] = (v2d){xa[i][t], xa[i][t]};
            b[i] = (v2d){xb[i][t], xb[i][t]};
            cc[i] = (v2d){xc[i][t], xc[i][t]};
        }
        rigid_lanes(a, b, cc, c, p);
        for (int i = 0; i < 3; i++) total[i * w + t] += p[i][0];
        t++;
    }
#endif
    for (; t < w; t++) rigid_point(xa, xb, xc, c, t, w, total + t);
}

/* Triangles summed in doubles before a flush into the integer sums: 2^28 values of |q| <= 2^24
 * stay below 2^53, where binary64 sums of integers are exact. */
#define RIGID_FLUSH ((i64)1 << 28)
/* Up to this many usable triangles the sums stay in binary64 (exact: below 2^35) and only the
 * mean is taken in integers; more go through the flushed integer sums. */
#define RIGID_SMALL ((i64)1 << 10)
/* 1.5 * 2^52: v + MAGIC - MAGIC rounds v to an integer (ties to even) for |v| < 2^51, and an
 * int64 i with |i| < 2^51 is the binary64 whose bits are bits(MAGIC) + i, minus MAGIC. */
#define MAGIC 6755399441055744.0
#define MAGIC_BITS ((i64)0x4338000000000000)

/* Predictions (3, w) of rank r in frames t0..t1-1, axis by axis ([a w + t - t0]), reading
 * those frames of earlier ranks and r's keyframe. With usable triangles they are binary64
 * integers, |p| <= 2^24, in scratch or pred (3 w doubles each), whichever is returned (ipred,
 * 3 w int64, holds the sums of ranks of more than RIGID_SMALL triangles). Without, NULL: they
 * are in ipred, as int64 (wrapping like NumPy on any input; grid indices in the decoder). */
static const double *rigid_predict(const double *x, Py_ssize_t n, const Lists *L, const Rigid *R, Py_ssize_t r,
                                   Py_ssize_t t0, Py_ssize_t t1, double *scratch, double *pred, i64 *ipred)
{
    const Py_ssize_t w = t1 - t0, width = 3 * w;
    const i64 u = R->count[r];
    if (u > 0) {
        memset(scratch, 0, width * sizeof(double));
        if (u > RIGID_SMALL) memset(ipred, 0, width * sizeof(i64));
        i64 summed = 0;
        for (i64 e = L->pptr[r]; e < L->pptr[r + 1]; e++) {
            if (!R->usable[e]) continue;
            const double *xa[3], *xb[3], *xc[3];
            for (int i = 0; i < 3; i++) {
                xa[i] = XAT(x, n, L->pa[e], i) + t0;
                xb[i] = XAT(x, n, L->pb[e], i) + t0;
                xc[i] = XAT(x, n, L->pc[e], i) + t0;
            }
            rigid_triangle(xa, xb, xc, R->coef + 3 * e, w, scratch);
            if (++summed % RIGID_FLUSH == 0 && summed != u) {
                for (Py_ssize_t j = 0; j < width; j++) ipred[j] += (i64)scratch[j];
                memset(scratch, 0, width * sizeof(double));
            }
        }
        /* The mean (predict.rounded_mean); |sums| <= u 2^24, no overflow. */
        if (u == 1) return scratch;
        if (u == 2) {
            /* floor((s + 1) / 2) of the integer s: (s + 1) / 2 is exact, and rounding it minus
             * 1/4 to an integer (never a tie) is its floor. */
            for (Py_ssize_t j = 0; j < width; j++) {
                double h = (scratch[j] + 1.0) * 0.5 - 0.25;
                pred[j] = (h + MAGIC) - MAGIC;
            }
        } else if (u <= RIGID_SMALL) {
            for (Py_ssize_t j = 0; j < width; j++) pred[j] = (double)rounded_mean((i64)scratch[j], u);
        } else {
            for (Py_ssize_t j = 0; j < width; j++) pred[j] = (double)rounded_mean(ipred[j] + (i64)scratch[j], u);
        }
        return pred;
    }
    /* No usable triangle: keyframe plus the earlier neighbours' mean motion since the keyframe. */
    const i64 nn = L->nptr[r + 1] - L->nptr[r];
    for (int i = 0; i < 3; i++) {
        const i64 key = (i64)XAT(x, n, r, i)[0];
        for (Py_ssize_t t = t0; t < t1; t++) {
            i64 total = 0;
            for (i64 e = L->nptr[r]; e < L->nptr[r + 1]; e++) {
                const double *xw = XAT(x, n, L->nother[e], i);
                total = wadd(total, wsub((i64)xw[t], (i64)xw[0]));
            }
            ipred[i * w + t - t0] = nn > 0 ? wadd(key, rounded_mean(total, nn)) : key;
        }
    }
    return NULL;
}

/* ---------------------------------------------------------------------------------------------
 * Threads (parallel.h): contiguous slices of lo..hi, at least one item per thread.
 */
#define MAX_THREADS PARALLEL_MAX_THREADS

/* The thread count used for `count` items: at least 1, at most one item per thread. */
static int threads_for(int threads, Py_ssize_t count)
{
    if (threads > MAX_THREADS) threads = MAX_THREADS;
    if (threads > count) threads = (int)count;
    return threads < 1 ? 1 : threads;
}

static void parallel_for(SliceFn fn, void *ctx, Py_ssize_t lo, Py_ssize_t hi, int threads)
{
    parallel_slices(fn, ctx, lo, hi, threads_for(threads, hi - lo));
}

/* ---------------------------------------------------------------------------------------------
 * Work memory kept from one call to the next. A fresh block of megabytes is mapped anew by the
 * kernel and every page of it faults on first touch: on the shared horse that was about 1800
 * page faults per whole-file decode (the group's work), a fifth of its
 * time. One block is kept for the next call (unless it grew beyond KEEP_BYTES); a call made
 * while it is in use by another thread gets memory of its own.
 */
#define KEEP_BYTES ((size_t)256 << 20)

static pthread_mutex_t work_lock = PTHREAD_MUTEX_INITIALIZER;
static void *work_block = NULL;
static size_t work_size = 0;
static int work_busy = 0;

/* At least `size` bytes (never NULL unless out of memory); give them back with work_give. */
static void *work_take(size_t size)
{
    void *p = NULL;
    size = size > 0 ? size : 1;
    pthread_mutex_lock(&work_lock);
    if (!work_busy) {
        if (work_size < size) {
            free(work_block);
            work_block = malloc(size);
            work_size = work_block ? size : 0;
        }
        if (work_block) {
            work_busy = 1;
            p = work_block;
        }
    }
    pthread_mutex_unlock(&work_lock);
    return p ? p : malloc(size);
}

static void work_give(void *p)
{
    if (!p) return;
    pthread_mutex_lock(&work_lock);
    if (p == work_block) {
        work_busy = 0;
        if (work_size > KEEP_BYTES) {
            free(work_block);
            work_block = NULL;
            work_size = 0;
        }
    } else {
        free(p);
    }
    pthread_mutex_unlock(&work_lock);
}

static int rigid_alloc(Rigid *R, Py_ssize_t V, Py_ssize_t E)
{
    R->coef = malloc((size_t)(E > 0 ? E : 1) * 3 * sizeof(double));
    R->usable = malloc((size_t)(E > 0 ? E : 1));
    R->count = malloc((size_t)V * sizeof(i64));
    return R->coef && R->usable && R->count;
}

static void rigid_free(Rigid *R)
{
    free(R->coef);
    free(R->usable);
    free(R->count);
}

/* ---------------------------------------------------------------------------------------------
 * Python argument plumbing: the predictor lists arrive as six int64 buffers.
 */
typedef struct {
    Py_buffer b[6];
    int held;
} ListBuffers;

static void release_lists(ListBuffers *lb)
{
    for (int i = 0; i < lb->held; i++) PyBuffer_Release(&lb->b[i]);
    lb->held = 0;
}

/* Parse a 6-tuple (nptr, nother, pptr, pa, pb, pc) of int64 buffers into L, validated. */
static int get_lists(PyObject *tuple, Py_ssize_t V, ListBuffers *lb, Lists *L)
{
    lb->held = 0;
    if (!PyTuple_Check(tuple) || PyTuple_GET_SIZE(tuple) != 6) {
        PyErr_SetString(PyExc_ValueError, "predictor lists: expected a tuple of 6 int64 buffers");
        return 0;
    }
    for (int i = 0; i < 6; i++) {
        if (PyObject_GetBuffer(PyTuple_GET_ITEM(tuple, i), &lb->b[i], PyBUF_SIMPLE) < 0) {
            release_lists(lb);
            return 0;
        }
        lb->held++;
        if (lb->b[i].len % sizeof(i64)) goto bad;
    }
    const Py_ssize_t nlen = lb->b[1].len / 8, plen = lb->b[3].len / 8;
    if (lb->b[0].len != (V + 1) * 8 || lb->b[2].len != (V + 1) * 8 || lb->b[4].len / 8 != plen ||
        lb->b[5].len / 8 != plen)
        goto bad;
    L->V = V;
    L->nptr = lb->b[0].buf;
    L->nother = lb->b[1].buf;
    L->pptr = lb->b[2].buf;
    L->pa = lb->b[3].buf;
    L->pb = lb->b[4].buf;
    L->pc = lb->b[5].buf;
    int ok;
    Py_BEGIN_ALLOW_THREADS
    ok = check_lists(L, nlen, plen);
    Py_END_ALLOW_THREADS
    if (ok) return 1;
bad:
    release_lists(lb);
    PyErr_SetString(PyExc_ValueError, "predictor lists: inconsistent lengths, offsets or ranks");
    return 0;
}

static int get_modes(PyObject *seq, int D, int *out, int top, const char *what)
{
    PyObject *fast = PySequence_Fast(seq, what);
    if (!fast) return 0;
    int ok = PySequence_Fast_GET_SIZE(fast) == D;
    for (int a = 0; ok && a < D; a++) {
        long m = PyLong_AsLong(PySequence_Fast_GET_ITEM(fast, a));
        if (m == -1 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return 0;
        }
        ok = m >= 0 && m <= top;
        out[a] = (int)m;
    }
    Py_DECREF(fast);
    if (!ok) PyErr_Format(PyExc_ValueError, "%s: expected %d codes in 0..%d", what, D, top);
    return ok;
}

/* spatial(values, out, lists, n, D, key_modes, motion_modes, decode): every frame of (V, n, D) */
static PyObject *py_spatial(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer in, out;
    PyObject *lists, *key_obj, *motion_obj;
    Py_ssize_t n;
    int D, decode;
    if (!PyArg_ParseTuple(args, "y*w*OniOOp", &in, &out, &lists, &n, &D, &key_obj, &motion_obj, &decode))
        return NULL;
    PyObject *result = NULL;
    ListBuffers lb = {.held = 0};
    Lists L;
    int key[8], motion[8];
    i64 *acc = NULL;
    if (D < 1 || D > 8 || n < 1 || in.len % (n * D * 8) || in.len != out.len) {
        PyErr_SetString(PyExc_ValueError, "spatial: buffers must hold (V, n, D) int64, 1 <= D <= 8");
        goto done;
    }
    if (!get_modes(key_obj, D, key, 2, "spatial key modes") || !get_modes(motion_obj, D, motion, 2, "spatial modes"))
        goto done;
    const Py_ssize_t V = in.len / (n * D * 8);
    if (decode && in.buf != out.buf) {
        PyErr_SetString(PyExc_ValueError, "spatial: decoding works in place (pass the same buffer twice)");
        goto done;
    }
    if (!get_lists(lists, V, &lb, &L)) goto done;
    acc = malloc(2 * (size_t)n * D * sizeof(i64));
    if (!acc) {
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    spatial_pass(in.buf, out.buf, NULL, &L, n, D, key, motion, 0, n, decode ? 1 : -1, acc, acc + n * D);
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    free(acc);
    release_lists(&lb);
    PyBuffer_Release(&in);
    PyBuffer_Release(&out);
    return result;
}

/* The encoder's predictions: every frame of x is known, so frames t0..t1-1 of every rank. */
typedef struct {
    const double *x;
    Py_ssize_t n;
    const Lists *L;
    const Rigid *R;
    i64 *out;         /* (V, n, 3) */
    double *scratch;  /* 6 n per worker: rigid_predict's scratch and pred */
    i64 *pred;        /* 3 n per worker */
} PredictJob;

static void predict_frames(void *ctx, Py_ssize_t t0, Py_ssize_t t1, int worker)
{
    const PredictJob *j = ctx;
    const Py_ssize_t n = j->n, w = t1 - t0;
    i64 *ipred = j->pred + 3 * n * worker;
    double *scratch = j->scratch + 6 * n * worker;
    for (Py_ssize_t r = 0; r < j->L->V; r++) {
        const double *pred = rigid_predict(j->x, n, j->L, j->R, r, t0, t1, scratch, scratch + 3 * n, ipred);
        i64 *dst = j->out + (r * n + t0) * 3;
        for (Py_ssize_t t = 0; t < w; t++)
            for (int a = 0; a < 3; a++) dst[3 * t + a] = pred ? (i64)pred[a * w + t] : ipred[a * w + t];
    }
}

/* rigid_predict_all(x, pred_out, lists, n[, threads]) -> True: predictions of every rank in
 * every frame of x; False (nothing computed) when a value is beyond 2^53, where binary64 is no
 * longer exact. */
static PyObject *py_rigid_predict_all(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer x, out;
    PyObject *lists;
    Py_ssize_t n;
    int threads = 1;
    if (!PyArg_ParseTuple(args, "y*w*On|i", &x, &out, &lists, &n, &threads)) return NULL;
    PyObject *result = NULL;
    ListBuffers lb = {.held = 0};
    Lists L;
    Rigid R = {NULL, NULL, NULL};
    double *xd = NULL, *scratch = NULL;
    i64 *pred = NULL;
    if (n < 1 || x.len % (n * 3 * 8) || x.len != out.len) {
        PyErr_SetString(PyExc_ValueError, "rigid_predict_all: buffers must hold (V, n, 3) int64");
        goto done;
    }
    const Py_ssize_t V = x.len / (n * 24);
    if (!get_lists(lists, V, &lb, &L)) goto done;
    threads = threads_for(threads, n);
    xd = malloc((size_t)V * n * 3 * sizeof(double));
    scratch = malloc((size_t)threads * 6 * n * sizeof(double));
    pred = malloc((size_t)threads * 3 * n * sizeof(i64));
    if (!rigid_alloc(&R, V, L.pptr[V]) || !xd || !scratch || !pred) {
        PyErr_NoMemory();
        goto done;
    }
    int exact = 1;
    Py_BEGIN_ALLOW_THREADS
    const i64 *xi = x.buf;
    for (Py_ssize_t r = 0; r < V && exact; r++)
        for (Py_ssize_t t = 0; t < n; t++)
            for (int a = 0; a < 3; a++) {
                const i64 value = xi[(r * n + t) * 3 + a];
                exact &= value >= -EXACT_INT && value <= EXACT_INT;
                XAT(xd, n, r, a)[t] = (double)value;
            }
    if (exact) {
        rigid_coefficients(xd, n, &L, &R, 0, V);
        PredictJob job = {xd, n, &L, &R, out.buf, scratch, pred};
        parallel_for(predict_frames, &job, 0, n, threads);
    }
    Py_END_ALLOW_THREADS
    result = PyBool_FromLong(exact);
done:
    free(xd);
    free(scratch);
    free(pred);
    rigid_free(&R);
    release_lists(&lb);
    PyBuffer_Release(&x);
    PyBuffer_Release(&out);
    return result;
}

/* ---------------------------------------------------------------------------------------------
 * Whole-group decoding (akc.md §Group decoding): byte planes → residuals → spatial → temporal
 * (or rigid) → float32 positions in vertex order, one pass per rank.
 */
typedef struct {
    const i64 *order;  /* the output row (vertex) of each rank */
    const double *lo;
    double step;
    i64 top;           /* 2^bits - 1 */
    float *out;        /* (n, rows, 3) */
    Py_ssize_t rows;   /* vertices per output frame: V, or all of a welded file's */
    const i64 *dup, *rep;  /* a welded file's duplicates and their representatives (rows) */
    Py_ssize_t dups;
} Output;

/* Check frames t0..t1-1 of row r's grid indices (q holds those frames, (t1 - t0, 3)) and write
 * them as positions: lo + q*step in binary64, then rounded once to float32 (§Quantization;
 * quantize.dequantize). 0, or 1 if one leaves the grid. */
static int emit_row(const Output *o, const i64 *q, Py_ssize_t r, Py_ssize_t t0, Py_ssize_t t1)
{
    const i64 v = o->order[r];
    for (Py_ssize_t t = t0; t < t1; t++) {
        float *dst = o->out + (t * o->rows + v) * 3;
        for (int a = 0; a < 3; a++) {
            const i64 value = q[3 * (t - t0) + a];
            if (value < 0 || value > o->top) return 1;
            dst[a] = (float)(o->lo[a] + (double)value * o->step);
        }
    }
    return 0;
}

/* Temporal orders' decoder column (akc.md §Temporal orders): X (n, 3) of one rank from its Y. */
static void temporal_inverse_row(const i64 *y, i64 *x, Py_ssize_t n, const int *orders)
{
    for (int a = 0; a < 3; a++) {
        i64 value = y[a], velocity = 0;
        x[a] = value;
        for (Py_ssize_t t = 1; t < n; t++) {
            if (orders[a] == 0) {
                value = y[3 * t + a];
            } else if (orders[a] == 1) {
                value = wadd(value, y[3 * t + a]);
            } else {
                velocity = wadd(velocity, y[3 * t + a]);
                value = wadd(value, velocity);
            }
            x[3 * t + a] = value;
        }
    }
}

/* Late frame stealing (a rigid group decoded on one thread while another thread, done with a
 * group of its own, is free): the free thread asks, and the owner, at its next rank r, keeps
 * frames 1..keep of ranks r..V-1 and hands frames keep+1..n-1 of them over; every earlier
 * rank's values of those frames are in x already, and the helper waits for the anchors of
 * ranks >= r as in rigid_split. Each (rank, frame) is the same arithmetic whoever computes it,
 * so the frames do not depend on where (or whether) the group was split. The slot lives in a
 * bytearray (steal_slot) given to both calls; `at` >= 0 (a test hook) forces the handoff at
 * rank `at` keeping `keep` frames, and then both sides wait for each other. Frames handed over
 * that the helper has not taken by the time the owner is done with its own (the machine gave
 * the helper's core away) are the owner's again: whoever claims them first decodes them. */
enum { STEAL_IDLE, STEAL_OPEN, STEAL_REQUESTED, STEAL_HANDED, STEAL_CLOSED, STEAL_DONE, STEAL_TAKEN };
/* fewest ranks left worth a handoff: the helper starts up to ANCHOR_BATCH ranks behind */
#define STEAL_MIN_RANKS 256
/* ranks the owner goes on with after a handoff before it takes untaken frames back: a helper
 * that is running takes them at once (it is waiting for them) */
#define STEAL_PATIENCE 16
struct GroupJob;
typedef struct {
    atomic_int state;
    Py_ssize_t at, keep;          /* the test hook (-1: by request, keep chosen) */
    int take;                     /* the test hook: whether the helper takes what it is handed */
    struct GroupJob *job;         /* the owner's, valid from STEAL_HANDED */
    Py_ssize_t rank, kept;        /* the handoff: first rank handed over, frames kept */
} Steal;

/* One group's decoding, shared by its threads. Work memory: the linear modes use y (V, n, 3)
 * int64; the rigid mode x (V, 3, n) binary64 (XAT), the keyframe (V, 3) and E_0 (V, 3) int64.
 * Each worker has its own tmp (3 n 3 int64) and scratch (6 n binary64). */
typedef struct GroupJob {
    const Planes *s;
    const int *key, *orders, *spatial;
    const Lists *L;
    const Output *o;
    const Rigid *R;
    double *x;
    i64 *y, *keyframe, *e0, *tmp;
    i64 *sums;                /* rigid mode: the motion sums (3, V, n - 1), given or computed */
    int compute_sums;         /* whether the frames pass computes them */
    double *scratch;
    int status[MAX_THREADS];  /* per worker: 0, or 2 when a decoded index left the grid */
    /* A rigid group split between threads (rigid_split): worker 0 takes the ranks' anchors in
     * its pass and publishes how many ranks are anchored; the others wait for each rank's. */
    int pipelined, split;     /* rigid_split's thread count */
    Steal *steal;             /* a rigid group on one thread: the thread that may help, or NULL */
    _Alignas(64) atomic_long anchored;  /* own cache line: the other fields are read all along */
    atomic_int failed;
    char pad[64 - sizeof(atomic_long) - sizeof(atomic_int)];
    atomic_int claimed[MAX_THREADS];    /* rigid_split: whether a slice's frames are taken */
} GroupJob;

/* Linear modes, step 1: the spatial step of frames t0..t1-1 (Y of the motion frames). */
static void spatial_frames(void *ctx, Py_ssize_t t0, Py_ssize_t t1, int worker)
{
    GroupJob *j = ctx;
    const Py_ssize_t row = j->s->n * 3;
    i64 *acc = j->tmp + 3 * row * worker;
    spatial_pass(j->y, j->y, j->s, j->L, j->s->n, 3, j->key, j->spatial, t0, t1, 1, acc, acc + row);
}

/* Linear modes, step 2: ranks r0..r1-1 by the temporal step, checked and written out. */
static void temporal_ranks(void *ctx, Py_ssize_t r0, Py_ssize_t r1, int worker)
{
    GroupJob *j = ctx;
    const Py_ssize_t n = j->s->n, row = n * 3;
    i64 *q = j->tmp + 3 * row * worker;
    for (Py_ssize_t r = r0; r < r1; r++) {
        temporal_inverse_row(j->y + r * row, q, n, j->orders);
        if (emit_row(j->o, q, r, 0, n)) {
            j->status[worker] = 2;
            return;
        }
    }
}

/* The motion sums of one rank and axis, frames t = 1..count (dst[t - 1]): E_t - E_0 by the
 * temporal order's decoder column started from 0 (orders 1, 2), or E_t itself, the residual
 * (order 0), from the residuals at p[t - 1] (P planes N bytes apart). Wrapping sums, so
 * E_0 + dst[t - 1] is the decoder column started from E_0. Inlined with constant P and order
 * (motion_row_any): each variant is a plain loop. */
static ALWAYS_INLINE void motion_row(const unsigned char *p, Py_ssize_t N, int P, int order, Py_ssize_t count,
                                     i64 *dst)
{
    i64 e = 0, velocity = 0;
    for (Py_ssize_t i = 0; i < count; i++) {
        const i64 residual = unzigzag(plane_z(p, N, P, i));
        if (order == 2) velocity = wadd(velocity, residual);
        e = order == 0 ? residual : wadd(e, order == 2 ? velocity : residual);
        dst[i] = e;
    }
}

#define MOTION_ROW_CASE(P_, K_)                                                                  \
    case 4 * (P_) + (K_):                                                                        \
        motion_row(p, N, P_, K_, count, dst);                                                    \
        return;

static void motion_row_any(const unsigned char *p, Py_ssize_t N, int P, int order, Py_ssize_t count, i64 *dst)
{
    switch (4 * P + order) {  /* P and the orders are checked by the callers */
        MOTION_ROW_CASE(1, 0) MOTION_ROW_CASE(1, 1) MOTION_ROW_CASE(1, 2)
        MOTION_ROW_CASE(2, 0) MOTION_ROW_CASE(2, 1) MOTION_ROW_CASE(2, 2)
        MOTION_ROW_CASE(3, 0) MOTION_ROW_CASE(3, 1) MOTION_ROW_CASE(3, 2)
        MOTION_ROW_CASE(4, 0) MOTION_ROW_CASE(4, 1) MOTION_ROW_CASE(4, 2)
    }
}

/* The rigid mode's motion sums of ranks r0..r1-1 for every axis, at sums[(a V + r)(n - 1)]:
 * they need the residuals alone (no traversal, no prediction), so a reader can compute them
 * while it builds the traversal (motion_sums below). */
static void motion_sum_ranks(const Planes *s, const int *orders, Py_ssize_t r0, Py_ssize_t r1, i64 *sums)
{
    const Py_ssize_t V = s->V, m = s->n - 1;
    for (int a = 0; a < 3; a++)
        for (Py_ssize_t r = r0; r < r1; r++)
            motion_row_any(s->raw + (Py_ssize_t)a * s->P * s->N + V + r * m, s->N, s->P, orders[a], m,
                           sums + (a * V + r) * m);
}

/* The keyframe (V, 3) of a rigid group from its residuals (value r of each axis's planes) by
 * the key modes: spatial_pass for one frame, without its per-width loops (this pass is serial). */
static void keyframe_pass(const Planes *s, const Lists *L, const int *key, i64 *kf)
{
    for (Py_ssize_t r = 0; r < L->V; r++) {
        const i64 np_ = L->pptr[r + 1] - L->pptr[r], nn = L->nptr[r + 1] - L->nptr[r];
        for (int a = 0; a < 3; a++) {
            const i64 residual = unzigzag(plane_z(s->raw + (Py_ssize_t)a * s->P * s->N, s->N, s->P, r));
            i64 pred = 0, total = 0;
            if (key[a] == 2 && np_ > 0) {
                for (i64 e = L->pptr[r]; e < L->pptr[r + 1]; e++)
                    total = wadd(total, wsub(wadd(kf[3 * L->pa[e] + a], kf[3 * L->pb[e] + a]), kf[3 * L->pc[e] + a]));
                pred = spatial_mean(total, np_);
            } else if ((key[a] == 1 || key[a] == 2) && nn > 0) {
                for (i64 e = L->nptr[r]; e < L->nptr[r + 1]; e++) total = wadd(total, kf[3 * L->nother[e] + a]);
                pred = spatial_mean(total, nn);
            }
            kf[3 * r + a] = wadd(residual, pred);
        }
    }
}

/* X_t = pred_t + E_t, t = t0..t1-1 (w frames) of one rank and axis: pred from rigid_predict
 * (binary64 integers, |pred| <= 2^24), E_t - [order > 0] E_0 = sum[t - t0] (wrapping int64, as
 * NumPy), e0 = E_0 or 0; stored in xr[t - t0] as binary64 and dst[(t - t0) stride] as positions
 * (lo + X step, rounded to float32). Returns nonzero when a value leaves 0..top. A sum outside
 * [-2^25, 2^25) puts X outside the grid whatever pred is (the int64 sum wraps no further), so
 * it is flagged; inside, the sum and X are exact binary64 integers, and the rest is their
 * arithmetic: the same values and verdicts as int64 arithmetic, two frames per SSE2 step. */
#define SUM_BIAS ((i64)1 << 25)
static u64 place_frames(const double *pred, const i64 *sum, i64 e0, double *xr, float *dst, Py_ssize_t w,
                        Py_ssize_t stride, double lo, double step, i64 top)
{
    u64 bad = 0;
    Py_ssize_t k = 0;
#ifdef RIGID_SIMD
    const v2i e0v = {e0, e0}, bias = {SUM_BIAS, SUM_BIAS}, narrow = {~(2 * SUM_BIAS - 1), ~(2 * SUM_BIAS - 1)};
    const v2i magic_bits = {MAGIC_BITS, MAGIC_BITS};
    const v2d magic = {MAGIC, MAGIC}, zero = {0.0, 0.0}, topd = {(double)top, (double)top};
    const v2d lov = {lo, lo}, stepv = {step, step};
    v2i badv = {0, 0};
    for (; k + 2 <= w; k += 2) {
        v2i es;
        memcpy(&es, sum + k, sizeof(es));
        es += e0v;
        badv |= (es + bias) & narrow;
        const v2d value = v2_load(pred + k) + ((v2d)(es + magic_bits) - magic);
        badv |= (v2i)(value < zero) | (v2i)(value > topd);
        memcpy(xr + k, &value, sizeof(value));
        const v2d f = lov + value * stepv;
        const v4f g = __builtin_ia32_cvtpd2ps(f);
        dst[k * stride] = g[0];
        dst[(k + 1) * stride] = g[1];
    }
    bad = (u64)(badv[0] | badv[1]);
#endif
    for (; k < w; k++) {
        const i64 value = wadd((i64)pred[k], wadd(e0, sum[k]));
        bad |= (u64)value > (u64)top;  /* also value < 0 */
        xr[k] = (double)value;
        dst[k * stride] = (float)(lo + (double)value * step);
    }
    return bad;
}

#define ANCHOR_BATCH 64
/* about the work of this many frames: a rank's anchor (coefficients, E_0, motion sums) */
#define ANCHOR_FRAMES 4

/* Whether rank r's anchor is ready (rigid_split): 0 when worker 0 failed, and so stopped. The
 * wait is short (worker 0 runs ahead, its frames are fewer) unless the machine took its core:
 * then this thread gives its own up. */
static int wait_anchored(GroupJob *j, Py_ssize_t r)
{
    for (unsigned spins = 0; atomic_load_explicit(&j->anchored, memory_order_acquire) <= r; spins++) {
        if (atomic_load_explicit(&j->failed, memory_order_acquire)) return 0;
        if (spins > 64) sched_yield();
    }
    return 1;
}

/* Rigid mode, frames t0..t1-1 of every rank, level order: the predictions read those frames of
 * earlier ranks; X = pred + E_t with E_t = E_0 + the motion sum (orders 1, 2) or the sum itself
 * (order 0), checked, kept for later ranks and written out. From t0 = 0 each rank's anchor is
 * taken on the way: its motion sums (unless given), coefficients and E_0 from the prediction of
 * frame 0, computed with the others (no pass over the ranks of its own); from t0 >= 1 the
 * anchors are worker 0's (rigid_split). */
/* The owner's check at rank r (it has placed every frame of ranks < r): whether to hand
 * frames over now; if so, *t1 becomes keep + 1 and ranks < r are published. */
static int steal_check(GroupJob *j, Py_ssize_t r, Py_ssize_t *t1)
{
    Steal *st = j->steal;
    const Py_ssize_t n = j->s->n;
    if (st->at >= 0) {
        if (r != st->at) return 0;
        while (atomic_load_explicit(&st->state, memory_order_acquire) != STEAL_REQUESTED) sched_yield();
    } else if (atomic_load_explicit(&st->state, memory_order_relaxed) != STEAL_REQUESTED) {
        return 0;
    } else if (j->s->V - r < STEAL_MIN_RANKS || n < 3 + ANCHOR_FRAMES) {
        /* too late or too few frames: the helper is told at once (it is not kept waiting) */
        int expected = STEAL_REQUESTED;
        atomic_compare_exchange_strong(&st->state, &expected, STEAL_CLOSED);
        return 0;
    }
    /* Both then have (V - r) ranks of equal work: the owner's anchors cost about ANCHOR_FRAMES frames. */
    const Py_ssize_t keep = st->at >= 0 ? (st->keep < n - 1 ? st->keep : n - 1) : (n - 1 - ANCHOR_FRAMES) / 2;
    st->job = j;
    st->rank = r;
    st->kept = keep;
    atomic_store_explicit(&j->anchored, (long)r, memory_order_relaxed);
    atomic_store_explicit(&st->state, STEAL_HANDED, memory_order_release);
    *t1 = keep + 1;
    return 1;
}

static void rigid_pass(GroupJob *j, Py_ssize_t r0, Py_ssize_t r1, Py_ssize_t t0, Py_ssize_t t1, int worker);

/* The owner at rank r, STEAL_PATIENCE ranks after a handoff the helper has not taken (the
 * machine gave its core away): the frames are the owner's again, those of the ranks since the
 * handoff decoded now (with worker 1's buffers), and it goes on with all frames. 1 if so. */
static int steal_reclaim(GroupJob *j, Py_ssize_t r)
{
    Steal *st = j->steal;
    int expected = STEAL_HANDED;
    if ((st->at >= 0 && st->take) || !atomic_compare_exchange_strong(&st->state, &expected, STEAL_CLOSED)) return 0;
    atomic_store_explicit(&j->anchored, (long)r, memory_order_relaxed);  /* they wait for no one */
    if (st->kept + 1 < j->s->n) rigid_pass(j, st->rank, r, st->kept + 1, j->s->n, 1);
    return 1;
}

/* Rigid mode, frames t0..t1-1 of ranks r0..r1-1, level order: the predictions read those frames
 * of earlier ranks; X = pred + E_t with E_t = E_0 + the motion sum (orders 1, 2) or the sum
 * itself (order 0), checked, kept for later ranks and written out. From t0 = 0 each rank's
 * anchor is taken on the way: its motion sums (unless given), coefficients and E_0 from the
 * prediction of frame 0, computed with the others (no pass over the ranks of its own); from
 * t0 >= 1 the anchors are worker 0's (rigid_split, or the owner of a stolen group). */
static void rigid_pass(GroupJob *j, Py_ssize_t r0, Py_ssize_t r1, Py_ssize_t t0, Py_ssize_t t1, int worker)
{
    const Output *o = j->o;
    const Py_ssize_t n = j->s->n, V = j->s->V, stride = o->rows * 3;
    const int anchored = t0 == 0;
    int publish = j->pipelined;  /* whether others wait for this thread's anchors */
    const Py_ssize_t first = anchored ? 1 : t0;  /* the first frame placed */
    double *scratch = j->scratch + 6 * n * worker;
    i64 *ipred = j->tmp + 9 * n * worker;
    /* Motion sums computed here stay rank-sized (3 (n - 1), next to ipred), one thread's own;
     * in rigid_split worker 0 writes them to j->sums for the others. */
    const int own_sums = j->compute_sums && !j->pipelined;
    i64 *rank_sums = j->tmp + 9 * n * worker + 3 * n;
    int untaken = 0;  /* frames handed over that the helper has yet to take */
    for (Py_ssize_t r = r0; r < r1; r++) {
        if (!anchored && !wait_anchored(j, r)) return;
        if (anchored && j->steal && !publish) {
            publish = untaken = steal_check(j, r, &t1);
        } else if (untaken && r - j->steal->rank >= STEAL_PATIENCE) {
            untaken = 0;
            if (steal_reclaim(j, r)) {
                if (j->status[1]) return;
                t1 = n;
            }
        }
        const Py_ssize_t w = t1 - t0;
        if (own_sums) {
            const Planes *ps = j->s;
            for (int a = 0; a < 3; a++)
                motion_row_any(ps->raw + (Py_ssize_t)a * ps->P * ps->N + V + r * (n - 1), ps->N, ps->P, j->orders[a],
                               n - 1, rank_sums + a * (n - 1));
        } else if (anchored && j->compute_sums) {
            motion_sum_ranks(j->s, j->orders, r, r + 1, j->sums);
        }
        if (anchored) rigid_coefficients(j->x, n, j->L, (Rigid *)j->R, r, r + 1);
        const double *pred = rigid_predict(j->x, n, j->L, j->R, r, t0, t1, scratch, scratch + 3 * n, ipred);
        if (!pred) {  /* no usable triangle (rare): the int64 predictions as binary64 (grid-sized) */
            double *converted = scratch + 3 * n;
            for (Py_ssize_t i = 0; i < 3 * w; i++) converted[i] = (double)ipred[i];
            pred = converted;
        }
        if (anchored) {
            for (int a = 0; a < 3; a++) j->e0[3 * r + a] = wsub(j->keyframe[3 * r + a], (i64)pred[a * w]);
            /* published every ANCHOR_BATCH ranks: each store moves the line to the other core */
            if (publish && ((r + 1) % ANCHOR_BATCH == 0 || r + 1 == V))
                atomic_store_explicit(&j->anchored, (long)r + 1, memory_order_release);
        }
        float *dst = o->out + o->order[r] * 3 + first * stride;
        u64 bad = 0;
        for (int a = 0; a < 3; a++)
            bad |= place_frames(pred + a * w + first - t0,
                                (own_sums ? rank_sums + a * (n - 1) : j->sums + (a * V + r) * (n - 1)) + first - 1,
                                j->orders[a] ? j->e0[3 * r + a] : 0, XAT(j->x, n, r, a) + first, dst + a,
                                t1 - first, stride, o->lo[a], o->step, o->top);
        if (bad) {
            j->status[worker] = 2;
            atomic_store_explicit(&j->failed, 1, memory_order_release);  /* stops a waiting thread */
            return;
        }
    }
}

static void rigid_frames(void *ctx, Py_ssize_t t0, Py_ssize_t t1, int worker)
{
    rigid_pass(ctx, 0, ((GroupJob *)ctx)->s->V, t0, t1, worker);
}

/* The owner's end of a steal slot: closed to a helper yet to ask, or the helper waited for. */
static void steal_close(Steal *st)
{
    for (;;) {
        int state = atomic_load_explicit(&st->state, memory_order_acquire);
        if (state == STEAL_HANDED && (st->at < 0 || !st->take)) {
            if (atomic_compare_exchange_strong(&st->state, &state, STEAL_CLOSED)) {
                GroupJob *j = st->job;  /* not taken: this thread decodes them, with worker 1's buffers */
                if (st->kept + 1 < j->s->n) rigid_pass(j, st->rank, j->s->V, st->kept + 1, j->s->n, 1);
                return;
            }
            continue;
        }
        if (state == STEAL_TAKEN || state == STEAL_HANDED) {  /* (HANDED: forced, to be taken) */
            while (atomic_load_explicit(&st->state, memory_order_acquire) != STEAL_DONE) sched_yield();
            return;
        }
        if (state == STEAL_DONE || state == STEAL_CLOSED) return;
        if (atomic_compare_exchange_weak(&st->state, &state, STEAL_CLOSED)) return;
    }
}

/* A rigid group's frames -ANCHOR_FRAMES..n-1 split evenly between threads: worker 0's slice
 * starts at frame 0 and takes the anchors (about ANCHOR_FRAMES frames' work) on the way, the
 * others wait for them rank by rank; so no thread makes a pass of its own over the ranks for
 * them, and worker 0 takes fewer frames. A slice whose thread has not started when worker 0
 * is done (a new thread may wait milliseconds for a core on a busy machine) is worker 0's too,
 * with that worker's buffers: whoever claims it first decodes it. */
static void rigid_slice(GroupJob *j, Py_ssize_t t0, Py_ssize_t t1, int worker)
{
    if (worker == 0)
        rigid_frames(j, 0, t1 > 1 ? t1 : 1, 0);
    else if (t1 > (t0 > 1 ? t0 : 1))
        rigid_frames(j, t0 > 1 ? t0 : 1, t1, worker);
}

static void rigid_split(void *ctx, Py_ssize_t t0, Py_ssize_t t1, int worker)
{
    GroupJob *j = ctx;
    if (atomic_exchange(&j->claimed[worker], 1)) return;
    rigid_slice(j, t0, t1, worker);
    if (worker != 0) return;
    const Py_ssize_t lo = -ANCHOR_FRAMES, hi = j->s->n;
    for (int k = 1; k < j->split; k++)
        if (!atomic_exchange(&j->claimed[k], 1))
            rigid_slice(j, lo + (hi - lo) * k / j->split, lo + (hi - lo) * (k + 1) / j->split, k);
}

/* A welded file's duplicates in frames t0..t1-1: each a copy of its representative's row. */
static void copy_duplicates(void *ctx, Py_ssize_t t0, Py_ssize_t t1, int Py_UNUSED(worker))
{
    const Output *o = ((GroupJob *)ctx)->o;
    for (Py_ssize_t t = t0; t < t1; t++) {
        float *frame = o->out + t * o->rows * 3;
        for (Py_ssize_t i = 0; i < o->dups; i++) memcpy(frame + 3 * o->dup[i], frame + 3 * o->rep[i], 3 * sizeof(float));
    }
}

/* Returns 0, or 1 if the keyframe of a rigid group leaves the grid, 2 if any decoded index does. */
static int decode_group(GroupJob *j, int threads)
{
    const Planes *s = j->s;
    const Output *o = j->o;
    const Py_ssize_t n = s->n, V = s->V;
    memset(j->status, 0, sizeof(j->status));
    if (n > 1 && j->spatial[0] == 3) {
        /* The keyframe by its spatial modes, checked and written out, then each rank's frames
         * carried along: every value a later rank reads has been checked to lie on the grid. */
        keyframe_pass(s, j->L, j->key, j->keyframe);
        for (Py_ssize_t r = 0; r < V; r++) {
            float *dst = o->out + o->order[r] * 3;
            for (int a = 0; a < 3; a++) {
                const i64 value = j->keyframe[3 * r + a];
                if (value < 0 || value > o->top) return 1;
                XAT(j->x, n, r, a)[0] = (double)value;
                dst[a] = (float)(o->lo[a] + (double)value * o->step);
            }
        }
        const int split = threads_for(threads, n - 1);
        if (split == 1) {
            if (j->steal) {
                atomic_init(&j->anchored, 0);
                atomic_init(&j->failed, 0);
                int idle = STEAL_IDLE;
                if (!atomic_compare_exchange_strong(&j->steal->state, &idle, STEAL_OPEN)) j->steal = NULL;
            }
            rigid_frames(j, 0, n, 0);
            if (j->steal) steal_close(j->steal);
        } else {
            j->pipelined = 1;
            j->split = split;
            atomic_init(&j->anchored, 0);
            atomic_init(&j->failed, 0);
            for (int k = 0; k < split; k++) atomic_init(&j->claimed[k], 0);
            parallel_slices(rigid_split, j, -ANCHOR_FRAMES, n, split);
        }
    } else {
        /* The spatial step on every frame (Y of the motion frames, which later ranks predict
         * from), then each rank's frames by the temporal step. */
        parallel_for(spatial_frames, j, 0, n, threads);
        parallel_for(temporal_ranks, j, 0, V, threads);
    }
    for (int k = 0; k < MAX_THREADS; k++)
        if (j->status[k]) return j->status[k];
    if (o->dups) parallel_for(copy_duplicates, j, 0, n, threads);
    return 0;
}

/* The Steal in a steal_slot bytearray (aligned to its own cache line), or NULL with an error set. */
static Steal *steal_of(PyObject *obj)
{
    if (!PyByteArray_Check(obj) || PyByteArray_GET_SIZE(obj) != (Py_ssize_t)(sizeof(Steal) + 64)) {
        PyErr_SetString(PyExc_ValueError, "decode_group: steal must be a steal_slot()");
        return NULL;
    }
    return (Steal *)(((uintptr_t)PyByteArray_AS_STRING(obj) + 63) & ~(uintptr_t)63);
}

/* steal_slot([at, keep[, take]]) -> bytearray: a slot for one decode_group call (the owner) and
 * one steal_help call. at >= 0 (tests): the handoff is made at rank `at`, the owner keeping
 * frames 1..keep (0 <= keep <= n - 2), and both calls wait for each other; take 0: the helper
 * leaves the frames handed over to the owner (as when its core was taken away). */
static PyObject *py_steal_slot(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_ssize_t at = -1, keep = 0;
    int take = 1;
    if (!PyArg_ParseTuple(args, "|nnp", &at, &keep, &take)) return NULL;
    if (at >= 0 && keep < 0) {
        PyErr_SetString(PyExc_ValueError, "steal_slot: keep must be >= 0");
        return NULL;
    }
    PyObject *obj = PyByteArray_FromStringAndSize(NULL, sizeof(Steal) + 64);
    if (!obj) return NULL;
    memset(PyByteArray_AS_STRING(obj), 0, sizeof(Steal) + 64);
    Steal *st = steal_of(obj);
    atomic_init(&st->state, STEAL_IDLE);
    st->at = at;
    st->keep = keep;
    st->take = take;
    return obj;
}

/* steal_help(slot) -> whether this thread decoded frames of the slot owner's group: it asks
 * (if the owner is decoding a rigid group on one thread and has not finished), then decodes
 * the frames handed over, with the owner's buffers of worker 1. */
static PyObject *py_steal_help(PyObject *Py_UNUSED(self), PyObject *args)
{
    PyObject *obj;
    if (!PyArg_ParseTuple(args, "O", &obj)) return NULL;
    Steal *st = steal_of(obj);
    if (!st) return NULL;
    int helped = 0;
    Py_INCREF(obj);  /* the slot outlives this call whatever the caller does with it */
    Py_BEGIN_ALLOW_THREADS
    int state = atomic_load_explicit(&st->state, memory_order_acquire);
    if (st->at >= 0)
        while ((state = atomic_load_explicit(&st->state, memory_order_acquire)) == STEAL_IDLE) sched_yield();
    if (state == STEAL_OPEN && atomic_compare_exchange_strong(&st->state, &state, STEAL_REQUESTED)) {
        while ((state = atomic_load_explicit(&st->state, memory_order_acquire)) == STEAL_REQUESTED) sched_yield();
        if (st->at >= 0 && !st->take)  /* forced: the owner is to decode them (left to it) */
            while ((state = atomic_load_explicit(&st->state, memory_order_acquire)) == STEAL_HANDED) sched_yield();
        if (state == STEAL_HANDED && atomic_compare_exchange_strong(&st->state, &state, STEAL_TAKEN)) {
            GroupJob *j = st->job;
            if (st->kept + 1 < j->s->n) rigid_pass(j, st->rank, j->s->V, st->kept + 1, j->s->n, 1);
            helped = 1;
            atomic_store_explicit(&st->state, STEAL_DONE, memory_order_release);
        }
    }
    Py_END_ALLOW_THREADS
    Py_DECREF(obj);
    return PyBool_FromLong(helped);
}

/* decode_group(raw, planes, n, key, orders, spatial, bits, lists, order, lo, step, out[, threads[,
 * sums[, duplicates, representatives]]]) -> status: out (n, rows, 3) float32, rank r in row
 * order[r] (V ranks); 0, or 1 / 2 as decode_group above. sums: a rigid group's motion sums from
 * motion_sums (None: computed here). duplicates, representatives: int64 rows of a welded file
 * (None: none), each duplicate's row a copy of its representative's; without them rows = V. */
static PyObject *py_decode_group(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer raw, order, lo, out, given = {.buf = NULL, .obj = NULL}, dup = {.buf = NULL, .obj = NULL},
                                  rep = {.buf = NULL, .obj = NULL};
    int P, bits, threads = 1;
    Py_ssize_t n;
    double step;
    PyObject *key_obj, *orders_obj, *spatial_obj, *lists, *sums_obj = Py_None, *dup_obj = Py_None, *rep_obj = Py_None,
             *steal_obj = Py_None;
    if (!PyArg_ParseTuple(args, "y*inOOOiOy*y*dw*|iOOOO", &raw, &P, &n, &key_obj, &orders_obj, &spatial_obj, &bits,
                          &lists, &order, &lo, &step, &out, &threads, &sums_obj, &dup_obj, &rep_obj, &steal_obj))
        return NULL;
    Steal *steal = NULL;
    if (steal_obj != Py_None && !(steal = steal_of(steal_obj))) {
        PyBuffer_Release(&raw);
        PyBuffer_Release(&order);
        PyBuffer_Release(&lo);
        PyBuffer_Release(&out);
        return NULL;
    }
    PyObject *result = NULL;
    ListBuffers lb = {.held = 0};
    Lists L;
    Rigid R = {NULL, NULL, NULL};
    void *work = NULL;
    i64 *tmp = NULL;
    double *scratch = NULL;
    int key[3], orders[3], spatial[3];
    const Py_ssize_t V = order.len / 8, rows = n >= 1 ? out.len / (n * 3 * (Py_ssize_t)sizeof(float)) : 0;
    const int welded = dup_obj != Py_None || rep_obj != Py_None;
    if (P < 1 || P > 4 || n < 1 || V < 1 || bits < 1 || bits > 16 || order.len % 8 || lo.len != 24 ||
        out.len != n * rows * 3 * (Py_ssize_t)sizeof(float) || (welded ? rows < V : rows != V) ||
        raw.len / 3 / P / n != V || raw.len != 3 * P * n * V) {
        PyErr_SetString(PyExc_ValueError, "decode_group: raw must hold 3*planes*n*V bytes, out (n, V, 3) float32 "
                                          "(n, rows >= V, 3) with duplicates");
        goto done;
    }
    if (welded) {
        if (PyObject_GetBuffer(dup_obj, &dup, PyBUF_SIMPLE) < 0 || PyObject_GetBuffer(rep_obj, &rep, PyBUF_SIMPLE) < 0)
            goto done;
        const i64 *d = dup.buf, *e = rep.buf;
        int ok = dup.len == rep.len && dup.len % 8 == 0;
        for (Py_ssize_t i = 0; ok && i < dup.len / 8; i++) ok = d[i] >= 0 && d[i] < rows && e[i] >= 0 && e[i] < rows;
        if (!ok) {
            PyErr_SetString(PyExc_ValueError, "decode_group: duplicates and representatives must be int64 rows "
                                              "of out, as many of each");
            goto done;
        }
    }
    if (!get_modes(key_obj, 3, key, 2, "keyframe modes") || !get_modes(orders_obj, 3, orders, 2, "temporal orders") ||
        !get_modes(spatial_obj, 3, spatial, 3, "motion modes"))
        goto done;
    if ((spatial[0] == 3 || spatial[1] == 3 || spatial[2] == 3) &&
        !(spatial[0] == 3 && spatial[1] == 3 && spatial[2] == 3)) {
        PyErr_SetString(PyExc_ValueError, "decode_group: the rigid mode is for all axes or none");
        goto done;
    }
    if (!get_lists(lists, V, &lb, &L)) goto done;
    const i64 *ov = order.buf;
    for (Py_ssize_t r = 0; r < V; r++)
        if (ov[r] < 0 || ov[r] >= rows) {
            PyErr_SetString(PyExc_ValueError, "decode_group: order holds a row outside out");
            goto done;
        }
    const int rigid = n > 1 && spatial[0] == 3;
    if (sums_obj != Py_None) {
        if (PyObject_GetBuffer(sums_obj, &given, PyBUF_SIMPLE) < 0) goto done;
        if (!rigid || given.len != 3 * V * (n - 1) * (Py_ssize_t)sizeof(i64)) {
            PyErr_SetString(PyExc_ValueError, "decode_group: sums must hold a rigid group's (3, V, n-1) int64");
            goto done;
        }
    }
    threads = threads_for(threads, MAX_THREADS);
    const int buffers = steal && threads < 2 ? 2 : threads;  /* a helper's are worker 1's */
    /* x (or y) (V, n, 3), then the keyframe and E_0 (V, 3) each, then the rigid mode's motion
     * sums (3, V, n - 1) when they are not given */
    /* (one thread keeps each rank's sums in its own buffer while it decodes that rank) */
    const size_t sums_size = rigid && !given.buf && threads_for(threads, n - 1) > 1 ? (size_t)V * (n - 1) * 3 : 0;
    work = work_take(((size_t)V * (n + 2) * 3 + sums_size) * sizeof(i64));
    tmp = malloc((size_t)buffers * 3 * n * 3 * sizeof(i64));
    scratch = malloc((size_t)buffers * 6 * n * sizeof(double));
    if (!work || !tmp || !scratch || (rigid && !rigid_alloc(&R, V, L.pptr[V]))) {
        PyErr_NoMemory();
        goto done;
    }
    const Planes s = {raw.buf, P, n * V, V, n};
    const Output o = {ov, lo.buf, step, ((i64)1 << bits) - 1, out.buf, rows, dup.buf, rep.buf, dup.len / 8};
    GroupJob job = {.s = &s, .key = key, .orders = orders, .spatial = spatial, .L = &L, .o = &o, .R = &R,
                    .x = work, .y = work, .keyframe = (i64 *)work + V * n * 3, .e0 = (i64 *)work + V * (n + 1) * 3,
                    .tmp = tmp, .scratch = scratch,
                    .sums = given.buf ? given.buf : (i64 *)work + V * (n + 2) * 3, .compute_sums = !given.buf,
                    .steal = steal};
    int status;
    Py_BEGIN_ALLOW_THREADS
    status = decode_group(&job, threads);
    Py_END_ALLOW_THREADS
    result = PyLong_FromLong(status);
done:
    if (steal) {  /* on every way out: a helper waiting for the slot is released */
        Py_BEGIN_ALLOW_THREADS
        steal_close(steal);
        Py_END_ALLOW_THREADS
    }
    work_give(work);
    free(tmp);
    free(scratch);
    rigid_free(&R);
    release_lists(&lb);
    if (given.obj) PyBuffer_Release(&given);
    if (dup.obj) PyBuffer_Release(&dup);
    if (rep.obj) PyBuffer_Release(&rep);
    PyBuffer_Release(&raw);
    PyBuffer_Release(&order);
    PyBuffer_Release(&lo);
    PyBuffer_Release(&out);
    return result;
}

/* motion_sums(raw, planes, n, orders, out (3, V, n-1) int64): a rigid group's motion sums, from
 * its positions stream alone (a reader computes them while it builds the traversal). */
static PyObject *py_motion_sums(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer raw, out;
    int P;
    Py_ssize_t n;
    PyObject *orders_obj;
    if (!PyArg_ParseTuple(args, "y*inOw*", &raw, &P, &n, &orders_obj, &out)) return NULL;
    PyObject *result = NULL;
    int orders[3];
    const Py_ssize_t V = P >= 1 && P <= 4 && n >= 2 ? raw.len / (3 * P * n) : 0;
    if (V < 1 || raw.len != 3 * P * n * V || out.len != 3 * V * (n - 1) * (Py_ssize_t)sizeof(i64)) {
        PyErr_SetString(PyExc_ValueError, "motion_sums: raw must hold 3*planes*n*V bytes (n >= 2), out (3, V, n-1) int64");
        goto done;
    }
    if (!get_modes(orders_obj, 3, orders, 2, "temporal orders")) goto done;
    const Planes s = {raw.buf, P, n * V, V, n};
    Py_BEGIN_ALLOW_THREADS
    motion_sum_ranks(&s, orders, 0, V, out.buf);
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&raw);
    PyBuffer_Release(&out);
    return result;
}

/* ---------------------------------------------------------------------------------------------
 * Encoder side: byte planes (akc.md §Residual coding) and the cost model's histogram.
 */

/* to_planes(residuals (N, D) int64, D) -> (bytes, planes); ValueError if a value needs > 4 planes. */
static PyObject *py_to_planes(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer r;
    int D;
    if (!PyArg_ParseTuple(args, "y*i", &r, &D)) return NULL;
    if (D < 1 || r.len % (8 * D)) {
        PyBuffer_Release(&r);
        PyErr_SetString(PyExc_ValueError, "to_planes: expected (N, D) int64 residuals");
        return NULL;
    }
    const Py_ssize_t N = r.len / (8 * D);
    const i64 *v = r.buf;
    u64 top = 0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < N * D; i++) {
        const u64 z = ((u64)v[i] << 1) ^ (u64)(v[i] >> 63);
        if (z > top) top = z;
    }
    Py_END_ALLOW_THREADS
    int P = 1;
    while (P < 8 && (top >> (8 * P))) P++;
    if (P > 4) {
        PyBuffer_Release(&r);
        PyErr_SetString(PyExc_ValueError, "residual does not fit 32 bits");
        return NULL;
    }
    PyObject *bytes = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)D * P * N);
    if (!bytes) {
        PyBuffer_Release(&r);
        return NULL;
    }
    unsigned char *out = (unsigned char *)PyBytes_AS_STRING(bytes);
    Py_BEGIN_ALLOW_THREADS
    for (int a = 0; a < D; a++) {
        unsigned char *plane = out + (Py_ssize_t)a * P * N;
        for (Py_ssize_t i = 0; i < N; i++) {
            const i64 x = v[i * D + a];
            const u64 z = ((u64)x << 1) ^ (u64)(x >> 63);
            for (int p = 0; p < P; p++) plane[p * N + i] = (unsigned char)(z >> (8 * p));
        }
    }
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&r);
    return Py_BuildValue("(Ni)", bytes, P);
}

/* zigzag_histogram(residuals (N, D) int64, D, cap, counts_out (D, cap+1) int64) -> list of D
 * bytes objects, the zigzag values >= cap of each axis in order (int64). */
static PyObject *py_zigzag_histogram(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer r, counts;
    int D;
    Py_ssize_t cap;
    if (!PyArg_ParseTuple(args, "y*inw*", &r, &D, &cap, &counts)) return NULL;
    PyObject *result = NULL;
    i64 *big = NULL;
    if (D < 1 || r.len % (8 * D) || cap < 1 || counts.len != (Py_ssize_t)D * (cap + 1) * 8) {
        PyErr_SetString(PyExc_ValueError, "zigzag_histogram: expected (N, D) int64 and (D, cap+1) counts");
        goto done;
    }
    const Py_ssize_t N = r.len / (8 * D);
    const i64 *v = r.buf;
    i64 *c = counts.buf;
    big = malloc((size_t)(N > 0 ? N : 1) * sizeof(i64));
    if (!big) {
        PyErr_NoMemory();
        goto done;
    }
    result = PyList_New(D);
    if (!result) goto done;
    for (int a = 0; a < D; a++) {
        Py_ssize_t nbig = 0;
        i64 *ca = c + (Py_ssize_t)a * (cap + 1);
        Py_BEGIN_ALLOW_THREADS
        memset(ca, 0, (cap + 1) * sizeof(i64));
        for (Py_ssize_t i = 0; i < N; i++) {
            const i64 x = v[i * D + a];
            const i64 z = (i64)(((u64)x << 1) ^ (u64)(x >> 63));
            if (z >= 0 && z < cap) {
                ca[z]++;
            } else {  /* NumPy: minimum(z, cap), and z >= cap listed (a wrapped z < 0 counts in bin 0) */
                ca[z < 0 ? 0 : cap]++;
                if (z >= cap) big[nbig++] = z;
            }
        }
        Py_END_ALLOW_THREADS
        PyObject *b = PyBytes_FromStringAndSize((const char *)big, nbig * (Py_ssize_t)sizeof(i64));
        if (!b) {
            Py_CLEAR(result);
            goto done;
        }
        PyList_SET_ITEM(result, a, b);
    }
done:
    free(big);
    PyBuffer_Release(&r);
    PyBuffer_Release(&counts);
    return result;
}

/* The epilogue of the calls below: release the three buffers they parsed, pass the result on. */
static PyObject *release3(PyObject *result, Py_buffer *a, Py_buffer *b, Py_buffer *c)
{
    PyBuffer_Release(a);
    PyBuffer_Release(b);
    PyBuffer_Release(c);
    return result;
}

/* quantize(values (N, D) float32 or float64, is_double, lo (D), step, max_q, out (N, D) int64)
 * -> -1, or the flat index of the first value that is not finite or falls outside 0..max_q
 * (the caller then lets quantize.quantize's NumPy path name it). q = rint((value - lo) / step)
 * in binary64, as NumPy computes it; step > 0. */
static PyObject *py_quantize(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer values, lo, out;
    int is_double;
    double step;
    long long max_q;
    if (!PyArg_ParseTuple(args, "y*py*dLw*", &values, &is_double, &lo, &step, &max_q, &out)) return NULL;
    PyObject *result = NULL;
    const Py_ssize_t item = is_double ? 8 : 4, D = lo.len / 8;
    const Py_ssize_t count = values.len / item;
    if (D < 1 || lo.len % 8 || values.len % (item * D) || out.len != count * 8 || !(step > 0)) {
        PyErr_SetString(PyExc_ValueError, "quantize: inconsistent buffer sizes or step <= 0");
        goto done;
    }
    const double *l = lo.buf;
    i64 *q = out.buf;
    Py_ssize_t bad = -1;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < count; i++) {
        const double v = is_double ? ((const double *)values.buf)[i] : (double)((const float *)values.buf)[i];
        const double x = rint((v - l[i % D]) / step);
        if (!(x >= 0 && x <= (double)max_q)) {  /* also NaN and the infinities */
            bad = i;
            break;
        }
        q[i] = (i64)x;
    }
    Py_END_ALLOW_THREADS
    result = PyLong_FromSsize_t(bad);
done:
    return release3(result, &values, &lo, &out);
}

/* temporal_forward(x (V, n, D) int64, orders (D), picks (m) int64, out (V, m, D) int64): the
 * encoder column of akc.md §Temporal orders for the motion frames t = picks[j] + 1, as
 * predict.temporal_forward computes them (order 2 as (X_t - X_t-1) - (X_t-1 - X_t-2), the
 * second term 0 for t = 1). */
static PyObject *py_temporal_forward(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer x, picks, out;
    Py_ssize_t n;
    PyObject *orders_obj;
    if (!PyArg_ParseTuple(args, "y*nOy*w*", &x, &n, &orders_obj, &picks, &out)) return NULL;
    PyObject *result = NULL;
    int orders[8];
    const Py_ssize_t m = picks.len / 8;
    Py_ssize_t D = 0, V = 0;
    if (n >= 2 && picks.len % 8 == 0 && m > 0 && x.len % (n * 8) == 0) {
        D = PySequence_Size(orders_obj);
        if (D < 0) goto done;
        V = D >= 1 && D <= 8 && x.len % (n * D * 8) == 0 ? x.len / (n * D * 8) : 0;
    }
    if (V < 1 || out.len != V * m * D * 8) {
        PyErr_SetString(PyExc_ValueError, "temporal_forward: expected x (V, n >= 2, D), picks (m >= 1), out (V, m, D)");
        goto done;
    }
    if (!get_modes(orders_obj, (int)D, orders, 2, "temporal orders")) goto done;
    const i64 *pk = picks.buf;
    for (Py_ssize_t j = 0; j < m; j++)
        if (pk[j] < 0 || pk[j] > n - 2) {
            PyErr_SetString(PyExc_ValueError, "temporal_forward: a pick outside 0..n-2");
            goto done;
        }
    const i64 *xv = x.buf;
    i64 *o = out.buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t r = 0; r < V; r++) {
        const i64 *row = xv + r * n * D;
        i64 *dst = o + r * m * D;
        for (Py_ssize_t j = 0; j < m; j++) {
            const i64 *cur = row + (pk[j] + 1) * D, *prev = row + pk[j] * D;
            const i64 *prev2 = row + (pk[j] > 0 ? pk[j] - 1 : 0) * D;
            for (Py_ssize_t a = 0; a < D; a++) {
                const i64 motion = wsub(cur[a], prev[a]);
                dst[j * D + a] = orders[a] == 0 ? cur[a]
                               : orders[a] == 1 ? motion
                               : wsub(motion, pk[j] > 0 ? wsub(prev[a], prev2[a]) : 0);
            }
        }
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    return release3(result, &x, &picks, &out);
}

/* rank_major(frames (n, V, D) int64, order (V) int64, out (V, n, D) int64): out[r, t] = frames[t, order[r]]. */
static PyObject *py_rank_major(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer src, order, out;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "y*y*nw*", &src, &order, &n, &out)) return NULL;
    PyObject *result = NULL;
    const Py_ssize_t V = order.len / 8;
    if (n < 1 || V < 1 || order.len % 8 || src.len % (n * V * 8) || src.len != out.len) {
        PyErr_SetString(PyExc_ValueError, "rank_major: expected frames (n, V, D) and out (V, n, D) int64");
        goto done;
    }
    const Py_ssize_t D = src.len / (n * V * 8);
    const i64 *ov = order.buf, *sv = src.buf;
    i64 *o = out.buf;
    int ok = 1;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t r = 0; r < V && ok; r++) ok = ov[r] >= 0 && ov[r] < V;
    if (ok)
        for (Py_ssize_t r = 0; r < V; r++)
            for (Py_ssize_t t = 0; t < n; t++)
                memcpy(o + (r * n + t) * D, sv + (t * V + ov[r]) * D, D * sizeof(i64));
    Py_END_ALLOW_THREADS
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "rank_major: order holds a vertex outside 0..V-1");
        goto done;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    return release3(result, &src, &order, &out);
}

static PyMethodDef methods[] = {
    {"spatial", py_spatial, METH_VARARGS,
     "spatial(values, out, lists, n, D, key_modes, motion_modes, decode): spatial prediction"},
    {"rigid_predict_all", py_rigid_predict_all, METH_VARARGS, "rigid_predict_all(x, out, lists, n)"},
    {"motion_sums", py_motion_sums, METH_VARARGS, "motion_sums(raw, planes, n, orders, out): rigid motion sums"},
    {"decode_group", py_decode_group, METH_VARARGS,
     "decode_group(raw, planes, n, key, orders, spatial, bits, lists, order, lo, step, out) -> 0 ok, 1 keyframe, 2 range"},
    {"steal_slot", py_steal_slot, METH_VARARGS, "steal_slot([at, keep]) -> a slot for decode_group and steal_help"},
    {"steal_help", py_steal_help, METH_VARARGS, "steal_help(slot) -> whether frames of the slot owner's group were decoded"},
    {"quantize", py_quantize, METH_VARARGS, "quantize(values, is_double, lo, step, max_q, out) -> -1 or first bad index"},
    {"temporal_forward", py_temporal_forward, METH_VARARGS, "temporal_forward(x, n, orders, picks, out)"},
    {"rank_major", py_rank_major, METH_VARARGS, "rank_major(frames, order, n, out)"},
    {"to_planes", py_to_planes, METH_VARARGS, "to_planes(residuals, D) -> (bytes, planes)"},
    {"zigzag_histogram", py_zigzag_histogram, METH_VARARGS,
     "zigzag_histogram(residuals, D, cap, counts) -> per-axis bytes of the values >= cap"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_codec", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__codec(void) { return PyModule_Create(&module); }

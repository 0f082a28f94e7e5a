/* Skeleton posing of animkit.anim.skeleton.Skeleton.evaluate in one pass over frames and joints:
 * a clip's TRS keys -> local matrices -> world matrices down the parent chain -> skinning
 * transforms B_i(t) M_i^-1 (RTR4 eq. 4.59), optionally premultiplied by the skeleton's own
 * world transform. NumPy does this as ~10 passes over (F, J, 4, 4) arrays plus one small
 * matmul call per joint; here every matrix stays in cache.
 *
 * The TRS composition repeats animkit.math.quat.to_matrix's arithmetic in its order and scales
 * the rotation's columns as xform.compose_trs does (bit-equal to it). The 4x4 products sum in
 * k order; when every input matrix is affine (last row exactly 0 0 0 1: the composed locals
 * always are, USD's rest, bind and world transforms in practice) they skip the terms that
 * multiply that row's zeros and give the same values (a zero's sign aside). The skeleton's
 * world transform is applied to the roots, so that it reaches every joint down the chain (one
 * product per joint and frame instead of one more on every skinning transform; the twin
 * multiplies it last, which rounds differently only in the last bits). The Python wrapper
 * checks shapes and dtypes; this file re-checks every buffer length and every index it follows.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

/* c = a @ b for row-major 4x4 matrices (c must not alias a or b). */
static inline void mul4(const double *a, const double *b, double *c)
{
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++)
            c[4 * i + j] = a[4 * i] * b[j] + a[4 * i + 1] * b[4 + j] + a[4 * i + 2] * b[8 + j] + a[4 * i + 3] * b[12 + j];
}

/* mul4 for affine a and b (last rows 0 0 0 1): the same sums without the terms that are a
 * product with a zero of b's last row, and the last row written, not computed. */
static inline void mul4_affine(const double *a, const double *b, double *c)
{
    for (int i = 0; i < 3; i++) {
        const double a0 = a[4 * i], a1 = a[4 * i + 1], a2 = a[4 * i + 2];
        for (int j = 0; j < 3; j++) c[4 * i + j] = a0 * b[j] + a1 * b[4 + j] + a2 * b[8 + j];
        c[4 * i + 3] = a0 * b[3] + a1 * b[7] + a2 * b[11] + a[4 * i + 3];
    }
    c[12] = 0.0; c[13] = 0.0; c[14] = 0.0; c[15] = 1.0;
}

/* c = a @ b by mul4_affine or mul4 (a direct call of each, so that both inline). */
static inline void mul(int affine, const double *a, const double *b, double *c)
{
    if (affine)
        mul4_affine(a, b, c);
    else
        mul4(a, b, c);
}

/* Whether each of the ``count`` 4x4 matrices at ``m`` has the last row 0 0 0 1 exactly. */
static int all_affine(const double *m, Py_ssize_t count)
{
    for (Py_ssize_t k = 0; k < count; k++, m += 16)
        if (m[12] != 0.0 || m[13] != 0.0 || m[14] != 0.0 || m[15] != 1.0) return 0;
    return 1;
}

/* m = T R S from translation t (3), quaternion q (x, y, z, w) and scale s (3); the rotation is
 * quat.to_matrix's (eq. 4.45: homogeneous diagonal over n(q)^2, off-diagonals s (q_i q_j -/+
 * q_w q_k), s = 2 / n(q)^2), in the order _quat.c computes it. */
static void compose(const double *t, const double *q, const double *s, double *m)
{
    const double x = q[0], y = q[1], z = q[2], w = q[3];
    const double xx = x * x, yy = y * y, zz = z * z, ww = w * w;
    const double n2 = xx + yy + zz + ww;
    const double f = 2.0 / n2, h = f * 0.5;
    const double xy = x * y, wz = w * z, xz = x * z, wy = w * y, yz = y * z, wx = w * x;
    const double r[9] = {h * ((ww + xx) - (yy + zz)), f * (xy - wz), f * (xz + wy),
                         f * (xy + wz), h * ((ww + yy) - (xx + zz)), f * (yz - wx),
                         f * (xz - wy), f * (yz + wx), h * ((ww + zz) - (xx + yy))};
    for (int i = 0; i < 3; i++) {
        m[4 * i] = r[3 * i] * s[0];
        m[4 * i + 1] = r[3 * i + 1] * s[1];
        m[4 * i + 2] = r[3 * i + 2] * s[2];
        m[4 * i + 3] = t[i];
    }
    m[12] = 0.0; m[13] = 0.0; m[14] = 0.0; m[15] = 1.0;
}

/* mode[j]: 0 = not evaluated (output = fill), 1 = evaluated for its descendants only (output =
 * fill), 2 = evaluated and output. anim_of[j]: the clip joint driving joint j, or -1 (rest).
 * ``world`` holds the frame's world matrices, premultiplied by to_world when it is given. */
static void pose(const double *trans, const double *rot, const double *scale, const long long *keys,
                 const Py_ssize_t *anim_of, const double *rest, const long long *parents,
                 const unsigned char *mode, const double *inv_bind, const double *to_world,
                 Py_ssize_t world_step, const double *fill, double *out, double *world,
                 Py_ssize_t frames, Py_ssize_t joints, Py_ssize_t animated, int affine)
{
    double local[16];
    for (Py_ssize_t f = 0; f < frames; f++) {
        const Py_ssize_t row = (Py_ssize_t)keys[f] * animated;
        const double *top = to_world == NULL ? NULL : to_world + f * world_step;
        double *dst = out + f * joints * 16;
        for (Py_ssize_t j = 0; j < joints; j++) {
            if (mode[j] == 0) continue;
            const Py_ssize_t a = anim_of[j];
            const double *l = rest + 16 * j;
            if (a >= 0) {
                compose(trans + 3 * (row + a), rot + 4 * (row + a), scale + 3 * (row + a), local);
                l = local;
            }
            if (parents[j] >= 0)
                mul(affine, world + 16 * parents[j], l, world + 16 * j);
            else if (top != NULL)
                mul(affine, top, l, world + 16 * j);
            else
                memcpy(world + 16 * j, l, sizeof local);
        }
        for (Py_ssize_t j = 0; j < joints; j++) {
            if (mode[j] != 2)
                memcpy(dst + 16 * j, fill, sizeof local);
            else
                mul(affine, world + 16 * j, inv_bind + 16 * j, dst + 16 * j);
        }
    }
}

static PyObject *fail(Py_buffer *views, int count, const char *message)
{
    for (int i = 0; i < count; i++) PyBuffer_Release(&views[i]);
    PyErr_SetString(PyExc_ValueError, message);
    return NULL;
}

/* skinning_transforms(trans, rot, scale, keys, where, rest, parents, mode, inv_bind, to_world,
 *                     fill, out, keys_count, animated) -> None
 * trans/scale (K, A, 3), rot (K, A, 4) float64; keys (F,) int64 in [0, K); where (A,) int64
 * stored joint of each clip joint; rest/inv_bind (J, 4, 4); parents (J,) int64 with
 * parents[j] < j; mode (J,) uint8; to_world empty, (4, 4) or (F, 4, 4); fill (4, 4);
 * out (F, J, 4, 4). */
static PyObject *py_skinning_transforms(PyObject *self, PyObject *args)
{
    (void)self;
    enum { TRANS, ROT, SCALE, KEYS, WHERE, REST, PARENTS, MODE, INV_BIND, TO_WORLD, FILL, OUT, N };
    Py_buffer v[N];
    Py_ssize_t key_count, animated;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*y*y*y*y*w*nn", &v[TRANS], &v[ROT], &v[SCALE], &v[KEYS],
                          &v[WHERE], &v[REST], &v[PARENTS], &v[MODE], &v[INV_BIND], &v[TO_WORLD],
                          &v[FILL], &v[OUT], &key_count, &animated))
        return NULL;
    const Py_ssize_t d = sizeof(double), joints = v[PARENTS].len / (Py_ssize_t)sizeof(long long);
    const Py_ssize_t frames = v[KEYS].len / (Py_ssize_t)sizeof(long long);
    if (key_count < 1 || animated < 0 || v[TRANS].len != key_count * animated * 3 * d ||
        v[SCALE].len != v[TRANS].len || v[ROT].len != key_count * animated * 4 * d ||
        v[KEYS].len != frames * (Py_ssize_t)sizeof(long long) ||
        v[WHERE].len != animated * (Py_ssize_t)sizeof(long long) ||
        v[PARENTS].len != joints * (Py_ssize_t)sizeof(long long) || v[MODE].len != joints ||
        v[REST].len != joints * 16 * d || v[INV_BIND].len != joints * 16 * d || v[FILL].len != 16 * d ||
        v[OUT].len != frames * joints * 16 * d ||
        (v[TO_WORLD].len != 0 && v[TO_WORLD].len != 16 * d && v[TO_WORLD].len != frames * 16 * d))
        return fail(v, N, "skinning_transforms: buffer sizes do not match the key, joint and frame counts");
    const long long *keys = v[KEYS].buf, *where = v[WHERE].buf, *parents = v[PARENTS].buf;
    const unsigned char *mode = v[MODE].buf;
    for (Py_ssize_t f = 0; f < frames; f++)
        if (keys[f] < 0 || keys[f] >= key_count) return fail(v, N, "skinning_transforms: key index out of range");
    for (Py_ssize_t j = 0; j < joints; j++) {
        /* A joint read for the chain must have its parent evaluated before it. */
        if (mode[j] > 2 || parents[j] < -1 || parents[j] >= j || (mode[j] && parents[j] >= 0 && !mode[parents[j]]))
            return fail(v, N, "skinning_transforms: parents must precede their children and be evaluated");
    }
    Py_ssize_t *anim_of = PyMem_Malloc((size_t)(joints ? joints : 1) * sizeof(Py_ssize_t));
    double *world = PyMem_Malloc((size_t)(joints ? joints : 1) * 16 * sizeof(double));
    if (anim_of == NULL || world == NULL) {
        PyMem_Free(anim_of);
        PyMem_Free(world);
        for (int i = 0; i < N; i++) PyBuffer_Release(&v[i]);
        return PyErr_NoMemory();
    }
    for (Py_ssize_t j = 0; j < joints; j++) anim_of[j] = -1;
    for (Py_ssize_t a = 0; a < animated; a++) {
        if (where[a] < 0 || where[a] >= joints) {
            PyMem_Free(anim_of);
            PyMem_Free(world);
            return fail(v, N, "skinning_transforms: clip joint index out of range");
        }
        anim_of[where[a]] = a; /* a joint named twice takes the last, as NumPy's assignment does */
    }
    const double *to_world = v[TO_WORLD].len ? v[TO_WORLD].buf : NULL;
    const Py_ssize_t world_step = v[TO_WORLD].len == 16 * d ? 0 : 16;
    Py_BEGIN_ALLOW_THREADS
    const int affine = all_affine(v[REST].buf, joints) && all_affine(v[INV_BIND].buf, joints) &&
                       (to_world == NULL || all_affine(to_world, world_step ? frames : 1));
    pose(v[TRANS].buf, v[ROT].buf, v[SCALE].buf, keys, anim_of, v[REST].buf, parents, mode, v[INV_BIND].buf,
         to_world, world_step, v[FILL].buf, v[OUT].buf, world, frames, joints, animated, affine);
    Py_END_ALLOW_THREADS
    PyMem_Free(anim_of);
    PyMem_Free(world);
    for (int i = 0; i < N; i++) PyBuffer_Release(&v[i]);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"skinning_transforms", py_skinning_transforms, METH_VARARGS,
     "skinning_transforms(trans, rot, scale, keys, where, rest, parents, mode, inv_bind, to_world, fill, out,"
     " key_count, animated) -> None"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_pose", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__pose(void) { return PyModule_Create(&module); }

/* Quaternion kernels of animkit.math.quat, one pass over memory instead of ~30 NumPy passes.
 *
 * Each function takes C-contiguous buffers prepared by the Python wrapper (which owns argument
 * checking and dtype rules) and performs exactly the arithmetic of the NumPy twin in the same
 * order, so float32 and float64 results are bit-equal to it (built with -ffp-contract=off).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

/* to_matrix: eq. 4.45, the diagonal in its homogeneous form (w^2 + x^2 - y^2 - z^2) / n^2 and
 * the off-diagonals as s (q_i q_j -/+ q_w q_k), s = 2 / n^2 (see _to_matrix_kernel in quat.py).
 * Returns the index of the first zero quaternion, or -1. */
#define TO_MATRIX(T)                                                                      \
    static Py_ssize_t to_matrix_##T(const T *q, T *m, Py_ssize_t n)                        \
    {                                                                                     \
        Py_ssize_t bad = -1;                                                              \
        for (Py_ssize_t i = 0; i < n; i++, q += 4, m += 9) {                              \
            const T x = q[0], y = q[1], z = q[2], w = q[3];                               \
            const T xx = x * x, yy = y * y, zz = z * z, ww = w * w;                       \
            const T n2 = xx + yy + zz + ww;                                               \
            if (n2 == 0 && bad < 0) bad = i;                                              \
            const T s = (T)2 / n2, h = s * (T)0.5;                                        \
            const T xy = x * y, wz = w * z, xz = x * z, wy = w * y, yz = y * z, wx = w * x; \
            m[0] = h * ((ww + xx) - (yy + zz));                                           \
            m[4] = h * ((ww + yy) - (xx + zz));                                           \
            m[8] = h * ((ww + zz) - (xx + yy));                                           \
            m[1] = s * (xy - wz); m[3] = s * (xy + wz);                                   \
            m[6] = s * (xz - wy); m[2] = s * (xz + wy);                                   \
            m[5] = s * (yz - wx); m[7] = s * (yz + wx);                                   \
        }                                                                                 \
        return bad;                                                                       \
    }

TO_MATRIX(float)
TO_MATRIX(double)

static PyObject *py_to_matrix(PyObject *self, PyObject *args)
{
    Py_buffer q, m;
    int is_double;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*w*p", &q, &m, &is_double)) return NULL;
    const Py_ssize_t item = is_double ? sizeof(double) : sizeof(float);
    const Py_ssize_t n = q.len / (4 * item);
    Py_ssize_t bad = -1;
    if (q.len != n * 4 * item || m.len != n * 9 * item) {
        PyBuffer_Release(&q);
        PyBuffer_Release(&m);
        PyErr_SetString(PyExc_ValueError, "to_matrix: buffers must hold n quaternions and n 3x3 matrices");
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    bad = is_double ? to_matrix_double(q.buf, m.buf, n) : to_matrix_float(q.buf, m.buf, n);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&q);
    PyBuffer_Release(&m);
    return PyLong_FromSsize_t(bad);
}

/* from_matrix: the largest-component method of eqs. 4.47-4.51 as _from_matrix_kernel in quat.py
 * writes it (the "1" of eq. 4.51 is cbrt(det)), for 3x3 matrices whose rows are ``row`` apart
 * (3, or 4 for the upper 3x3 of 4x4 matrices, ``size`` entries per matrix). Returns the index of
 * the first matrix with det <= 0 (a reflection or singular), or -1. NaN propagates. */
#define FROM_MATRIX(T, CBRT, SQRT)                                                                \
    static Py_ssize_t from_matrix_##T(const T *a, T *q, Py_ssize_t n, int row, int size)          \
    {                                                                                             \
        Py_ssize_t bad = -1;                                                                      \
        for (Py_ssize_t i = 0; i < n; i++, a += size, q += 4) {                                   \
            const T m00 = a[0], m01 = a[1], m02 = a[2];                                           \
            const T m10 = a[row], m11 = a[row + 1], m12 = a[row + 2];                             \
            const T m20 = a[2 * row], m21 = a[2 * row + 1], m22 = a[2 * row + 2];                 \
            const T det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20)           \
                          + m02 * (m10 * m21 - m11 * m20);                                        \
            if (det <= 0 && bad < 0) bad = i;                                                     \
            const T one = CBRT(det), trace = m00 + m11 + m22;                                     \
            const T wx = m21 - m12, wy = m02 - m20, wz = m10 - m01;                               \
            const T xy = m01 + m10, xz = m02 + m20, yz = m12 + m21;                               \
            const int big_x = m00 > m11 && m00 > m22 && m00 > trace;                              \
            const int big_y = !big_x && m11 > m22 && m11 > trace;                                 \
            const int big_z = !big_x && !big_y && m22 > trace;                                    \
            T x, y, z, w;                                                                         \
            if (big_x) { x = one + m00 - m11 - m22; y = xy; z = xz; w = wx; }                     \
            else if (big_y) { x = xy; y = one - m00 + m11 - m22; z = yz; w = wy; }                \
            else if (big_z) { x = xz; y = yz; z = one - m00 - m11 + m22; w = wz; }                \
            else { x = wx; y = wy; z = wz; w = one + trace; }                                     \
            const T norm = SQRT(x * x + y * y + z * z + w * w);                                   \
            q[0] = x / norm; q[1] = y / norm; q[2] = z / norm; q[3] = w / norm;                   \
        }                                                                                         \
        return bad;                                                                               \
    }

FROM_MATRIX(float, cbrtf, sqrtf)
FROM_MATRIX(double, cbrt, sqrt)

static PyObject *py_from_matrix(PyObject *self, PyObject *args)
{
    Py_buffer m, q;
    int is_double, row;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*w*pi", &m, &q, &is_double, &row)) return NULL;
    const Py_ssize_t item = is_double ? sizeof(double) : sizeof(float);
    const int size = row * row;
    const Py_ssize_t n = q.len / (4 * item);
    Py_ssize_t bad = -1;
    if ((row != 3 && row != 4) || q.len != n * 4 * item || m.len != n * size * item) {
        PyBuffer_Release(&m);
        PyBuffer_Release(&q);
        PyErr_SetString(PyExc_ValueError, "from_matrix: buffers must hold n 3x3 or 4x4 matrices and n quaternions");
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    bad = is_double ? from_matrix_double(m.buf, q.buf, n, row, size) : from_matrix_float(m.buf, q.buf, n, row, size);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&m);
    PyBuffer_Release(&q);
    return PyLong_FromSsize_t(bad);
}

static PyMethodDef methods[] = {
    {"to_matrix", py_to_matrix, METH_VARARGS,
     "to_matrix(q, out, is_double) -> first index of a zero quaternion or -1"},
    {"from_matrix", py_from_matrix, METH_VARARGS,
     "from_matrix(m, out, is_double, row) -> first index of a matrix with det <= 0 or -1"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_quat", .m_doc = NULL, .m_size = -1, .m_methods = methods,
};

PyMODINIT_FUNC PyInit__quat(void) { return PyModule_Create(&module); }

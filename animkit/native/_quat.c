/* Quaternion kernels of animkit.math.quat, one pass over memory instead of ~30 NumPy passes.
 *
 * Each function takes C-contiguous buffers prepared by the Python wrapper (which owns argument
 * checking and dtype rules) and performs exactly the arithmetic of the NumPy twin in the same
 * order, so float32 and float64 results are bit-equal to it (built with -ffp-contract=off).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

/* to_matrix: eq. 4.45 with s = 2 / n(q)^2, rows written as the 9 entries of a 3x3 matrix.
 * Returns the index of the first zero quaternion, or -1. */
#define TO_MATRIX(T)                                                                      \
    static Py_ssize_t to_matrix_##T(const T *q, T *m, Py_ssize_t n)                        \
    {                                                                                     \
        Py_ssize_t bad = -1;                                                              \
        for (Py_ssize_t i = 0; i < n; i++, q += 4, m += 9) {                              \
            const T x = q[0], y = q[1], z = q[2], w = q[3];                               \
            const T n2 = x * x + y * y + z * z + w * w;                                   \
            if (n2 == 0 && bad < 0) bad = i;                                              \
            const T s = (T)2 / n2;                                                        \
            const T xs = x * s, ys = y * s, zs = z * s;                                   \
            const T xx = x * xs, yy = y * ys, zz = z * zs;                                \
            const T xy = x * ys, xz = x * zs, yz = y * zs;                                \
            const T wx = w * xs, wy = w * ys, wz = w * zs;                                \
            m[0] = 1 - (yy + zz); m[1] = xy - wz;        m[2] = xz + wy;                  \
            m[3] = xy + wz;       m[4] = 1 - (xx + zz);  m[5] = yz - wx;                  \
            m[6] = xz - wy;       m[7] = yz + wx;        m[8] = 1 - (xx + yy);            \
        }                                                                                 \
        return bad;                                                                       \
    }

TO_MATRIX(float)
TO_MATRIX(double)

static PyObject *py_to_matrix(PyObject *self, PyObject *args)
{
    Py_buffer q, m;
    int is_double;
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

static PyMethodDef methods[] = {
    {"to_matrix", py_to_matrix, METH_VARARGS,
     "to_matrix(q, out, is_double) -> first index of a zero quaternion or -1"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_quat", NULL, -1, methods};

PyMODINIT_FUNC PyInit__quat(void) { return PyModule_Create(&module); }

/* Quaternion kernels of animkit.math.quat, one pass over memory instead of ~30 NumPy passes.
 *
 * Each function takes C-contiguous buffers prepared by the Python wrapper (which owns argument
 * checking and dtype rules) and performs exactly the arithmetic of the NumPy twin in the same
 * order, so float32 and float64 results are bit-equal to it (built with -ffp-contract=off).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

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

static PyMethodDef methods[] = {
    {"to_matrix", py_to_matrix, METH_VARARGS,
     "to_matrix(q, out, is_double) -> first index of a zero quaternion or -1"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = "_quat", .m_doc = NULL, .m_size = -1, .m_methods = methods,
};

PyMODINIT_FUNC PyInit__quat(void) { return PyModule_Create(&module); }

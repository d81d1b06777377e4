/* Compiled kernel of the RBF network's hot path (fmu_controller.rbf), optional.
 *
 * A CPython extension module (numpy C API) built at FMU build time (and, in a source
 * checkout, on first use: fmu_controller/native.py); without it the numpy code of rbf.py
 * runs. Arrays must be float64, C-contiguous and of the network's shapes; anything else
 * is a ValueError, and rbf.py then uses numpy. Element-wise operations are those of
 * rbf.py in the same order, compiled without floating-point contraction
 * (native.COMPILE_FLAGS), so they round identically; the sums (numpy's BLAS dot
 * products) run here in index order and exp is libm's, so phi, tau_NN, ||W|| and the
 * updates agree with numpy to a few units in the last place, not bit for bit
 * (tests/test_native_kernels.py bounds it). docs/design.md, sections 3 and 7.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#define M 8   /* network inputs, rbf.N_INPUTS */

/* the data of a float64 C-contiguous (n, cols) array (cols 0: shape (n,)), else ValueError */
static double *data(PyObject *obj, npy_intp n, npy_intp cols, const char *what)
{
    PyArrayObject *a = (PyArrayObject *)obj;
    if (!PyArray_Check(obj) || PyArray_TYPE(a) != NPY_DOUBLE || !PyArray_IS_C_CONTIGUOUS(a)
            || PyArray_NDIM(a) != (cols ? 2 : 1) || PyArray_DIM(a, 0) != n
            || (cols && PyArray_DIM(a, 1) != cols)) {
        PyErr_Format(PyExc_ValueError, "%s must be a C-contiguous float64 array of shape "
                     "(%zd%s)", what, (Py_ssize_t)n, cols == 2 ? ", 2" : cols ? ", 8" : ",");
        return NULL;
    }
    return (double *)PyArray_DATA(a);
}

/* the n floats of a tuple (ValueError otherwise) */
static int read_tuple(PyObject *t, double *out, Py_ssize_t n)
{
    Py_ssize_t i;
    if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != n) {
        PyErr_Format(PyExc_ValueError, "expected a tuple of %zd numbers", n);
        return -1;
    }
    for (i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(t, i));
        if (out[i] == -1.0 && PyErr_Occurred()) {
            PyErr_Clear();
            PyErr_Format(PyExc_ValueError, "item %zd of the tuple is not a number", i);
            return -1;
        }
    }
    return 0;
}

static npy_intp rows(PyObject *obj)
{
    if (!PyArray_Check(obj) || PyArray_NDIM((PyArrayObject *)obj) < 1) {
        PyErr_SetString(PyExc_ValueError, "expected a numpy array");
        return -1;
    }
    return PyArray_DIM((PyArrayObject *)obj, 0);
}

/* finite_sum(W, c, sigma) -> ||W||^2 + sum(c * sigma), in index order (rbf.is_finite) */
static PyObject *finite_sum(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    const double *W, *c, *sg;
    double acc = 0.0;
    npy_intp n, i;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "finite_sum(W, c, sigma)");
        return NULL;
    }
    if ((n = rows(args[1])) < 0 || !(W = data(args[0], n, 2, "W"))
            || !(c = data(args[1], n, M, "c")) || !(sg = data(args[2], n, M, "sigma")))
        return NULL;
    for (i = 0; i < 2 * n; i++) acc += W[i] * W[i];
    for (i = 0; i < n * M; i++) acc += c[i] * sg[i];
    return PyFloat_FromDouble(acc);
}

/* hidden(x, c, sigma, W) -> (phi, Z, tau_nn1, tau_nn2, ||W||^2); x a tuple or array of 8 */
static PyObject *hidden(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    const double *c, *sg, *W;
    double x[M], *Z, *phi, t1 = 0.0, t2 = 0.0, wsq = 0.0;
    PyObject *oZ, *ophi;
    npy_intp n, j, dims[2];
    int k;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "hidden(x, c, sigma, W)");
        return NULL;
    }
    if (PyTuple_Check(args[0])) {
        if (read_tuple(args[0], x, M) < 0) return NULL;
    } else {
        const double *xa = data(args[0], M, 0, "x");
        if (!xa) return NULL;
        memcpy(x, xa, sizeof x);
    }
    if ((n = rows(args[1])) < 0 || !(c = data(args[1], n, M, "c"))
            || !(sg = data(args[2], n, M, "sigma")) || !(W = data(args[3], n, 2, "W")))
        return NULL;
    dims[0] = n;
    dims[1] = M;
    if (!(oZ = PyArray_SimpleNew(2, dims, NPY_DOUBLE))) return NULL;
    if (!(ophi = PyArray_SimpleNew(1, dims, NPY_DOUBLE))) { Py_DECREF(oZ); return NULL; }
    Z = (double *)PyArray_DATA((PyArrayObject *)oZ);
    phi = (double *)PyArray_DATA((PyArrayObject *)ophi);
    for (j = 0; j < n; j++) {
        double acc = 0.0;
        for (k = 0; k < M; k++) {
            double z = (x[k] - c[j * M + k]) / sg[j * M + k];
            Z[j * M + k] = z;
            acc += (z * z) * -0.5;
        }
        phi[j] = exp(acc);
        t1 += phi[j] * W[2 * j];
        t2 += phi[j] * W[2 * j + 1];
        wsq += W[2 * j] * W[2 * j] + W[2 * j + 1] * W[2 * j + 1];
    }
    return Py_BuildValue("(NNddd)", ophi, oZ, t1, t2, wsq);
}

/* euler(W, c, sigma, phi, Z, coef) -> (W2, c2, sigma2), new arrays
 * coef = (s1, s2, leak, h, K1, K2, K3, sigma_min, adapt_centres, adapt_widths), a tuple;
 * a law that is off returns its input array itself (as rbf.euler_step does). */
static PyObject *euler(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    const double *W, *c, *sg, *phi, *Z;
    double *W2, *c2 = NULL, *s2 = NULL, q[10];
    PyObject *oW2, *oc2, *os2;
    npy_intp n, j, dims[2];
    int k, ac, as;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "euler(W, c, sigma, phi, Z, coef)");
        return NULL;
    }
    if ((n = rows(args[3])) < 0 || !(W = data(args[0], n, 2, "W"))
            || !(c = data(args[1], n, M, "c")) || !(sg = data(args[2], n, M, "sigma"))
            || !(phi = data(args[3], n, 0, "phi")) || !(Z = data(args[4], n, M, "Z"))
            || read_tuple(args[5], q, 10) < 0)
        return NULL;
    ac = q[8] != 0.0;
    as = q[9] != 0.0;
    dims[0] = n;
    dims[1] = 2;
    oW2 = PyArray_SimpleNew(2, dims, NPY_DOUBLE);
    dims[1] = M;
    oc2 = ac ? PyArray_SimpleNew(2, dims, NPY_DOUBLE) : (Py_INCREF(args[1]), args[1]);
    os2 = as ? PyArray_SimpleNew(2, dims, NPY_DOUBLE) : (Py_INCREF(args[2]), args[2]);
    if (!oW2 || !oc2 || !os2) {
        Py_XDECREF(oW2); Py_XDECREF(oc2); Py_XDECREF(os2);
        return NULL;
    }
    W2 = (double *)PyArray_DATA((PyArrayObject *)oW2);
    if (ac) c2 = (double *)PyArray_DATA((PyArrayObject *)oc2);
    if (as) s2 = (double *)PyArray_DATA((PyArrayObject *)os2);
    {
        const double sa = q[0], sb = q[1], leak = q[2], h = q[3];
        const double hk1 = h * q[4], hk2 = h * q[5], hk3 = h * q[6], smin = q[7];
        const double d1 = 1.0 - hk1 * leak, d2 = 1.0 - hk2 * leak, d3 = 1.0 - hk3 * leak;
        for (j = 0; j < n; j++) {
            /* F_W = phi s' (26); X + h K (F - leak X) as rbf.leaky_euler rounds it */
            W2[2 * j] = phi[j] * sa * hk1 + W[2 * j] * d1;
            W2[2 * j + 1] = phi[j] * sb * hk1 + W[2 * j + 1] * d1;
        }
        if (ac || as) {
            for (j = 0; j < n; j++) {
                /* u_j = phi_j (W s)_j; (H W s)_jk = u_j Z_jk / sigma_jk (27), (Q W s) = that Z_jk (28) */
                const double u = phi[j] * (W[2 * j] * sa + W[2 * j + 1] * sb);
                const double *zj = Z + j * M, *sj = sg + j * M;
                if (ac) {
                    const double *cj = c + j * M;
                    double *c2j = c2 + j * M;
                    for (k = 0; k < M; k++) c2j[k] = u * (zj[k] / sj[k]) * hk2 + cj[k] * d2;
                }
                if (as) {
                    double *s2j = s2 + j * M;
                    for (k = 0; k < M; k++) {
                        double s = (u * (zj[k] / sj[k]) * zj[k]) * hk3 + sj[k] * d3;
                        s2j[k] = s < smin ? smin : s;     /* np.maximum keeps NaN */
                    }
                }
            }
        }
    }
    return Py_BuildValue("(NNN)", oW2, oc2, os2);
}

static PyMethodDef methods[] = {
    {"hidden", (PyCFunction)(void (*)(void))hidden, METH_FASTCALL,
     "hidden(x, c, sigma, W) -> (phi, Z, tau_nn1, tau_nn2, ||W||^2)"},
    {"euler", (PyCFunction)(void (*)(void))euler, METH_FASTCALL,
     "euler(W, c, sigma, phi, Z, coef) -> (W2, c2, sigma2): one Euler step of eqs 26-28"},
    {"finite_sum", (PyCFunction)(void (*)(void))finite_sum, METH_FASTCALL,
     "finite_sum(W, c, sigma) -> ||W||^2 + sum(c * sigma)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel", NULL, -1, methods};

PyMODINIT_FUNC PyInit__kernel(void)
{
    import_array();     /* an incompatible numpy: ImportError, native.load falls back */
    return PyModule_Create(&module);
}

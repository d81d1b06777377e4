/* Compiled kernel of the RBF network's hot path (fmu_controller.rbf), optional.
 *
 * A CPython extension module built at FMU build time (and, in a source checkout, on
 * first use: fmu_controller/native.py); without it the numpy code of rbf.py runs.
 * Arrays are passed through the buffer protocol (float64, C-contiguous; anything else
 * is a ValueError, and rbf.py then uses numpy). Element-wise operations are those of
 * rbf.py in the same order, compiled without floating-point contraction
 * (native.COMPILE_FLAGS), so they round identically; the sums (numpy's BLAS dot
 * products) run here in index order and exp is libm's, so phi, tau_NN, ||W|| and
 * the updates agree with numpy to a few units in the last place, not bit for bit
 * (tests/test_native_kernels.py bounds it). docs/design.md, section 3.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define M 8   /* network inputs, rbf.N_INPUTS */

typedef struct { Py_buffer b[9]; int n; } views;   /* at most 9 arrays per call */

static void release(views *v) { int i; for (i = 0; i < v->n; i++) PyBuffer_Release(&v->b[i]); v->n = 0; }

/* a float64 C-contiguous buffer of exactly `count` items */
static double *get(views *v, PyObject *obj, Py_ssize_t count, int writable, const char *what)
{
    Py_buffer *b = &v->b[v->n];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, b, flags) < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s must be a C-contiguous float64 array", what);
        return NULL;
    }
    v->n++;
    if (b->itemsize != 8 || b->format == NULL || strcmp(b->format, "d") != 0
            || b->len != count * 8) {
        PyErr_Format(PyExc_ValueError, "%s must hold %zd float64 values", what, count);
        return NULL;
    }
    return (double *)b->buf;
}

/* hidden(x, c, sigma, W, Z, phi) -> (tau_nn1, tau_nn2, ||W||^2); writes Z (N, m) and phi (N,) */
static PyObject *hidden(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    views v = {.n = 0};
    const double *x, *c, *sg, *W;
    double *Z, *phi, t1 = 0.0, t2 = 0.0, wsq = 0.0;
    Py_ssize_t n, j;
    int k;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "hidden(x, c, sigma, W, Z, phi)");
        return NULL;
    }
    n = PyObject_Length(args[5]);
    if (n < 0) return NULL;
    if (!(x = get(&v, args[0], M, 0, "x")) || !(c = get(&v, args[1], n * M, 0, "c"))
            || !(sg = get(&v, args[2], n * M, 0, "sigma")) || !(W = get(&v, args[3], n * 2, 0, "W"))
            || !(Z = get(&v, args[4], n * M, 1, "Z")) || !(phi = get(&v, args[5], n, 1, "phi"))) {
        release(&v);
        return NULL;
    }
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
    release(&v);
    return Py_BuildValue("(ddd)", t1, t2, wsq);
}

/* euler(W, c, sigma, phi, Z, coef, W2, c2, sigma2) -> None
 * coef = (s1, s2, leak, h, K1, K2, K3, sigma_min, adapt_centres, adapt_widths);
 * writes W2 always, c2 / sigma2 only when that law is on. */
static PyObject *euler(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    views v = {.n = 0};
    const double *W, *c, *sg, *phi, *Z, *q;
    double *W2, *c2 = NULL, *s2 = NULL;
    Py_ssize_t n, j;
    int k, ac, as;
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "euler(W, c, sigma, phi, Z, coef, W2, c2, sigma2)");
        return NULL;
    }
    n = PyObject_Length(args[3]);
    if (n < 0) return NULL;
    if (!(W = get(&v, args[0], n * 2, 0, "W")) || !(c = get(&v, args[1], n * M, 0, "c"))
            || !(sg = get(&v, args[2], n * M, 0, "sigma")) || !(phi = get(&v, args[3], n, 0, "phi"))
            || !(Z = get(&v, args[4], n * M, 0, "Z")) || !(q = get(&v, args[5], 10, 0, "coef"))
            || !(W2 = get(&v, args[6], n * 2, 1, "W2"))) {
        release(&v);
        return NULL;
    }
    ac = q[8] != 0.0;
    as = q[9] != 0.0;
    if ((ac && !(c2 = get(&v, args[7], n * M, 1, "c2")))
            || (as && !(s2 = get(&v, args[8], n * M, 1, "sigma2")))) {
        release(&v);
        return NULL;
    }
    {
        const double sa = q[0], sb = q[1], leak = q[2], h = q[3];
        const double hk1 = h * q[4], hk2 = h * q[5], hk3 = h * q[6], smin = q[7];
        const double d1 = 1.0 - hk1 * leak, d2 = 1.0 - hk2 * leak, d3 = 1.0 - hk3 * leak;
        for (j = 0; j < n; j++) {
            /* F_W = phi s' (26); X + h K (F - leak X) as rbf.leaky_euler rounds it */
            W2[2 * j] = phi[j] * sa * hk1 + W[2 * j] * d1;
            W2[2 * j + 1] = phi[j] * sb * hk1 + W[2 * j + 1] * d1;
            if (ac || as) {
                /* u_j = phi_j (W s)_j; (H W s)_jk = u_j Z_jk / sigma_jk (27), (Q W s) = that Z_jk (28) */
                double u = phi[j] * (W[2 * j] * sa + W[2 * j + 1] * sb);
                for (k = 0; k < M; k++) {
                    Py_ssize_t i = j * M + k;
                    double jc = u * (Z[i] / sg[i]);
                    if (ac) c2[i] = jc * hk2 + c[i] * d2;
                    if (as) {
                        double s = (jc * Z[i]) * hk3 + sg[i] * d3;
                        s2[i] = s < smin ? smin : s;      /* np.maximum keeps NaN */
                    }
                }
            }
        }
    }
    release(&v);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"hidden", (PyCFunction)(void (*)(void))hidden, METH_FASTCALL,
     "hidden(x, c, sigma, W, Z, phi) -> (tau_nn1, tau_nn2, ||W||^2)"},
    {"euler", (PyCFunction)(void (*)(void))euler, METH_FASTCALL,
     "euler(W, c, sigma, phi, Z, coef, W2, c2, sigma2): one Euler step of eqs 26-28"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel", NULL, -1, methods};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }

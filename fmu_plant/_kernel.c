/* Compiled kernel of fmu_plant.dynamics.advance (RK4 sub-steps of eqs 1-2), optional.
 *
 * A CPython extension module built at FMU build time (and, in a source checkout, on
 * first use: fmu_plant/native.py); without it the pure-Python code of dynamics.py runs.
 * It evaluates the same expressions as dynamics.derivative and dynamics.rk4_step, in the
 * same order, with the same libm sin/cos that Python's math module calls, and is
 * compiled without floating-point contraction (native.COMPILE_FLAGS), so the state it
 * returns is bit-identical to the pure-Python one (tests/test_native_kernels.py).
 * docs/design.md, section 2 (model), section 5 (doStep).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

/* Model constants, in the order of dynamics.KERNEL_CONSTANTS */
enum { G00, G11, G22, W01, W02, W12, K1, K2, B1, B2, JM1, JM2, N_CONST };
#define N_STATE 10

static void derivative(const double *y, const double *u, const double *m, double *f)
{
    double q1 = y[1], q2 = y[2], p0 = y[3], v1 = y[4], v2 = y[5];
    double s1 = sin(q1), c1 = cos(q1), s2 = sin(q2), c2 = cos(q2);
    double s12 = sin(q1 + q2), c12 = cos(q1 + q2);
    double B = m[W01] * c1, C = m[W02] * c12, E = m[W12] * c2;
    double col1 = B + m[G11] + E;
    double col2 = C + E + m[G22];
    double w0 = (p0 - v1 * (col1 + col2) - v2 * col2) / (m[G00] + B + C + col1 + col2);
    double w1 = w0 + v1, w2 = w1 + v2;
    double z1 = m[K1] * (y[6] - y[1]) + m[B1] * (y[8] - y[4]);
    double z2 = m[K2] * (y[7] - y[2]) + m[B2] * (y[9] - y[5]);
    double zl1 = z1 + u[2], zl2 = z2 + u[3];
    double w0s = w0 * w0, w1s = w1 * w1, w2s = w2 * w2;
    double r0 = -zl1 + m[W01] * s1 * w1s + m[W02] * s12 * w2s;
    double r1 = zl1 - zl2 - m[W01] * s1 * w0s + m[W12] * s2 * w2s;
    double r2 = zl2 - m[W02] * s12 * w0s - m[W12] * s2 * w1s;
    double A = m[G00], D = m[G11], F = m[G22];
    double i00 = D * F - E * E, i01 = C * E - B * F, i02 = B * E - C * D;
    double i11 = A * F - C * C, i12 = B * C - A * E, i22 = A * D - B * B;
    double inv = 1.0 / (A * i00 + B * i01 + C * i02);
    double a0 = (i00 * r0 + i01 * r1 + i02 * r2) * inv;
    double a1 = (i01 * r0 + i11 * r1 + i12 * r2) * inv;
    double a2 = (i02 * r0 + i12 * r1 + i22 * r2) * inv;
    f[0] = w0; f[1] = v1; f[2] = v2; f[3] = 0.0; f[4] = a1 - a0; f[5] = a2 - a1;
    f[6] = y[8]; f[7] = y[9];
    f[8] = (u[0] - z1) / m[JM1]; f[9] = (u[1] - z2) / m[JM2];
}

static void rk4_step(double *y, double h, const double *u, const double *m)
{
    double k1[N_STATE], k2[N_STATE], k3[N_STATE], k4[N_STATE], t[N_STATE];
    double hh = 0.5 * h, h6 = h / 6.0;
    int i;
    derivative(y, u, m, k1);
    for (i = 0; i < N_STATE; i++) t[i] = y[i] + hh * k1[i];
    derivative(t, u, m, k2);
    for (i = 0; i < N_STATE; i++) t[i] = y[i] + hh * k2[i];
    derivative(t, u, m, k3);
    for (i = 0; i < N_STATE; i++) t[i] = y[i] + h * k3[i];
    derivative(t, u, m, k4);
    for (i = 0; i < N_STATE; i++) y[i] = y[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
}

static int read_doubles(PyObject *seq, double *out, Py_ssize_t n, const char *what)
{
    PyObject *fast = PySequence_Fast(seq, what);
    Py_ssize_t i;
    if (fast == NULL) return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s must have %zd items", what, n);
        Py_DECREF(fast);
        return -1;
    }
    for (i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast, i));
        if (out[i] == -1.0 && PyErr_Occurred()) { Py_DECREF(fast); return -1; }
    }
    Py_DECREF(fast);
    return 0;
}

/* advance(y, n, h, tau1, tau2, d1, d2, constants) -> new state tuple after n RK4 steps of h */
static PyObject *advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double y[N_STATE], u[4], m[N_CONST], h;
    long n, k;
    int i;
    PyObject *res;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "advance(y, n, h, tau1, tau2, d1, d2, constants)");
        return NULL;
    }
    if (read_doubles(args[0], y, N_STATE, "the state y") < 0) return NULL;
    n = PyLong_AsLong(args[1]);
    if (n == -1 && PyErr_Occurred()) return NULL;
    h = PyFloat_AsDouble(args[2]);
    for (i = 0; i < 4; i++) u[i] = PyFloat_AsDouble(args[3 + i]);
    if (PyErr_Occurred()) return NULL;
    if (read_doubles(args[7], m, N_CONST, "the model constants") < 0) return NULL;
    for (k = 0; k < n; k++) rk4_step(y, h, u, m);
    res = PyTuple_New(N_STATE);
    if (res == NULL) return NULL;
    for (i = 0; i < N_STATE; i++) {
        PyObject *v = PyFloat_FromDouble(y[i]);
        if (v == NULL) { Py_DECREF(res); return NULL; }
        PyTuple_SET_ITEM(res, i, v);
    }
    return res;
}

static PyMethodDef methods[] = {
    {"advance", (PyCFunction)(void (*)(void))advance, METH_FASTCALL,
     "advance(y, n, h, tau1, tau2, d1, d2, constants): n RK4 steps of h with inputs held"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel", NULL, -1, methods};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }

/* One sample period of the built-in plants, the same RK4 as hil/sim/plant.py, in C.
 *
 * hil/sim/plant.py (PlantSimulator._rk4) is the definition; this is its fast path for the
 * built-in models (system17, system21) under a fault profile of built-in pieces, and gives
 * the same bits: every expression below is evaluated in the order Python evaluates the
 * same expression there (left to right, the same parentheses), with the C library's exp and
 * sin that Python's math module calls, and without contraction into fused multiply-adds
 * (built with -ffp-contract=off). tests/test_native_plant.py compares the two bit for bit.
 * Overflow gives inf here where Python's math.exp raises; the caller sees a non-finite state
 * and explains it by the Python path, as it does any other.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define PIECE_FIELDS 11 /* kind, start, end, value, slope, amplitude, period, phase, offset, f0, f1 */
enum { CONSTANT = 0, RAMP = 1, CHIRP = 2, SINE = 3 };
enum { SYSTEM17 = 17, SYSTEM21 = 21 };

static const double PI = 3.141592653589793; /* math.pi */

static double piece_at(const double *p, double t) {
    double start = p[1], end = p[2];
    if (t < start || t >= end) return 0.0;
    switch ((int)p[0]) {
    case CONSTANT:
        return p[3];
    case RAMP:
        return p[8] + p[4] * (t - start);
    case CHIRP: {
        double tau = t - start;
        double sweep = (p[10] - p[9]) / (2.0 * (end - start));
        return p[8] + p[5] * sin(2.0 * PI * (p[9] * tau + sweep * tau * tau) + p[7]);
    }
    default: /* SINE */
        return p[8] + p[5] * sin((t - start) * (2.0 * PI / p[6]) + p[7]);
    }
}

static double fault_at(const double *pieces, Py_ssize_t count, double t) {
    double total = 0.0;
    for (Py_ssize_t i = 0; i < count; i++) {
        const double *p = pieces + i * PIECE_FIELDS;
        if (p[1] <= t && t < p[2]) total += piece_at(p, t);
    }
    return total;
}

static double drift(int model, double x1, double x2) {
    if (model == SYSTEM17) return -2.0 * x1 - x2 + exp(x1);
    return -x1 - 3.0 * x2 + exp(0.8 * x1);
}

/* period(model, pieces, x1, x2, u, base, n, h, g, q) -> (x1, x2): substeps base .. base + n - 1,
 * of the model's drift scaled by g and its (unit) input gain by q, as hil.sim.plant.scaled_model. */
static PyObject *period(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "period() takes 10 arguments");
        return NULL;
    }
    int model = (int)PyLong_AsLong(args[0]);
    Py_buffer buf;
    if (PyObject_GetBuffer(args[1], &buf, PyBUF_SIMPLE) < 0) return NULL;
    double x1 = PyFloat_AsDouble(args[2]), x2 = PyFloat_AsDouble(args[3]), u = PyFloat_AsDouble(args[4]);
    long long base = PyLong_AsLongLong(args[5]), n = PyLong_AsLongLong(args[6]);
    double h = PyFloat_AsDouble(args[7]), g = PyFloat_AsDouble(args[8]), q = PyFloat_AsDouble(args[9]);
    if (PyErr_Occurred()) {
        PyBuffer_Release(&buf);
        return NULL;
    }
    if ((model != SYSTEM17 && model != SYSTEM21) || buf.len % (PIECE_FIELDS * sizeof(double)) != 0) {
        PyBuffer_Release(&buf);
        PyErr_SetString(PyExc_ValueError, "period(): unknown model or malformed pieces");
        return NULL;
    }
    const double *pieces = (const double *)buf.buf;
    Py_ssize_t count = buf.len / (Py_ssize_t)(PIECE_FIELDS * sizeof(double));
    /* Python's q * Q(x) with Q(x) = 1.0 (both built-in models have the unit input gain) is q. */
    double half = 0.5 * h;
    for (long long j = 0; j < n; j++) {
        double t0 = (double)(base + j) * h;
        double tm = t0 + half;
        double t1 = (double)(base + j + 1) * h;
        double fm = fault_at(pieces, count, tm);
        double a1 = x2 + fault_at(pieces, count, t0);
        double b1 = g * drift(model, x1, x2) + q * u;
        double y1 = x1 + half * a1, y2 = x2 + half * b1;
        double a2 = y2 + fm;
        double b2 = g * drift(model, y1, y2) + q * u;
        y1 = x1 + half * a2;
        y2 = x2 + half * b2;
        double a3 = y2 + fm;
        double b3 = g * drift(model, y1, y2) + q * u;
        y1 = x1 + h * a3;
        y2 = x2 + h * b3;
        double a4 = y2 + fault_at(pieces, count, t1);
        double b4 = g * drift(model, y1, y2) + q * u;
        x1 += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        x2 += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
    }
    PyBuffer_Release(&buf);
    return Py_BuildValue("(dd)", x1, x2);
}

static PyMethodDef methods[] = {
    {"period", (PyCFunction)(void (*)(void))period, METH_FASTCALL,
     "period(model, pieces, x1, x2, u, base, n, h, g, q) -> (x1, x2): one sample period of RK4."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_native", NULL, -1, methods};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&module); }

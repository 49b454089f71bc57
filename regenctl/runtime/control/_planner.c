/*
 * The planners' cost of resistance trajectories, compiled: the same arithmetic as
 * regenctl.runtime.control.planner.costs_numpy (the reference, and the fallback where this
 * module is not built), one trajectory at a time instead of one period at a time.
 *
 * trajectories(r0_ohm, step_ohm, targets, switch_row, switch_k, switch_to, out) -> None
 *
 *   the planners' resistance trajectories (planner.trajectories_numpy), a trajectory a row of
 *   out (float64, (len(targets) + len(switch_row)) x n): row i < len(targets) moves from r0 at
 *   step_ohm a period towards targets[i] and holds it; switching row i follows row
 *   switch_row[i] for switch_k[i] periods, then moves towards switch_to[i] and holds it (the
 *   switch arrays are float64 holding integers).
 *
 * costs(rtraj, wv, coef, mat, lin, friction_n, x1_m, x2_mps, out) -> None
 *
 *   rtraj  float64, C-contiguous, P * n   the resistances (Ohm), a trajectory a row
 *   wv     float64, n                     the floor velocity over each period (m/s)
 *   coef   float64, 14                    ak bk ck ac bc cc (Eq. 11, 12), Phi_hh Phi_hz
 *                                         Phi_zh Phi_zz, Gamma_h Gamma_z, G_w,h G_w,z
 *   mat    float64, nv * nv               the quadratic form M over v (symmetric)
 *   lin    float64, nv                    its linear term l
 *   out    float64, writable, P           v'Mv + 2 l'v of each trajectory
 *
 * with v = [h_1, zs'_1, ..., h_n, zs'_n, u_0..u_(n-1)] (nv = 3 n) or, with friction_n > 0,
 * followed by f_r,0..f_r,(n-1) (nv = 4 n). The seat is stepped as in the reference:
 *   u_j  = dc(R_j) (zv'_j - zs'_j) - dk(R_j) h_j                          (Eq. 24)
 *   fr_j = -friction_n tanh(200 (zs'_j - zv'_j))     (tanh from exp: fast_tanh)
 *   h_(j+1)  = Phi_hh h_j + Phi_hz zs'_j + Gamma_h (u_j + fr_j) + G_w,h zv'_j
 *   zs'_(j+1) = Phi_zh h_j + Phi_zz zs'_j + Gamma_z (u_j + fr_j) + G_w,z zv'_j
 *
 * The GIL is held throughout: the call takes tens of microseconds, and giving the GIL away
 * could make the control thread wait a switch interval (5 ms) to get it back.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define MAX_NV 256
#define SMOOTH_PER_MPS 200.0

/* tanh from one exp: 1.5 times as fast as glibc's tanh here, within 4e-16 of it; exactly +-1
 * beyond |x| = 20 (where tanh rounds to +-1 anyway and exp would overflow) */
static inline double
fast_tanh(double x)
{
    if (x > 20.0)
        return 1.0;
    if (x < -20.0)
        return -1.0;
    return 1.0 - 2.0 / (exp(2.0 * x) + 1.0);
}

static int
get_doubles(PyObject *obj, Py_buffer *view, int writable, const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s float64 array", name,
                     writable ? " writable" : "");
        return -1;
    }
    if (view->itemsize != (Py_ssize_t)sizeof(double) || view->format == NULL
        || strcmp(view->format, "d") != 0) {
        PyErr_Format(PyExc_TypeError, "%s must be float64, got format %s", name,
                     view->format ? view->format : "?");
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static PyObject *
planner_costs(PyObject *Py_UNUSED(module), PyObject *const *args, Py_ssize_t nargs)
{
    static const char *names[] = {"rtraj", "wv", "coef", "mat", "lin", "out"};
    Py_buffer b[6];
    PyObject *objs[6];
    int got = 0;
    PyObject *result = NULL;
    double friction_n, x1, x2;

    if (nargs != 9) {
        PyErr_Format(PyExc_TypeError,
                     "costs(rtraj, wv, coef, mat, lin, friction_n, x1_m, x2_mps, out) takes 9 "
                     "arguments, got %zd", nargs);
        return NULL;
    }
    objs[0] = args[0];
    objs[1] = args[1];
    objs[2] = args[2];
    objs[3] = args[3];
    objs[4] = args[4];
    objs[5] = args[8];
    friction_n = PyFloat_AsDouble(args[5]);
    x1 = PyFloat_AsDouble(args[6]);
    x2 = PyFloat_AsDouble(args[7]);
    if (PyErr_Occurred())
        return NULL;
    for (got = 0; got < 6; got++)
        if (get_doubles(objs[got], &b[got], got == 5, names[got]) < 0)
            goto done;

    {
        const Py_ssize_t n = b[1].len / (Py_ssize_t)sizeof(double);
        const Py_ssize_t n_p = b[5].len / (Py_ssize_t)sizeof(double);
        const int fr_on = friction_n > 0.0;
        const Py_ssize_t nv = (fr_on ? 4 : 3) * n;
        const double *rt = (const double *)b[0].buf;
        const double *wv = (const double *)b[1].buf;
        const double *c = (const double *)b[2].buf;
        const double *mat = (const double *)b[3].buf;
        const double *lin = (const double *)b[4].buf;
        double *out = (double *)b[5].buf;
        double v[MAX_NV], y[MAX_NV];

        if (n < 1 || n > MAX_NV / 4) {
            PyErr_Format(PyExc_ValueError, "wv must hold 1 to %d periods, got %zd",
                         MAX_NV / 4, n);
            goto done;
        }
        if (b[0].len != n * n_p * (Py_ssize_t)sizeof(double)) {
            PyErr_Format(PyExc_ValueError, "rtraj must hold len(out) * len(wv) = %zd values",
                         n * n_p);
            goto done;
        }
        if (b[2].len != 14 * (Py_ssize_t)sizeof(double)) {
            PyErr_SetString(PyExc_ValueError, "coef must hold 14 values");
            goto done;
        }
        if (b[3].len != nv * nv * (Py_ssize_t)sizeof(double)
            || b[4].len != nv * (Py_ssize_t)sizeof(double)) {
            PyErr_Format(PyExc_ValueError,
                         "mat and lin must be %zd x %zd and %zd for %zd periods%s", nv, nv, nv,
                         n, fr_on ? " with friction" : "");
            goto done;
        }
        {
            const double ak = c[0], bk = c[1], ck = c[2], ac = c[3], bc = c[4], cc = c[5];
            const double phh = c[6], phz = c[7], pzh = c[8], pzz = c[9];
            const double gh = c[10], gz = c[11], wh = c[12], wz = c[13];
            const double fr0 = fr_on ? -friction_n * fast_tanh((x2 - wv[0]) * SMOOTH_PER_MPS) : 0.0;
            for (Py_ssize_t p = 0; p < n_p; p++) {
                const double *r = rt + p * n;
                double h = x1, z = x2, cost = 0.0;
                for (Py_ssize_t j = 0; j < n; j++) {
                    const double dk = ak / (bk + r[j]) + ck;
                    const double dc = ac / (bc + r[j]) + cc;
                    const double w = wv[j];
                    const double u = dc * w - dc * z - dk * h;
                    double f = u;
                    if (fr_on) {
                        /* the first period's is the same for every trajectory */
                        const double fr = j == 0 ? fr0 : -friction_n * fast_tanh((z - w) * SMOOTH_PER_MPS);
                        v[3 * n + j] = fr;
                        f += fr;
                    }
                    v[2 * n + j] = u;
                    {
                        const double hn = phh * h + phz * z + gh * f + wh * w;
                        const double zn = pzh * h + pzz * z + gz * f + wz * w;
                        h = hn;
                        z = zn;
                    }
                    v[2 * j] = h;
                    v[2 * j + 1] = z;
                }
                /* y = M v as a sum of M's rows scaled by v_i: independent lanes the compiler
                 * vectorises, where a dot product per row is one chain of dependent adds */
                memset(y, 0, (size_t)nv * sizeof(double));
                for (Py_ssize_t i = 0; i < nv; i++) {
                    const double *row = mat + i * nv;
                    const double vi = v[i];
                    for (Py_ssize_t k = 0; k < nv; k++)
                        y[k] += row[k] * vi;
                }
                for (Py_ssize_t k = 0; k < nv; k++)
                    cost += (y[k] + 2.0 * lin[k]) * v[k];
                out[p] = cost;
            }
        }
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    for (int i = 0; i < got; i++)
        PyBuffer_Release(&b[i]);
    return result;
}


static inline double
clamp_move(double d, double reach)
{
    return d > reach ? reach : (d < -reach ? -reach : d);
}

static PyObject *
planner_trajectories(PyObject *Py_UNUSED(module), PyObject *const *args, Py_ssize_t nargs)
{
    static const char *names[] = {"targets", "switch_row", "switch_k", "switch_to", "out"};
    Py_buffer b[5];
    int got = 0;
    PyObject *result = NULL;
    double r0, step;

    if (nargs != 7) {
        PyErr_Format(PyExc_TypeError,
                     "trajectories(r0_ohm, step_ohm, targets, switch_row, switch_k, switch_to, "
                     "out) takes 7 arguments, got %zd", nargs);
        return NULL;
    }
    r0 = PyFloat_AsDouble(args[0]);
    step = PyFloat_AsDouble(args[1]);
    if (PyErr_Occurred())
        return NULL;
    for (got = 0; got < 5; got++)
        if (get_doubles(args[2 + got], &b[got], got == 4, names[got]) < 0)
            goto done;
    {
        const Py_ssize_t n1 = b[0].len / (Py_ssize_t)sizeof(double);
        const Py_ssize_t n2 = b[1].len / (Py_ssize_t)sizeof(double);
        const double *tg = (const double *)b[0].buf;
        const double *srow = (const double *)b[1].buf;
        const double *sk = (const double *)b[2].buf;
        const double *sto = (const double *)b[3].buf;
        double *out = (double *)b[4].buf;
        Py_ssize_t n;

        if (n1 < 1 || b[2].len != b[1].len || b[3].len != b[1].len) {
            PyErr_SetString(PyExc_ValueError,
                            "targets must not be empty; switch_row, switch_k and switch_to "
                            "must be of one length");
            goto done;
        }
        n = b[4].len / (Py_ssize_t)sizeof(double) / (n1 + n2);
        if (n < 1 || b[4].len != n * (n1 + n2) * (Py_ssize_t)sizeof(double)) {
            PyErr_SetString(PyExc_ValueError,
                            "out must hold (len(targets) + len(switch_row)) rows of n >= 1");
            goto done;
        }
        if (!(step >= 0.0)) {
            PyErr_Format(PyExc_ValueError, "step_ohm must be >= 0, got %g", step);
            goto done;
        }
        for (Py_ssize_t i = 0; i < n1; i++) {
            const double d = tg[i] - r0;
            for (Py_ssize_t j = 0; j < n; j++)
                out[i * n + j] = r0 + clamp_move(d, step * (double)(j + 1));
        }
        for (Py_ssize_t i = 0; i < n2; i++) {
            const Py_ssize_t row = (Py_ssize_t)srow[i], k = (Py_ssize_t)sk[i];
            double *o = out + (n1 + i) * n;
            double r1, d;
            if (row < 0 || row >= n1 || k < 1 || k >= n || srow[i] != (double)row
                || sk[i] != (double)k) {
                PyErr_Format(PyExc_ValueError,
                             "switch %zd: row must be an index of targets and k in [1, %zd)", i,
                             n);
                goto done;
            }
            memcpy(o, out + row * n, (size_t)k * sizeof(double));
            r1 = o[k - 1];
            d = sto[i] - r1;
            for (Py_ssize_t j = k; j < n; j++)
                o[j] = r1 + clamp_move(d, step * (double)(j - k + 1));
        }
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    for (int i = 0; i < got; i++)
        PyBuffer_Release(&b[i]);
    return result;
}

static PyMethodDef planner_methods[] = {
    {"costs", (PyCFunction)(void (*)(void))planner_costs, METH_FASTCALL,
     "costs(rtraj, wv, coef, mat, lin, friction_n, x1_m, x2_mps, out): each trajectory's "
     "v'Mv + 2 l'v into out (see regenctl.runtime.control.planner)."},
    {"trajectories", (PyCFunction)(void (*)(void))planner_trajectories, METH_FASTCALL,
     "trajectories(r0_ohm, step_ohm, targets, switch_row, switch_k, switch_to, out): the "
     "resistance trajectories of the plan and preview laws into out, a trajectory a row (see "
     "regenctl.runtime.control.planner.trajectories_numpy)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef planner_module = {
    PyModuleDef_HEAD_INIT,
    "regenctl.runtime.control._planner",
    "The planners' trajectory cost, compiled (regenctl.runtime.control.planner).",
    0,
    planner_methods,
    NULL,
    NULL,
    NULL,
    NULL,
};

PyMODINIT_FUNC
PyInit__planner(void)
{
    return PyModule_Create(&planner_module);
}

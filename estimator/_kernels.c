/* The per-cycle arithmetic of the default estimation path, in C.
 *
 * Profiling the cycle showed that ~90 % of its time went to the Python and numpy glue
 * around Pinocchio (each numpy call on a 6-element array costs ~0.5-1 us, whatever the
 * arithmetic), not to the dynamics.  These kernels do that glue in one call each:
 *
 *   JointStateKernel   raw positions, pressures, currents -> q (rad), dq (rad/s), tau_m (N m)
 *                      (estimator.joint_state.JointStateBuilder.update)
 *   MomentumKernel     C(q, dq), g(q), rnea(q, 0, dq) -> the observer's r = tau_ext (N m)
 *                      (estimator.momentum.MomentumObserver.update)
 *   ForceMapKernel     the tip Jacobian, tau_ext -> the point-contact force (N)
 *                      (estimator.wrench.WrenchMap._update_force)
 *
 * The Python implementations stay the reference (and run where this module was not
 * built, or with PROPRIO_NO_KERNELS=1); tests/test_kernels.py checks that both agree.
 * Each kernel does the same operations in the same order as its Python counterpart; only
 * the summation order of the small matrix products may differ (numpy may call BLAS).
 *
 * Only the Python C API and the buffer protocol are used (no numpy headers): the module
 * builds with a C compiler and Python's headers, against any numpy.  Arrays are float64
 * of the stated shapes, any strides.  The kernels bind the arrays they write at
 * construction (held for their lifetime); per call they take Pinocchio's results and the
 * caller's inputs.  Nothing here allocates per call, and nothing raises except for an
 * argument of the wrong type or shape (a programming error, not a data fault): non-finite
 * data gives a false result, as in Python.
 *
 * The build compiles in this file's SHA-256 (setup.py: PROPRIO_SOURCE_SHA256), exported as
 * SOURCE_SHA256: estimator/kernels.py does not use a module built from another source.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>
#include <string.h>

/* ------------------------------------------------------------------ buffers */

/* A float64 buffer of ndim 1 (n) or 2 (rows x cols), any strides. */
static int get_f64(PyObject *obj, Py_buffer *b, int ndim, Py_ssize_t d0, Py_ssize_t d1, int writable, const char *what)
{
    int flags = PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, b, flags) < 0)
        return -1;
    const char *f = b->format ? b->format : "B";
    size_t fl = strlen(f);
    if (b->itemsize != 8 || fl == 0 || f[fl - 1] != 'd' || (fl == 2 && f[0] != '<' && f[0] != '=' && f[0] != '@') || fl > 2) {
        PyErr_Format(PyExc_TypeError, "%s: expected float64, got format '%s'", what, f);
        goto fail;
    }
    if (b->ndim != ndim || b->shape[0] != d0 || (ndim == 2 && d1 >= 0 && b->shape[1] != d1)) {
        PyErr_Format(PyExc_ValueError, "%s: expected shape (%zd%s%zd), got ndim %d", what, d0, ndim == 2 ? ", " : "", ndim == 2 ? d1 : (Py_ssize_t)0, b->ndim);
        goto fail;
    }
    return 0;
fail:
    PyBuffer_Release(b);
    return -1;
}

#define V1(b, i) (*(double *)((char *)(b).buf + (i) * (b).strides[0]))
#define V2(b, i, j) (*(double *)((char *)(b).buf + (i) * (b).strides[0] + (j) * (b).strides[1]))

/* A sequence of numbers -> a malloc'd C array of exactly n doubles. */
static double *seq_to_doubles(PyObject *seq, Py_ssize_t n, const char *what)
{
    PyObject *fast = PySequence_Fast(seq, what);
    if (fast == NULL)
        return NULL;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", what, n, PySequence_Fast_GET_SIZE(fast));
        Py_DECREF(fast);
        return NULL;
    }
    double *out = PyMem_Malloc((size_t)(n > 0 ? n : 1) * sizeof(double));
    if (out == NULL) {
        Py_DECREF(fast);
        PyErr_NoMemory();
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast, i));
        if (out[i] == -1.0 && PyErr_Occurred()) {
            PyMem_Free(out);
            Py_DECREF(fast);
            return NULL;
        }
    }
    Py_DECREF(fast);
    return out;
}

/* ------------------------------------------------------------------ JointStateKernel */

enum { ACT_ROTARY_VANE = 0, ACT_LINEAR_CYLINDER = 1, ACT_ELECTRIC = 2 };
#define ACT_PARAMS 5

typedef struct {
    PyObject_HEAD
    Py_ssize_t n, window;
    double *coeffs, *scale, *offset, *params; /* params: n x ACT_PARAMS */
    int *kinds;
    Py_buffer q, dq, tau; /* bound outputs */
    int bound;
} JointStateKernel;

static void jsk_dealloc(JointStateKernel *self)
{
    if (self->bound) {
        PyBuffer_Release(&self->q);
        PyBuffer_Release(&self->dq);
        PyBuffer_Release(&self->tau);
    }
    PyMem_Free(self->coeffs);
    PyMem_Free(self->scale);
    PyMem_Free(self->offset);
    PyMem_Free(self->params);
    PyMem_Free(self->kinds);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* JointStateKernel(coeffs, scale, offset, kinds, params, q_out, dq_out, tau_out)
 * kinds: per joint 0 rotary vane (params[0] = displacement m^3/rad), 1 linear cylinder
 * (area_a m^2, area_b m^2, base anchor m, rod anchor m, angle offset rad), 2 electric
 * (params[0] = Kt * gear ratio * efficiency, N m/A); params: n sequences of 5 numbers. */
static int jsk_init(JointStateKernel *self, PyObject *args, PyObject *kw)
{
    PyObject *coeffs, *scale, *offset, *kinds, *params, *q, *dq, *tau;
    if (self->bound) {
        PyErr_SetString(PyExc_TypeError, "already initialized");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "OOOOOOOO", &coeffs, &scale, &offset, &kinds, &params, &q, &dq, &tau))
        return -1;
    Py_ssize_t n = PySequence_Size(scale);
    Py_ssize_t w = PySequence_Size(coeffs);
    if (n < 0 || w < 0)
        return -1;
    self->n = n;
    self->window = w;
    if (!(self->coeffs = seq_to_doubles(coeffs, w, "coeffs")) || !(self->scale = seq_to_doubles(scale, n, "scale")) || !(self->offset = seq_to_doubles(offset, n, "offset")))
        return -1;
    double *k = seq_to_doubles(kinds, n, "kinds");
    if (k == NULL)
        return -1;
    self->kinds = PyMem_Malloc((size_t)(n > 0 ? n : 1) * sizeof(int));
    self->params = PyMem_Calloc((size_t)(n > 0 ? n : 1) * ACT_PARAMS, sizeof(double));
    if (self->kinds == NULL || self->params == NULL) {
        PyMem_Free(k);
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t j = 0; j < n; j++) {
        self->kinds[j] = (int)k[j];
        if (self->kinds[j] < ACT_ROTARY_VANE || self->kinds[j] > ACT_ELECTRIC || (double)self->kinds[j] != k[j]) {
            PyMem_Free(k);
            PyErr_Format(PyExc_ValueError, "kinds[%zd]: unknown actuator kind", j);
            return -1;
        }
    }
    PyMem_Free(k);
    PyObject *pf = PySequence_Fast(params, "params");
    if (pf == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(pf) != n) {
        Py_DECREF(pf);
        PyErr_Format(PyExc_ValueError, "params: expected %zd rows", n);
        return -1;
    }
    for (Py_ssize_t j = 0; j < n; j++) {
        double *row = seq_to_doubles(PySequence_Fast_GET_ITEM(pf, j), ACT_PARAMS, "params row");
        if (row == NULL) {
            Py_DECREF(pf);
            return -1;
        }
        memcpy(self->params + j * ACT_PARAMS, row, ACT_PARAMS * sizeof(double));
        PyMem_Free(row);
    }
    Py_DECREF(pf);
    if (get_f64(q, &self->q, 1, n, -1, 1, "q_out") < 0)
        return -1;
    if (get_f64(dq, &self->dq, 1, n, -1, 1, "dq_out") < 0) {
        PyBuffer_Release(&self->q);
        return -1;
    }
    if (get_f64(tau, &self->tau, 1, n, -1, 1, "tau_out") < 0) {
        PyBuffer_Release(&self->q);
        PyBuffer_Release(&self->dq);
        return -1;
    }
    self->bound = 1;
    return 0;
}

/* update(position_history (n x >= window, newest last), p_a_pa, p_b_pa, current_a) */
static PyObject *jsk_update(JointStateKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "update(position_history, p_a_pa, p_b_pa, current_a)");
        return NULL;
    }
    Py_ssize_t n = self->n, w = self->window;
    Py_buffer h, pa, pb, cur;
    if (get_f64(args[0], &h, 2, n, -1, 0, "position_history") < 0)
        return NULL;
    if (h.shape[1] < w) {
        PyBuffer_Release(&h);
        PyErr_SetString(PyExc_ValueError, "position_history: fewer columns than the velocity window");
        return NULL;
    }
    if (get_f64(args[1], &pa, 1, n, -1, 0, "p_a_pa") < 0) {
        PyBuffer_Release(&h);
        return NULL;
    }
    if (get_f64(args[2], &pb, 1, n, -1, 0, "p_b_pa") < 0) {
        PyBuffer_Release(&h);
        PyBuffer_Release(&pa);
        return NULL;
    }
    if (get_f64(args[3], &cur, 1, n, -1, 0, "current_a") < 0) {
        PyBuffer_Release(&h);
        PyBuffer_Release(&pa);
        PyBuffer_Release(&pb);
        return NULL;
    }
    Py_ssize_t first = h.shape[1] - w;
    for (Py_ssize_t j = 0; j < n; j++) {
        double q = V2(h, j, first + w - 1) * self->scale[j] + self->offset[j];
        double d = 0.0;
        for (Py_ssize_t i = 0; i < w; i++)
            d += V2(h, j, first + i) * self->coeffs[i];
        d *= self->scale[j];
        const double *p = self->params + j * ACT_PARAMS;
        double tau;
        switch (self->kinds[j]) {
        case ACT_ROTARY_VANE:
            tau = (V1(pa, j) - V1(pb, j)) * p[0];
            break;
        case ACT_LINEAR_CYLINDER: { /* a non-finite angle or a degenerate linkage (no length): NaN, as in Python */
            double th = q + p[4];
            double len = sqrt(p[2] * p[2] + p[3] * p[3] - 2.0 * p[2] * p[3] * cos(th));
            tau = (V1(pa, j) * p[0] - V1(pb, j) * p[1]) * (len > 0.0 ? p[2] * p[3] * sin(th) / len : NAN);
            break;
        }
        default:
            tau = V1(cur, j) * p[0];
        }
        V1(self->q, j) = q;
        V1(self->dq, j) = d;
        V1(self->tau, j) = tau;
    }
    PyBuffer_Release(&h);
    PyBuffer_Release(&pa);
    PyBuffer_Release(&pb);
    PyBuffer_Release(&cur);
    Py_RETURN_NONE;
}

static PyMethodDef jsk_methods[] = {
    {"update", (PyCFunction)(void (*)(void))jsk_update, METH_FASTCALL, "q, dq, tau_m from the raw signals, into the bound arrays."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject JointStateKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "proprio.estimator._kernels.JointStateKernel",
    .tp_basicsize = sizeof(JointStateKernel),
    .tp_dealloc = (destructor)jsk_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Calibration, Savitzky-Golay velocity and actuator torques (see JointStateBuilder).",
    .tp_methods = jsk_methods,
    .tp_init = (initproc)jsk_init,
    .tp_new = PyType_GenericNew,
};

/* ------------------------------------------------------------------ MomentumKernel */

typedef struct {
    PyObject_HEAD
    Py_ssize_t n;
    double *k, *fc, *fv, *inv_vs, *offset;
    int has_offset; /* any offset != 0: as the Python reference, which adds them only then */
    Py_buffer integral, p0, tau_ext; /* bound: the observer's state and output */
    int bound;
} MomentumKernel;

static void mk_dealloc(MomentumKernel *self)
{
    if (self->bound) {
        PyBuffer_Release(&self->integral);
        PyBuffer_Release(&self->p0);
        PyBuffer_Release(&self->tau_ext);
    }
    PyMem_Free(self->k);
    PyMem_Free(self->fc);
    PyMem_Free(self->fv);
    PyMem_Free(self->inv_vs);
    PyMem_Free(self->offset);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* MomentumKernel(k, fc, fv, inv_vs, offset, integral, p0, tau_ext): gains (1/s), Coulomb (N m),
 * viscous (N m s/rad), 1/smoothing velocity (s/rad), constant torque (N m); the observer's arrays. */
static int mk_init(MomentumKernel *self, PyObject *args, PyObject *kw)
{
    PyObject *k, *fc, *fv, *inv_vs, *offset, *integral, *p0, *tau_ext;
    if (self->bound) {
        PyErr_SetString(PyExc_TypeError, "already initialized");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "OOOOOOOO", &k, &fc, &fv, &inv_vs, &offset, &integral, &p0, &tau_ext))
        return -1;
    Py_ssize_t n = PySequence_Size(k);
    if (n < 0)
        return -1;
    self->n = n;
    if (!(self->k = seq_to_doubles(k, n, "k")) || !(self->fc = seq_to_doubles(fc, n, "fc")) || !(self->fv = seq_to_doubles(fv, n, "fv")) || !(self->inv_vs = seq_to_doubles(inv_vs, n, "inv_vs")) ||
        !(self->offset = seq_to_doubles(offset, n, "offset")))
        return -1;
    self->has_offset = 0;
    for (Py_ssize_t j = 0; j < n; j++)
        self->has_offset |= self->offset[j] != 0.0;
    if (get_f64(integral, &self->integral, 1, n, -1, 1, "integral") < 0)
        return -1;
    if (get_f64(p0, &self->p0, 1, n, -1, 0, "p0") < 0) {
        PyBuffer_Release(&self->integral);
        return -1;
    }
    if (get_f64(tau_ext, &self->tau_ext, 1, n, -1, 1, "tau_ext") < 0) {
        PyBuffer_Release(&self->integral);
        PyBuffer_Release(&self->p0);
        return -1;
    }
    self->bound = 1;
    return 0;
}

/* update(C (n x n), g, rnea(q, 0, dq) = H dq + g, tau_m, dq, dt_s) -> all of tau_ext finite
 *   beta = C^T dq - g;  tau_f = fc tanh(dq inv_vs) + fv dq + offset
 *   integral += (tau_m - tau_f + beta + r) dt;  r = k ((rnea - g) - p0 - integral) */
static PyObject *mk_update(MomentumKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "update(C, g, rnea, tau_m, dq, dt_s)");
        return NULL;
    }
    Py_ssize_t n = self->n;
    double dt = PyFloat_AsDouble(args[5]);
    if (dt == -1.0 && PyErr_Occurred())
        return NULL;
    Py_buffer c, g, rn, tm, dq;
    if (get_f64(args[0], &c, 2, n, n, 0, "C") < 0)
        return NULL;
    if (get_f64(args[1], &g, 1, n, -1, 0, "g") < 0)
        goto f1;
    if (get_f64(args[2], &rn, 1, n, -1, 0, "rnea") < 0)
        goto f2;
    if (get_f64(args[3], &tm, 1, n, -1, 0, "tau_m") < 0)
        goto f3;
    if (get_f64(args[4], &dq, 1, n, -1, 0, "dq") < 0)
        goto f4;
    int finite = 1;
    for (Py_ssize_t j = 0; j < n; j++) {
        double beta = 0.0;
        for (Py_ssize_t i = 0; i < n; i++)
            beta += V2(c, i, j) * V1(dq, i); /* (C^T dq)_j */
        double gj = V1(g, j), v = V1(dq, j);
        beta -= gj;
        double tau_f = tanh(v * self->inv_vs[j]) * self->fc[j] + self->fv[j] * v;
        if (self->has_offset)
            tau_f += self->offset[j]; /* last, as the Python reference (bit-equal) */
        double integ = V1(self->integral, j) + (((V1(tm, j) - tau_f) + beta) + V1(self->tau_ext, j)) * dt;
        V1(self->integral, j) = integ;
        double r = (((V1(rn, j) - gj) - V1(self->p0, j)) - integ) * self->k[j];
        V1(self->tau_ext, j) = r;
        finite &= isfinite(r) != 0;
    }
    PyBuffer_Release(&dq);
    PyBuffer_Release(&tm);
    PyBuffer_Release(&rn);
    PyBuffer_Release(&g);
    PyBuffer_Release(&c);
    return PyBool_FromLong(finite);
f4:
    PyBuffer_Release(&tm);
f3:
    PyBuffer_Release(&rn);
f2:
    PyBuffer_Release(&g);
f1:
    PyBuffer_Release(&c);
    return NULL;
}

static PyMethodDef mk_methods[] = {
    {"update", (PyCFunction)(void (*)(void))mk_update, METH_FASTCALL, "One observer step from Pinocchio's C, g and rnea(q, 0, dq)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject MomentumKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "proprio.estimator._kernels.MomentumKernel",
    .tp_basicsize = sizeof(MomentumKernel),
    .tp_dealloc = (destructor)mk_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The generalized momentum observer's step after the dynamics (see MomentumObserver).",
    .tp_methods = mk_methods,
    .tp_init = (initproc)mk_init,
    .tp_new = PyType_GenericNew,
};

/* ------------------------------------------------------------------ ForceMapKernel */

typedef struct {
    PyObject_HEAD
    Py_ssize_t n;
    double *w_sqrt;
    double lambda_max_sq, eps;
    double condition, sigma_min;
    Py_buffer wrench; /* bound output, 6 */
    int bound;
} ForceMapKernel;

static void fmk_dealloc(ForceMapKernel *self)
{
    if (self->bound)
        PyBuffer_Release(&self->wrench);
    PyMem_Free(self->w_sqrt);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int fmk_init(ForceMapKernel *self, PyObject *args, PyObject *kw)
{
    PyObject *w, *wrench;
    if (self->bound) {
        PyErr_SetString(PyExc_TypeError, "already initialized");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "OddO", &w, &self->lambda_max_sq, &self->eps, &wrench))
        return -1;
    Py_ssize_t n = PySequence_Size(w);
    if (n < 0)
        return -1;
    self->n = n;
    if (!(self->w_sqrt = seq_to_doubles(w, n, "w_sqrt")))
        return -1;
    if (get_f64(wrench, &self->wrench, 1, 6, -1, 1, "wrench") < 0)
        return -1;
    self->bound = 1;
    self->condition = INFINITY;
    self->sigma_min = 0.0;
    return 0;
}

/* Largest and smallest eigenvalue of a symmetric 3x3 matrix (Smith, 1961), as
 * estimator.wrench._sym3_eig_extremes. */
static void sym3_eig_extremes(double a00, double a01, double a02, double a11, double a12, double a22, double *l_max, double *l_min)
{
    double p1 = a01 * a01 + a02 * a02 + a12 * a12;
    double q = (a00 + a11 + a22) / 3.0;
    if (p1 == 0.0) {
        *l_max = fmax(fmax(a00, a11), a22);
        *l_min = fmin(fmin(a00, a11), a22);
        return;
    }
    double d0 = a00 - q, d1 = a11 - q, d2 = a22 - q;
    double p = sqrt((d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * p1) / 6.0);
    if (p == 0.0) {
        *l_max = *l_min = q;
        return;
    }
    double inv_p = 1.0 / p;
    double b00 = d0 * inv_p, b11 = d1 * inv_p, b22 = d2 * inv_p, b01 = a01 * inv_p, b02 = a02 * inv_p, b12 = a12 * inv_p;
    double r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02));
    r = r < -1.0 ? -1.0 : (r > 1.0 ? 1.0 : r);
    double phi = acos(r) / 3.0;
    *l_max = q + 2.0 * p * cos(phi);
    *l_min = q + 2.0 * p * cos(phi + 2.0 * M_PI / 3.0);
}

/* update(jac (6 x n, tip, LOCAL_WORLD_ALIGNED), tau_ext) -> ok; sets condition, sigma_min.
 * The weighted damped least-squares force of WrenchMap._update_force (its docstring). */
static PyObject *fmk_update(ForceMapKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "update(jac, tau_ext)");
        return NULL;
    }
    Py_ssize_t n = self->n;
    Py_buffer jac, tau;
    if (get_f64(args[0], &jac, 2, 6, n, 0, "jac") < 0)
        return NULL;
    if (get_f64(args[1], &tau, 1, n, -1, 0, "tau_ext") < 0) {
        PyBuffer_Release(&jac);
        return NULL;
    }
    double a[3][3] = {{0}}, b[3][3] = {{0}}, r[3] = {0};
    for (Py_ssize_t k = 0; k < n; k++) {
        double j0 = V2(jac, 0, k), j1 = V2(jac, 1, k), j2 = V2(jac, 2, k);
        double w = self->w_sqrt[k];
        double w0 = j0 * w, w1 = j1 * w, w2 = j2 * w, tw = V1(tau, k) * w;
        a[0][0] += j0 * j0; a[0][1] += j0 * j1; a[0][2] += j0 * j2;
        a[1][1] += j1 * j1; a[1][2] += j1 * j2; a[2][2] += j2 * j2;
        b[0][0] += w0 * w0; b[0][1] += w0 * w1; b[0][2] += w0 * w2;
        b[1][1] += w1 * w1; b[1][2] += w1 * w2; b[2][2] += w2 * w2;
        r[0] += w0 * tw; r[1] += w1 * tw; r[2] += w2 * tw;
    }
    PyBuffer_Release(&jac);
    PyBuffer_Release(&tau);
    double l_max, l_min;
    sym3_eig_extremes(a[0][0], a[0][1], a[0][2], a[1][1], a[1][2], a[2][2], &l_max, &l_min);
    double smin = l_min > 0.0 ? sqrt(l_min) : 0.0;
    double smax = l_max > 0.0 ? sqrt(l_max) : 0.0;
    self->sigma_min = smin;
    self->condition = smin > 0.0 ? smax / smin : INFINITY;
    double lam_sq = smin < self->eps ? self->lambda_max_sq * (1.0 - (smin / self->eps) * (smin / self->eps)) : 0.0;
    double b00 = b[0][0] + lam_sq, b01 = b[0][1], b02 = b[0][2], b11 = b[1][1] + lam_sq, b12 = b[1][2], b22 = b[2][2] + lam_sq;
    double c00 = b11 * b22 - b12 * b12;
    double c01 = b02 * b12 - b01 * b22;
    double c02 = b01 * b12 - b02 * b11;
    double det = b00 * c00 + b01 * c01 + b02 * c02;
    double scale = b00 * b11 * b22;
    if (!(det > 1e-300 * (scale > 1e-300 ? scale : 1e-300))) { /* singular (or NaN): no force can be fitted */
        for (int i = 0; i < 6; i++)
            V1(self->wrench, i) = 0.0;
        Py_RETURN_FALSE;
    }
    double c11 = b00 * b22 - b02 * b02;
    double c12 = b01 * b02 - b00 * b12;
    double c22 = b00 * b11 - b01 * b01;
    double inv = 1.0 / det;
    double f0 = (c00 * r[0] + c01 * r[1] + c02 * r[2]) * inv;
    double f1 = (c01 * r[0] + c11 * r[1] + c12 * r[2]) * inv;
    double f2 = (c02 * r[0] + c12 * r[1] + c22 * r[2]) * inv;
    V1(self->wrench, 3) = V1(self->wrench, 4) = V1(self->wrench, 5) = 0.0;
    if (isfinite(f0) && isfinite(f1) && isfinite(f2)) {
        V1(self->wrench, 0) = f0;
        V1(self->wrench, 1) = f1;
        V1(self->wrench, 2) = f2;
        Py_RETURN_TRUE;
    }
    V1(self->wrench, 0) = V1(self->wrench, 1) = V1(self->wrench, 2) = 0.0;
    Py_RETURN_FALSE;
}

static PyMethodDef fmk_methods[] = {
    {"update", (PyCFunction)(void (*)(void))fmk_update, METH_FASTCALL, "The point-contact force from the tip Jacobian and tau_ext."},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef fmk_members[] = {
    {"condition", T_DOUBLE, offsetof(ForceMapKernel, condition), READONLY, "sigma_max / sigma_min of the linear rows (inf when singular)"},
    {"sigma_min", T_DOUBLE, offsetof(ForceMapKernel, sigma_min), READONLY, "smallest singular value of the linear rows (m)"},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject ForceMapKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "proprio.estimator._kernels.ForceMapKernel",
    .tp_basicsize = sizeof(ForceMapKernel),
    .tp_dealloc = (destructor)fmk_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The point-contact wrench map (see WrenchMap, mode force).",
    .tp_methods = fmk_methods,
    .tp_members = fmk_members,
    .tp_init = (initproc)fmk_init,
    .tp_new = PyType_GenericNew,
};

/* ------------------------------------------------------------------ module */

static struct PyModuleDef kernels_module = {
    PyModuleDef_HEAD_INIT, "proprio.estimator._kernels", "The cycle's small-vector arithmetic in C (see estimator.kernels).", -1, NULL,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
    PyTypeObject *types[] = {&JointStateKernelType, &MomentumKernelType, &ForceMapKernelType};
    const char *names[] = {"JointStateKernel", "MomentumKernel", "ForceMapKernel"};
    for (int i = 0; i < 3; i++)
        if (PyType_Ready(types[i]) < 0)
            return NULL;
    PyObject *m = PyModule_Create(&kernels_module);
    if (m == NULL)
        return NULL;
    for (int i = 0; i < 3; i++) {
        Py_INCREF(types[i]);
        if (PyModule_AddObject(m, names[i], (PyObject *)types[i]) < 0) {
            Py_DECREF(types[i]);
            Py_DECREF(m);
            return NULL;
        }
    }
#ifdef PROPRIO_SOURCE_SHA256 /* the digest of this file at build time (setup.py), checked by estimator/kernels.py */
    if (PyModule_AddStringConstant(m, "SOURCE_SHA256", PROPRIO_SOURCE_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
#endif
    return m;
}

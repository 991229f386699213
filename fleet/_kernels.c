/*
 * fleet._kernels: the hot loops of one control step, in C.
 *
 * Each function is a line-for-line transcription of a numpy reference in fleet/ (named in its
 * comment); the tests run both on random inputs and require them to agree. The numpy versions
 * stay the readable statement of the maths and the fallback when this module is not built
 * (or TCR_PURE_NUMPY=1). Arrays arrive through the buffer protocol: C-contiguous float64, sizes
 * checked here; no numpy C API, so the module builds with nothing but the Python headers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

typedef struct {
    Py_buffer view;
    double *p;
    Py_ssize_t n;
    int held;
} Arr;

static int arr_get(PyObject *obj, Arr *a, int writable, const char *name) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    a->held = 0;
    if (PyObject_GetBuffer(obj, &a->view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a C-contiguous%s float64 array", name,
                     writable ? " writable" : "");
        return -1;
    }
    a->held = 1;
    const char *f = a->view.format ? a->view.format : "B";
    if (a->view.itemsize != 8 || !(strcmp(f, "d") == 0 || strcmp(f, "<d") == 0 || strcmp(f, "=d") == 0)) {
        PyErr_Format(PyExc_TypeError, "%s: expected float64, got format %s", name, f);
        return -1;
    }
    a->p = (double *)a->view.buf;
    a->n = a->view.len / 8;
    return 0;
}

static void arr_release(Arr *a) {
    if (a->held) PyBuffer_Release(&a->view);
    a->held = 0;
}

static int arr_len(const Arr *a, Py_ssize_t want, const char *name) {
    if (a->n != want) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", name, want, a->n);
        return -1;
    }
    return 0;
}

/* an index array: C-contiguous int64 (numpy's intp on a 64-bit build) */
static int iarr_get(PyObject *obj, Py_buffer *v, const char *name) {
    if (PyObject_GetBuffer(obj, v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a C-contiguous int64 array", name);
        return -1;
    }
    const char *f = v->format ? v->format : "B";
    if (f[0] == '<' || f[0] == '=') f++;
    if (v->itemsize != 8 || !(strcmp(f, "l") == 0 || strcmp(f, "q") == 0)) {
        PyErr_Format(PyExc_TypeError, "%s: expected int64, got format %s", name, v->format ? v->format : "B");
        PyBuffer_Release(v);
        return -1;
    }
    return 0;
}

/* Python's (a + pi) % (2 pi) - pi: floor-modulo, result in [-pi, pi) */
static inline double wrap(double a) {
    const double two_pi = 2.0 * M_PI;
    double m = fmod(a + M_PI, two_pi);
    if (m < 0.0) m += two_pi;
    if (m >= two_pi) m = 0.0; /* the add can round up to 2 pi: fold back to -pi */
    return m - M_PI;
}

/* np.sinc(h / pi) = sin(h) / h, exactly 1 at h = 0 */
static inline double sinc(double h) { return h == 0.0 ? 1.0 : sin(h) / h; }

/* fleet.kinematics.rollout: exact ZOH chords, cumulated in order */
static void rollout(double x, double y, double th, const double *v, const double *w, Py_ssize_t vstride,
                    Py_ssize_t n, double T, double *xs, double *ys, double *ths) {
    xs[0] = x;
    ys[0] = y;
    ths[0] = th;
    double cth = th;
    for (Py_ssize_t i = 0; i < n; i++) {
        double wi = w[i * vstride], vi = v[i * vstride];
        ths[i + 1] = ths[i] + wi * T;
        double half = 0.5 * wi * T;
        double chord = vi * T * sinc(half);
        double mid = cth + half;
        xs[i + 1] = xs[i] + chord * cos(mid);
        ys[i + 1] = ys[i] + chord * sin(mid);
        cth = ths[i + 1];
    }
}

/* c_i = xi_nom(i+1) - A_i xi_nom(i) - B_i (u_nom(i) - u_r): the affine term that keeps the
 * linear model exact along the nominal (3 states, 2 inputs) */
static inline void affine_term(const double *A, const double *B, const double *xi, const double *xn,
                               const double *u_nom, const double *u_r, double *c) {
    double du0 = u_nom[0] - u_r[0], du1 = u_nom[1] - u_r[1];
    for (int rr = 0; rr < 3; rr++)
        c[rr] = xn[rr] - (A[3 * rr] * xi[0] + A[3 * rr + 1] * xi[1] + A[3 * rr + 2] * xi[2]) -
                (B[2 * rr] * du0 + B[2 * rr + 1] * du1);
}

/*
 * build_qp(A, B, c, xi0, u_prev, nx, nu, Np, Nc, theta, f)
 * fleet.mpc.CondensedLtvMpc.condense:
 *   x(i+1) = A_i x(i) + B_i u~(i) + c_i,  u~(i) = u~(k-1) + sum_{l <= min(i, Nc-1)} du(l)
 *   theta (Np nx, nd), f (Np nx): Y = theta dU + f
 * The cost (H = 2 (theta' Qbar theta + Rbar), g) is left to numpy: BLAS builds it ~4x faster
 * than a plain C loop did here.
 * A is (nx, nx) (frozen) or (Np, nx, nx); B likewise; c is None or (Np, nx).
 */
static PyObject *build_qp(PyObject *self, PyObject *args) {
    PyObject *oA, *oB, *oc, *ox, *ou, *oth, *of;
    Py_ssize_t nx, nu, Np, Nc;
    if (!PyArg_ParseTuple(args, "OOOOOnnnnOO", &oA, &oB, &oc, &ox, &ou, &nx, &nu, &Np, &Nc, &oth, &of))
        return NULL;
    Arr A = {0}, B = {0}, c = {0}, x0 = {0}, up = {0}, th = {0}, f = {0};
    PyObject *ret = NULL;
    double *X = NULL, *Xn = NULL;
    Py_ssize_t nd = nu * Nc, ncol = nd + 1;
    if (nx < 1 || nu < 1 || Np < 1 || Nc < 1 || Nc > Np) {
        PyErr_SetString(PyExc_ValueError, "build_qp: bad sizes");
        return NULL;
    }
    if (arr_get(oA, &A, 0, "A") || arr_get(oB, &B, 0, "B") || arr_get(ox, &x0, 0, "xi0") ||
        arr_get(ou, &up, 0, "u_prev") ||
        arr_get(oth, &th, 1, "theta") || arr_get(of, &f, 1, "f"))
        goto done;
    if (oc != Py_None && arr_get(oc, &c, 0, "c")) goto done;
    int frozenA = A.n == nx * nx, frozenB = B.n == nx * nu;
    if ((!frozenA && arr_len(&A, Np * nx * nx, "A")) || (!frozenB && arr_len(&B, Np * nx * nu, "B")) ||
        (c.held && arr_len(&c, Np * nx, "c")) || arr_len(&x0, nx, "xi0") || arr_len(&up, nu, "u_prev") ||
        arr_len(&th, Np * nx * nd, "theta") ||
        arr_len(&f, Np * nx, "f"))
        goto done;
    X = calloc((size_t)(nx * ncol), sizeof(double));
    Xn = calloc((size_t)(nx * ncol), sizeof(double));
    if (!X || !Xn) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t rr = 0; rr < nx; rr++) X[rr * ncol + nd] = x0.p[rr]; /* x(0) = xi0 */
    for (Py_ssize_t i = 0; i < Np; i++) {
        const double *Ai = A.p + (frozenA ? 0 : i * nx * nx);
        const double *Bi = B.p + (frozenB ? 0 : i * nx * nu);
        Py_ssize_t lmax = i < Nc - 1 ? i : Nc - 1;      /* moves acting on u~(i) */
        Py_ssize_t live = (i < Nc - 1 ? i + 1 : Nc) * nu; /* columns that can be nonzero */
        for (Py_ssize_t rr = 0; rr < nx; rr++) {
            double *xn = Xn + rr * ncol;
            for (Py_ssize_t col = 0; col < live; col++) {
                double s = 0.0;
                for (Py_ssize_t k = 0; k < nx; k++) s += Ai[rr * nx + k] * X[k * ncol + col];
                xn[col] = s;
            }
            for (Py_ssize_t col = live; col < nd; col++) xn[col] = 0.0;
            double s = 0.0;
            for (Py_ssize_t k = 0; k < nx; k++) s += Ai[rr * nx + k] * X[k * ncol + nd];
            for (Py_ssize_t j = 0; j < nu; j++) s += Bi[rr * nu + j] * up.p[j];
            if (c.held) s += c.p[i * nx + rr];
            xn[nd] = s;
            for (Py_ssize_t l = 0; l <= lmax; l++)
                for (Py_ssize_t j = 0; j < nu; j++) xn[l * nu + j] += Bi[rr * nu + j];
            memcpy(th.p + (i * nx + rr) * nd, xn, (size_t)nd * sizeof(double));
            f.p[i * nx + rr] = xn[nd];
        }
        double *t = X;
        X = Xn;
        Xn = t;
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    free(X);
    free(Xn);
    arr_release(&A); arr_release(&B); arr_release(&c); arr_release(&x0); arr_release(&up);
    arr_release(&th); arr_release(&f);
    return ret;
}

/*
 * follower_model(pose, parent, v_l, w_l, nom, T, rho_d, psi_d, beta_d, xi0, u_r, rho_floor, A, B, c)
 * fleet.controllers.FollowerController._along_nominal (+ _predict, formation_jacobians):
 * parent holding (v_l, w_l), follower on nom (Np, 2); A_i = I + T A(x_nom(i)), B_i = T B(.),
 * c_i = xi_nom(i+1) - A_i xi_nom(i) - B_i (u_nom(i) - u_r).
 */
static PyObject *follower_model(PyObject *self, PyObject *args) {
    PyObject *opose, *opar, *onom, *ox, *our, *oA, *oB, *oc;
    double v_l, w_l, T, rho_d, psi_d, beta_d, rho_floor;
    if (!PyArg_ParseTuple(args, "OOddOddddOOdOOO", &opose, &opar, &v_l, &w_l, &onom, &T, &rho_d, &psi_d,
                          &beta_d, &ox, &our, &rho_floor, &oA, &oB, &oc))
        return NULL;
    Arr pose = {0}, par = {0}, nom = {0}, x0 = {0}, ur = {0}, A = {0}, B = {0}, c = {0};
    PyObject *ret = NULL;
    double *buf = NULL;
    if (arr_get(opose, &pose, 0, "pose") || arr_get(opar, &par, 0, "parent_pose") ||
        arr_get(onom, &nom, 0, "nom") || arr_get(ox, &x0, 0, "xi0") || arr_get(our, &ur, 0, "u_r") ||
        arr_get(oA, &A, 1, "A") || arr_get(oB, &B, 1, "B") || arr_get(oc, &c, 1, "c"))
        goto done;
    Py_ssize_t Np = nom.n / 2;
    if (arr_len(&pose, 3, "pose") || arr_len(&par, 3, "parent_pose") || arr_len(&nom, 2 * Np, "nom") ||
        arr_len(&x0, 3, "xi0") || arr_len(&ur, 2, "u_r") || arr_len(&A, Np * 9, "A") ||
        arr_len(&B, Np * 6, "B") || arr_len(&c, Np * 3, "c"))
        goto done;
    Py_ssize_t m = Np + 1;
    buf = malloc((size_t)(9 * m) * sizeof(double));
    if (!buf) {
        PyErr_NoMemory();
        goto done;
    }
    double *xl = buf, *yl = buf + m, *thl = buf + 2 * m, *xf = buf + 3 * m, *yf = buf + 4 * m,
           *thf = buf + 5 * m, *er = buf + 6 * m, *ep = buf + 7 * m, *eb = buf + 8 * m;
    double vl = v_l, wl = w_l;
    rollout(par.p[0], par.p[1], par.p[2], &vl, &wl, 0, Np, T, xl, yl, thl);
    rollout(pose.p[0], pose.p[1], pose.p[2], nom.p, nom.p + 1, 2, Np, T, xf, yf, thf);
    double prev_raw = 0.0, beta0 = thl[0] - thf[0];
    for (Py_ssize_t j = 0; j < m; j++) {
        double dx = xl[j] - xf[j], dy = yl[j] - yf[j];
        er[j] = hypot(dx, dy) - rho_d;
        double raw = atan2(dy, dx) - thl[j]; /* + pi and psi_d are constant offsets */
        ep[j] = j == 0 ? x0.p[1] : ep[j - 1] + wrap(raw - prev_raw);
        prev_raw = raw;
        eb[j] = x0.p[2] + ((thl[j] - thf[j]) - beta0);
    }
    for (Py_ssize_t i = 0; i < Np; i++) {
        double rho = er[i] + rho_d;
        if (rho < rho_floor) rho = rho_floor;
        double psi = ep[i] + psi_d, beta = eb[i] + beta_d, v_f = nom.p[2 * i];
        double spb = sin(psi + beta), cpb = cos(psi + beta), sp = sin(psi), cp = cos(psi);
        double lat = v_l * sp - v_f * spb;
        double *Ai = A.p + 9 * i, *Bi = B.p + 6 * i, *ci = c.p + 3 * i;
        Ai[0] = 1.0;                                  Ai[1] = T * lat;                               Ai[2] = T * (-v_f * spb);
        Ai[3] = T * (-lat / (rho * rho));             Ai[4] = 1.0 + T * (v_l * cp - v_f * cpb) / rho; Ai[5] = T * (-v_f * cpb / rho);
        Ai[6] = 0.0;                                  Ai[7] = 0.0;                                   Ai[8] = 1.0;
        Bi[0] = T * cpb;         Bi[1] = 0.0;
        Bi[2] = T * (-spb / rho); Bi[3] = 0.0;
        Bi[4] = 0.0;             Bi[5] = -T;
        double xi[3] = {er[i], ep[i], eb[i]}, xn[3] = {er[i + 1], ep[i + 1], eb[i + 1]};
        affine_term(Ai, Bi, xi, xn, nom.p + 2 * i, ur.p, ci);
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    free(buf);
    arr_release(&pose); arr_release(&par); arr_release(&nom); arr_release(&x0); arr_release(&ur);
    arr_release(&A); arr_release(&B); arr_release(&c);
    return ret;
}

/*
 * leader_model(pose, ref, nom, T, xi0, u_r, A, B, c)
 * fleet.controllers.LeaderController.step, "trajectory" branch: the leader on nom (Np, 2)
 * against ref (Np+1, 5) rows x, y, theta, v, omega; eq. 54-55 at every predicted step.
 */
static PyObject *leader_model(PyObject *self, PyObject *args) {
    PyObject *opose, *oref, *onom, *ox, *our, *oA, *oB, *oc;
    double T;
    if (!PyArg_ParseTuple(args, "OOOdOOOOO", &opose, &oref, &onom, &T, &ox, &our, &oA, &oB, &oc)) return NULL;
    Arr pose = {0}, ref = {0}, nom = {0}, x0 = {0}, ur = {0}, A = {0}, B = {0}, c = {0};
    PyObject *ret = NULL;
    double *buf = NULL;
    if (arr_get(opose, &pose, 0, "pose") || arr_get(oref, &ref, 0, "ref") || arr_get(onom, &nom, 0, "nom") ||
        arr_get(ox, &x0, 0, "xi0") || arr_get(our, &ur, 0, "u_r") || arr_get(oA, &A, 1, "A") ||
        arr_get(oB, &B, 1, "B") || arr_get(oc, &c, 1, "c"))
        goto done;
    Py_ssize_t Np = nom.n / 2, m = Np + 1;
    if (arr_len(&pose, 3, "pose") || arr_len(&ref, 5 * m, "ref") || arr_len(&nom, 2 * Np, "nom") ||
        arr_len(&x0, 3, "xi0") || arr_len(&ur, 2, "u_r") || arr_len(&A, Np * 9, "A") ||
        arr_len(&B, Np * 6, "B") || arr_len(&c, Np * 3, "c"))
        goto done;
    buf = malloc((size_t)(6 * m) * sizeof(double));
    if (!buf) {
        PyErr_NoMemory();
        goto done;
    }
    double *xs = buf, *ys = buf + m, *ths = buf + 2 * m, *ex = buf + 3 * m, *ey = buf + 4 * m, *et = buf + 5 * m;
    rollout(pose.p[0], pose.p[1], pose.p[2], nom.p, nom.p + 1, 2, Np, T, xs, ys, ths);
    for (Py_ssize_t j = 0; j < m; j++) {
        const double *rj = ref.p + 5 * j;
        ex[j] = xs[j] - rj[0];
        ey[j] = ys[j] - rj[1];
        et[j] = j == 0 ? x0.p[2] : et[j - 1] + wrap((ths[j] - rj[2]) - (ths[j - 1] - ref.p[5 * (j - 1) + 2]));
    }
    for (Py_ssize_t i = 0; i < Np; i++) {
        double th = ths[i], v = nom.p[2 * i], s = sin(th), co = cos(th);
        double *Ai = A.p + 9 * i, *Bi = B.p + 6 * i, *ci = c.p + 3 * i;
        Ai[0] = 1.0; Ai[1] = 0.0; Ai[2] = -v * T * s;
        Ai[3] = 0.0; Ai[4] = 1.0; Ai[5] = v * T * co;
        Ai[6] = 0.0; Ai[7] = 0.0; Ai[8] = 1.0;
        Bi[0] = T * co; Bi[1] = 0.0;
        Bi[2] = T * s;  Bi[3] = 0.0;
        Bi[4] = 0.0;    Bi[5] = T;
        double xi[3] = {ex[i], ey[i], et[i]}, xn[3] = {ex[i + 1], ey[i + 1], et[i + 1]};
        affine_term(Ai, Bi, xi, xn, nom.p + 2 * i, ur.p, ci);
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    free(buf);
    arr_release(&pose); arr_release(&ref); arr_release(&nom); arr_release(&x0); arr_release(&ur);
    arr_release(&A); arr_release(&B); arr_release(&c);
    return ret;
}

/*
 * qp_values(theta, f, qbar2, rbar2, u_lo, u_hi, u_prev, nx, nu, Np, Nc, soft_lower, y_lo,
 *           soft_upper, y_hi, H, g, l, u, Ad, P_gather, P_diag, A_gather, Px, Ax) -> max(Px)
 * fleet.mpc.CondensedLtvMpc.solve, from the condensed (theta, f) to OSQP's values, in one call
 * (its numpy form is ~15 small operations, each paying dispatch on a cold cache every period):
 *   H[:nd, :nd] = theta' diag(qbar2) theta (+ rbar2 on the diagonal), g[:nd] = theta' diag(qbar2) f,
 *   the u~ box rows of l/u, the soft-output rows of Ad and l/u, Px = H gathered, Ax = Ad gathered.
 * Only the causal part of theta is visited: column block l is zero above predicted step l.
 * y_lo/y_hi are None (unbounded) or (Np, len(soft_*)); Ax is None when there are no soft rows.
 * Returns max(Px) (NaN if any entry is NaN), which the caller checks against its bound.
 */
static PyObject *qp_values(PyObject *self, PyObject *args) {
    PyObject *oth, *of, *oq, *orb, *olo, *ohi, *oup, *osl, *oyl, *osu, *oyh, *oH, *og, *ol, *ou, *oAd, *opg, *opd, *oag,
        *opx, *oax;
    Py_ssize_t nx, nu, Np, Nc;
    if (!PyArg_ParseTuple(args, "OOOOOOOnnnnOOOOOOOOOOOOOO", &oth, &of, &oq, &orb, &olo, &ohi, &oup, &nx, &nu, &Np,
                          &Nc, &osl, &oyl, &osu, &oyh, &oH, &og, &ol, &ou, &oAd, &opg, &opd, &oag, &opx, &oax))
        return NULL;
    Arr th = {0}, f = {0}, q = {0}, rb = {0}, ulo = {0}, uhi = {0}, up = {0}, yl = {0}, yh = {0}, H = {0}, g = {0},
        l = {0}, u = {0}, Ad = {0}, Px = {0}, Ax = {0};
    Py_buffer pg, pd, ag;
    int pg_held = 0, pd_held = 0, ag_held = 0;
    PyObject *ret = NULL;
    Py_ssize_t nd = nu * Nc, nz = nd + 1, nl = 0, nh = 0;
    if (nx < 1 || nu < 1 || Np < 1 || Nc < 1 || Nc > Np || !PyTuple_Check(osl) || !PyTuple_Check(osu)) {
        PyErr_SetString(PyExc_ValueError, "qp_values: bad sizes or soft outputs not tuples");
        return NULL;
    }
    nl = PyTuple_GET_SIZE(osl);
    nh = PyTuple_GET_SIZE(osu);
    Py_ssize_t m = 2 * nd + (nl + nh) * Np + 1;
    if (arr_get(oth, &th, 0, "theta") || arr_get(of, &f, 0, "f") || arr_get(oq, &q, 0, "qbar2") ||
        arr_get(orb, &rb, 0, "rbar2") || arr_get(olo, &ulo, 0, "u_lo") || arr_get(ohi, &uhi, 0, "u_hi") ||
        arr_get(oup, &up, 0, "u_prev") || arr_get(oH, &H, 1, "H") || arr_get(og, &g, 1, "g") ||
        arr_get(ol, &l, 1, "l") || arr_get(ou, &u, 1, "u") || arr_get(oAd, &Ad, 1, "Ad") ||
        arr_get(opx, &Px, 1, "Px"))
        goto done;
    if (oyl != Py_None && arr_get(oyl, &yl, 0, "y_lo")) goto done;
    if (oyh != Py_None && arr_get(oyh, &yh, 0, "y_hi")) goto done;
    if (oax != Py_None && arr_get(oax, &Ax, 1, "Ax")) goto done;
    if (iarr_get(opg, &pg, "P_gather")) goto done;
    pg_held = 1;
    if (iarr_get(opd, &pd, "P_diag")) goto done;
    pd_held = 1;
    if (iarr_get(oag, &ag, "A_gather")) goto done;
    ag_held = 1;
    if (arr_len(&th, Np * nx * nd, "theta") || arr_len(&f, Np * nx, "f") || arr_len(&q, Np * nx, "qbar2") ||
        arr_len(&rb, nd, "rbar2") || arr_len(&ulo, nu, "u_lo") || arr_len(&uhi, nu, "u_hi") ||
        arr_len(&up, nu, "u_prev") || arr_len(&H, nz * nz, "H") || arr_len(&g, nz, "g") || arr_len(&l, m, "l") ||
        arr_len(&u, m, "u") || arr_len(&Ad, m * nz, "Ad") || (yl.held && arr_len(&yl, Np * nl, "y_lo")) ||
        (yh.held && arr_len(&yh, Np * nh, "y_hi")))
        goto done;
    if (pd.len / 8 != nd || Px.n != pg.len / 8 || (Ax.held ? Ax.n != ag.len / 8 : (nl + nh) > 0)) {
        PyErr_SetString(PyExc_ValueError, "qp_values: Px/Ax do not match their gathers (Ax is needed with soft rows)");
        goto done;
    }
    const Py_ssize_t *ipg = pg.buf, *ipd = pd.buf, *iag = ag.buf;
    for (Py_ssize_t k = 0; k < pg.len / 8; k++)
        if (ipg[k] < 0 || ipg[k] >= nz * nz) { PyErr_SetString(PyExc_IndexError, "P_gather out of range"); goto done; }
    for (Py_ssize_t k = 0; k < nd; k++)
        if (ipd[k] < 0 || ipd[k] >= Px.n) { PyErr_SetString(PyExc_IndexError, "P_diag out of range"); goto done; }
    if (Ax.held)
        for (Py_ssize_t k = 0; k < Ax.n; k++)
            if (iag[k] < 0 || iag[k] >= m * nz) { PyErr_SetString(PyExc_IndexError, "A_gather out of range"); goto done; }
    /* H move block (upper triangle accumulated row by row over the causal columns) and g */
    for (Py_ssize_t a = 0; a < nd; a++) {
        memset(H.p + a * nz, 0, (size_t)nd * sizeof(double));
        g.p[a] = 0.0;
    }
    for (Py_ssize_t r = 0; r < Np * nx; r++) {
        Py_ssize_t i = r / nx, live = (i < Nc - 1 ? i + 1 : Nc) * nu;
        const double *t = th.p + r * nd;
        double qr = q.p[r], fr = f.p[r];
        for (Py_ssize_t a = 0; a < live; a++) {
            double w = qr * t[a];
            double *Ha = H.p + a * nz;
            for (Py_ssize_t b = a; b < live; b++) Ha[b] += w * t[b];
            g.p[a] += w * fr;
        }
    }
    for (Py_ssize_t a = 0; a < nd; a++) {
        H.p[a * nz + a] += rb.p[a];
        for (Py_ssize_t b = a + 1; b < nd; b++) H.p[b * nz + a] = H.p[a * nz + b];
    }
    /* u~ box: l/u rows nd .. 2 nd, one block of nu per move */
    for (Py_ssize_t mv = 0; mv < Nc; mv++)
        for (Py_ssize_t j = 0; j < nu; j++) {
            l.p[nd + mv * nu + j] = ulo.p[j] - up.p[j];
            u.p[nd + mv * nu + j] = uhi.p[j] - up.p[j];
        }
    /* soft output rows: theta's row of output o at every step, bound shifted by the free response */
    Py_ssize_t r0 = 2 * nd;
    for (int side = 0; side < 2; side++) {
        PyObject *outs = side ? osu : osl;
        Arr *yb = side ? &yh : &yl;
        Py_ssize_t no = side ? nh : nl;
        for (Py_ssize_t j = 0; j < no; j++) {
            Py_ssize_t o = PyLong_AsSsize_t(PyTuple_GET_ITEM(outs, j));
            if (o < 0 || o >= nx) {
                if (!PyErr_Occurred()) PyErr_SetString(PyExc_IndexError, "soft output out of range");
                goto done;
            }
            for (Py_ssize_t i = 0; i < Np; i++) {
                memcpy(Ad.p + (r0 + i) * nz, th.p + (i * nx + o) * nd, (size_t)nd * sizeof(double));
                double fo = f.p[i * nx + o];
                /* np.maximum / np.minimum against OSQP's infinity: a NaN stays NaN */
                if (side == 0) {
                    double b = (yb->held ? yb->p[i * no + j] : -1e30) - fo;
                    l.p[r0 + i] = (b != b || b > -1e30) ? b : -1e30;
                } else {
                    double b = (yb->held ? yb->p[i * no + j] : 1e30) - fo;
                    u.p[r0 + i] = (b != b || b < 1e30) ? b : 1e30;
                }
            }
            r0 += Np;
        }
    }
    /* OSQP's values in CSC order, and their largest (NaN wins, as in the comparison it feeds) */
    double mx = -INFINITY;
    for (Py_ssize_t k = 0; k < Px.n; k++) {
        double v = H.p[ipg[k]];
        Px.p[k] = v;
        if (v != v || mx != mx) mx = NAN;
        else if (v > mx) mx = v;
    }
    if (Ax.held)
        for (Py_ssize_t k = 0; k < Ax.n; k++) Ax.p[k] = Ad.p[iag[k]];
    ret = PyFloat_FromDouble(mx);
done:
    if (pg_held) PyBuffer_Release(&pg);
    if (pd_held) PyBuffer_Release(&pd);
    if (ag_held) PyBuffer_Release(&ag);
    arr_release(&th); arr_release(&f); arr_release(&q); arr_release(&rb); arr_release(&ulo); arr_release(&uhi);
    arr_release(&up); arr_release(&yl); arr_release(&yh); arr_release(&H); arr_release(&g); arr_release(&l);
    arr_release(&u); arr_release(&Ad); arr_release(&Px); arr_release(&Ax);
    return ret;
}

static PyMethodDef methods[] = {
    {"build_qp", build_qp, METH_VARARGS, "Condensed prediction and cost of the LTV-MPC (see fleet.mpc)."},
    {"follower_model", follower_model, METH_VARARGS, "Follower model along a nominal (see fleet.controllers)."},
    {"qp_values", qp_values, METH_VARARGS, "OSQP's values from the condensed prediction (see fleet.mpc)."},
    {"leader_model", leader_model, METH_VARARGS, "Leader model along a nominal (see fleet.controllers)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "fleet._kernels",
                                    "Hot loops of the control step (numpy references in fleet/).", -1, methods};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }

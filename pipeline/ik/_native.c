/* Compiled kinematics and Levenberg-Marquardt for a serial chain (float64).
 *
 * One definition of solve()'s and refine()'s refinement (Levenberg-Marquardt) and of
 * multi-start IK's damped least squares (pipeline/ik/dls.py), called by pipeline/ik/native.py
 * (which documents every argument and validates shapes; this file checks buffer sizes, so a
 * wrong call raises ValueError instead of reading out of bounds). The chain is the one
 * pipeline/kinematics/chain.py extracts from the pinocchio model: per joint, the joint
 * frame's placement in its parent joint frame (R row-major, p), its unit axis in its own
 * frame, its kind (0 revolute, 1 prismatic); then the end-effector frame's placement in the
 * last joint frame. FK and the frame Jacobian (pinocchio's LOCAL_WORLD_ALIGNED) are tested
 * against pinocchio (tests/test_native.py).
 *
 * Packed chain: nj records of 16 doubles [place_R(9) place_p(3) axis(3) kind(1)], then
 * ee_R(9) ee_p(3). Arrays are C-contiguous float64 unless said otherwise: q (n,nj),
 * R (n,3,3), p (n,3), J (n,6,nj). Arguments are taken through the buffer protocol (no
 * ctypes: its per-argument conversion cost more than one query's whole refinement).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define MAXJ 32
#define REC 16

static void matmul3(const double *A, const double *B, double *C) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

static void matvec3(const double *A, const double *v, double *out) {
    for (int i = 0; i < 3; i++) out[i] = A[3 * i] * v[0] + A[3 * i + 1] * v[1] + A[3 * i + 2] * v[2];
}

/* R_out = R @ Rot(axis, angle) (Rodrigues: I + s K + (1 - c) K^2). */
static void rotate(const double *R, const double *a, double angle, double *out) {
    double s = sin(angle), c = cos(angle), t = 1.0 - c;
    double x = a[0], y = a[1], z = a[2];
    double M[9] = {c + t * x * x,     t * x * y - s * z, t * x * z + s * y,
                   t * x * y + s * z, c + t * y * y,     t * y * z - s * x,
                   t * x * z - s * y, t * y * z + s * x, c + t * z * z};
    matmul3(R, M, out);
}

/* One configuration: end-effector R (9), p (3) and the frame Jacobian J (6*nj). */
static void fk_one(int nj, const double *chain, const double *q, double *R_out, double *p_out,
                   double *J) {
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, p[3] = {0, 0, 0}, tmp[9], v[3];
    double axw[MAXJ][3], org[MAXJ][3];
    int kinds[MAXJ];
    for (int i = 0; i < nj; i++) {
        const double *rec = chain + REC * i;
        matvec3(R, rec + 9, v);
        p[0] += v[0], p[1] += v[1], p[2] += v[2];
        matmul3(R, rec, tmp);
        memcpy(R, tmp, sizeof R);
        matvec3(R, rec + 12, axw[i]); /* the axis is the same before and after the motion */
        kinds[i] = (int)rec[15];
        if (kinds[i] == 0) {
            memcpy(org[i], p, sizeof p);
            rotate(R, rec + 12, q[i], tmp);
            memcpy(R, tmp, sizeof R);
        } else {
            p[0] += axw[i][0] * q[i], p[1] += axw[i][1] * q[i], p[2] += axw[i][2] * q[i];
            memcpy(org[i], p, sizeof p);
        }
    }
    const double *ee = chain + REC * nj;
    matvec3(R, ee + 9, v);
    p_out[0] = p[0] + v[0], p_out[1] = p[1] + v[1], p_out[2] = p[2] + v[2];
    matmul3(R, ee, R_out);
    for (int i = 0; i < nj; i++) {
        const double *a = axw[i];
        if (kinds[i] == 0) {
            double d0 = p_out[0] - org[i][0], d1 = p_out[1] - org[i][1], d2 = p_out[2] - org[i][2];
            J[0 * nj + i] = a[1] * d2 - a[2] * d1;
            J[1 * nj + i] = a[2] * d0 - a[0] * d2;
            J[2 * nj + i] = a[0] * d1 - a[1] * d0;
            J[3 * nj + i] = a[0], J[4 * nj + i] = a[1], J[5 * nj + i] = a[2];
        } else {
            J[0 * nj + i] = a[0], J[1 * nj + i] = a[1], J[2 * nj + i] = a[2];
            J[3 * nj + i] = 0, J[4 * nj + i] = 0, J[5 * nj + i] = 0;
        }
    }
}

/* Rotation vector (axis * angle) of the rotation matrix E (row-major), exact at any angle:
 * from the skew part v = 2 sin(angle) axis away from a half turn; near one (where v
 * vanishes) from the symmetric part S = cos(angle) I + (1 - cos(angle)) axis axis^T, whose
 * largest column gives the axis, signed by v. */
static void log3(const double *E, double *w) {
    double v0 = E[7] - E[5], v1 = E[2] - E[6], v2 = E[3] - E[1];
    double s = 0.5 * sqrt(v0 * v0 + v1 * v1 + v2 * v2); /* sin(angle) */
    double c = 0.5 * (E[0] + E[4] + E[8] - 1.0);       /* cos(angle) */
    double angle = atan2(s, c);
    if (angle < 1e-4) { /* angle / (2 sin(angle)) by its Taylor series */
        double f = 0.5 + angle * angle / 12.0;
        w[0] = v0 * f, w[1] = v1 * f, w[2] = v2 * f;
    } else if (angle < 3.141592653589793 - 1e-2) {
        double f = angle / (2.0 * s);
        w[0] = v0 * f, w[1] = v1 * f, w[2] = v2 * f;
    } else {
        int k = 0;
        if (E[4] > E[3 * k + k]) k = 1;
        if (E[8] > E[3 * k + k]) k = 2;
        double col[3];
        for (int j = 0; j < 3; j++) col[j] = 0.5 * (E[3 * j + k] + E[3 * k + j]);
        col[k] -= c;
        double nrm = sqrt(col[0] * col[0] + col[1] * col[1] + col[2] * col[2]);
        if (nrm < 1e-300) nrm = 1e-300;
        double sgn = (col[0] * v0 + col[1] * v1 + col[2] * v2) < 0 ? -1.0 : 1.0;
        for (int j = 0; j < 3; j++) w[j] = col[j] / nrm * sgn * angle;
    }
}

/* Errors e (6) = [p_t - p; log(R_t R^T)] and the Jacobian J (6*nj) of q. */
static void errors_one(int nj, const double *chain, const double *q, const double *Rt,
                       const double *pt, double *e, double *J) {
    double R[9], p[3], E[9];
    fk_one(nj, chain, q, R, p, J);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            E[3 * i + j] = Rt[3 * i] * R[3 * j] + Rt[3 * i + 1] * R[3 * j + 1] + Rt[3 * i + 2] * R[3 * j + 2];
    e[0] = pt[0] - p[0], e[1] = pt[1] - p[1], e[2] = pt[2] - p[2];
    log3(E, e + 3);
}

/* y (6) = A^-1 r for a symmetric positive definite A (6x6, row-major), by Cholesky in place
 * (A is overwritten by its lower factor). */
static void spd_solve6(double *A, const double *r, double *y) {
    for (int a = 0; a < 6; a++) { /* in-place Cholesky, lower triangle */
        for (int b = 0; b < a; b++) {
            double acc = A[6 * a + b];
            for (int c = 0; c < b; c++) acc -= A[6 * a + c] * A[6 * b + c];
            A[6 * a + b] = acc / A[7 * b];
        }
        double acc = A[7 * a];
        for (int c = 0; c < a; c++) acc -= A[6 * a + c] * A[6 * a + c];
        A[7 * a] = sqrt(acc > 1e-300 ? acc : 1e-300);
    }
    for (int a = 0; a < 6; a++) { /* L z = r */
        double acc = r[a];
        for (int c = 0; c < a; c++) acc -= A[6 * a + c] * y[c];
        y[a] = acc / A[7 * a];
    }
    for (int a = 5; a >= 0; a--) { /* L^T y = z */
        double acc = y[a];
        for (int c = a + 1; c < 6; c++) acc -= A[6 * c + a] * y[c];
        y[a] = acc / A[7 * a];
    }
}

/* A (6x6) = Jw Jw^T over the columns without skip[j] set (skip NULL: every column). */
static void gram6(int nj, const double *Jw, const int *skip, double *A) {
    for (int a = 0; a < 6; a++)
        for (int b = 0; b <= a; b++) {
            double acc = 0;
            for (int j = 0; j < nj; j++)
                if (!skip || !skip[j]) acc += Jw[a * nj + j] * Jw[b * nj + j];
            A[6 * a + b] = A[6 * b + a] = acc;
        }
}

/* dq (nj) = Jw^T (Jw Jw^T + mu I)^-1 r, mu = lam * mean diag(Jw Jw^T) + 1e-9; columns with
 * skip[j] set are treated as zero. Cholesky: the matrix is symmetric positive definite. */
static void damped_step(int nj, const double *Jw, const double *r, double lam, const int *skip,
                        double *dq) {
    double A[36], y[6];
    gram6(nj, Jw, skip, A);
    double mean = (A[0] + A[7] + A[14] + A[21] + A[28] + A[35]) / 6.0;
    double mu = lam * mean + 1e-9;
    for (int a = 0; a < 6; a++) A[7 * a] += mu;
    spd_solve6(A, r, y);
    for (int j = 0; j < nj; j++) {
        double acc = 0;
        if (!skip || !skip[j])
            for (int a = 0; a < 6; a++) acc += Jw[a * nj + j] * y[a];
        dq[j] = acc;
    }
}

/* Damped least squares from one seed per row, each row to its end (pipeline/ik/dls.py's
 * Solver.solve, which documents it): q (n,nj) in place; per row its position and rotation
 * errors, the iterations it used, whether it converged. A row stops when both tolerances
 * hold, after more than `stall` iterations without a 1% better score (position and rotation
 * errors in units of their tolerances, summed), or at `iters`. */
static void pl_dls(int nj, const double *chain, const double *lower, const double *upper,
                   int64_t n, const double *Rt, const double *pt, double *q, int iters,
                   double pos_tol, double rot_tol, double damping, double max_step, int stall,
                   double *pos_err, double *rot_err, int32_t *used, uint8_t *converged) {
    double e[6], J[6 * MAXJ], A[36], y[6], dq[MAXJ];
    for (int64_t i = 0; i < n; i++) {
        double *qi = q + i * nj, best = INFINITY, ep, ew;
        int since = 0, it = 0, ok;
        for (int j = 0; j < nj; j++) qi[j] = fmin(fmax(qi[j], lower[j]), upper[j]);
        for (;;) {
            errors_one(nj, chain, qi, Rt + 9 * i, pt + 3 * i, e, J);
            ep = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
            ew = sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5]);
            ok = ep < pos_tol && ew < rot_tol;
            double score = ep / pos_tol + ew / rot_tol;
            if (score < 0.99 * best) best = score, since = 0;
            else since++;
            if (ok || since > stall || it >= iters) break;
            gram6(nj, J, NULL, A);
            for (int a = 0; a < 6; a++) A[7 * a] += damping * damping;
            spd_solve6(A, e, y);
            double norm = 0;
            for (int j = 0; j < nj; j++) {
                double acc = 0;
                for (int a = 0; a < 6; a++) acc += J[a * nj + j] * y[a];
                dq[j] = acc, norm += acc * acc;
            }
            norm = sqrt(norm);
            double scale = fmin(max_step / fmax(norm, 1e-12), 1.0);
            for (int j = 0; j < nj; j++)
                qi[j] = fmin(fmax(qi[j] + dq[j] * scale, lower[j]), upper[j]);
            it++;
        }
        pos_err[i] = ep, rot_err[i] = ew, used[i] = it, converged[i] = (uint8_t)ok;
    }
}

/* |r|^2, and whether both halves lie inside the unit ball. */
static double cost_of(const double *r, int *done) {
    double sp = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    double sw = r[3] * r[3] + r[4] * r[4] + r[5] * r[5];
    *done = sp < 1.0 && sw < 1.0;
    return sp + sw;
}

static void pl_fk_jacobian(int nj, const double *chain, int64_t n, const double *q, double *R,
                    double *p, double *J) {
    for (int64_t i = 0; i < n; i++)
        fk_one(nj, chain, q + i * nj, R + 9 * i, p + 3 * i, J + 6 * nj * i);
}

static void pl_pose_errors(int nj, const double *chain, int64_t n, const double *q, const double *Rt,
                    const double *pt, double *e, double *J) {
    for (int64_t i = 0; i < n; i++)
        errors_one(nj, chain, q + i * nj, Rt + 9 * i, pt + 3 * i, e + 6 * i, J + 6 * nj * i);
}

/* Levenberg-Marquardt in place on q (n,nj); see levenberg_marquardt_rt in pipeline/ik/lm.py.
 * Row i's target is R_t, p_t row i / tdiv (tdiv = 1: one per row; = group: one per pose).
 * Returns 0, or -1 when memory runs out. */
static int pl_levenberg_marquardt(int nj, const double *chain, const double *lower, const double *upper,
                           int64_t n, const double *Rt, const double *pt, double *q, int iters,
                           double pos_tol, double rot_tol, double damping, double down,
                           double up, int64_t group, int64_t tdiv,
                           const int64_t *need, double *pos_err, double *rot_err,
                           uint8_t *converged, int32_t *converged_at) {
    int64_t poses = group > 0 ? n / group : 0;
    double *e = malloc(sizeof(double) * 6 * n), *J = malloc(sizeof(double) * 6 * nj * n);
    double *cost = malloc(sizeof(double) * n), *lam = malloc(sizeof(double) * n);
    uint8_t *live = malloc(n ? n : 1);
    int64_t *count = need ? calloc(poses ? poses : 1, sizeof(int64_t)) : NULL;
    if (!e || !J || !cost || !lam || !live || (need && !count)) {
        free(e), free(J), free(cost), free(lam), free(live), free(count);
        return -1;
    }
    double w[6] = {1 / pos_tol, 1 / pos_tol, 1 / pos_tol, 1 / rot_tol, 1 / rot_tol, 1 / rot_tol};
    for (int64_t i = 0; i < n; i++) {
        double *qi = q + i * nj, r[6];
        for (int j = 0; j < nj; j++) qi[j] = fmin(fmax(qi[j], lower[j]), upper[j]);
        errors_one(nj, chain, qi, Rt + 9 * (i / tdiv), pt + 3 * (i / tdiv), e + 6 * i,
                   J + 6 * nj * i);
        for (int a = 0; a < 6; a++) r[a] = e[6 * i + a] * w[a];
        int done;
        cost[i] = cost_of(r, &done);
        converged[i] = (uint8_t)done;
        converged_at[i] = done ? 0 : -1;
        lam[i] = damping;
        if (need && done) count[i / group]++;
    }
    for (int64_t i = 0; i < n; i++) live[i] = !converged[i] && (!need || count[i / group] < need[i / group]);
    double Jw[6 * MAXJ], dq[MAXJ], qn[MAXJ], en[6], Jn[6 * MAXJ], r[6], rn[6];
    int blocked[MAXJ];
    for (int it = 1; it <= iters; it++) {
        int any = 0, newly = 0;
        for (int64_t i = 0; i < n; i++) {
            if (!live[i]) continue;
            any = 1;
            double *qi = q + i * nj, *Ji = J + 6 * nj * i;
            for (int a = 0; a < 6; a++) {
                r[a] = e[6 * i + a] * w[a];
                for (int j = 0; j < nj; j++) Jw[a * nj + j] = Ji[a * nj + j] * w[a];
            }
            damped_step(nj, Jw, r, lam[i], NULL, dq);
            int out = 0;
            for (int j = 0; j < nj; j++) {
                qn[j] = qi[j] + dq[j];
                out |= qn[j] < lower[j] || qn[j] > upper[j];
            }
            if (out) { /* active set: joints pushed further out of a limit are frozen */
                int anyb = 0;
                for (int j = 0; j < nj; j++) {
                    blocked[j] = (qi[j] <= lower[j] + 1e-9 && dq[j] < 0) ||
                                 (qi[j] >= upper[j] - 1e-9 && dq[j] > 0);
                    anyb |= blocked[j];
                }
                if (anyb) damped_step(nj, Jw, r, lam[i], blocked, dq);
                for (int j = 0; j < nj; j++) qn[j] = fmin(fmax(qi[j] + dq[j], lower[j]), upper[j]);
            }
            errors_one(nj, chain, qn, Rt + 9 * (i / tdiv), pt + 3 * (i / tdiv), en, Jn);
            for (int a = 0; a < 6; a++) rn[a] = en[a] * w[a];
            int done;
            double cn = cost_of(rn, &done);
            if (cn < cost[i]) {
                memcpy(qi, qn, sizeof(double) * nj);
                memcpy(e + 6 * i, en, sizeof en);
                memcpy(Ji, Jn, sizeof(double) * 6 * nj);
                cost[i] = cn;
                lam[i] = fmax(lam[i] * down, 1e-9);
                if (done) {
                    converged[i] = 1, converged_at[i] = it, live[i] = 0, newly = 1;
                    if (need) count[i / group]++;
                }
            } else {
                lam[i] = fmin(lam[i] * up, 1e9);
            }
        }
        if (!any) break;
        if (need && newly) /* rows of poses with enough converged rows stop */
            for (int64_t i = 0; i < n; i++)
                if (live[i] && count[i / group] >= need[i / group]) live[i] = 0;
    }
    for (int64_t i = 0; i < n; i++) {
        const double *ei = e + 6 * i;
        pos_err[i] = sqrt(ei[0] * ei[0] + ei[1] * ei[1] + ei[2] * ei[2]);
        rot_err[i] = sqrt(ei[3] * ei[3] + ei[4] * ei[4] + ei[5] * ei[5]);
    }
    free(e), free(J), free(cost), free(lam), free(live), free(count);
    return 0;
}

/* -- Python bindings: buffers in, buffers written in place -- */

typedef struct {
    Py_buffer b[12];
    int n;
} buffers;

static void release(buffers *bs) {
    for (int i = 0; i < bs->n; i++) PyBuffer_Release(&bs->b[i]);
}

/* The buffer of obj (C-contiguous, writable if asked) holding at least `count` items of
 * `itemsize` bytes, or NULL with the error set (the caller checks dtypes). */
static void *take(buffers *bs, PyObject *obj, Py_ssize_t count, Py_ssize_t itemsize,
                  int writable, const char *name) {
    Py_buffer *b = &bs->b[bs->n];
    if (PyObject_GetBuffer(obj, b, (writable ? PyBUF_WRITABLE : 0) | PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    bs->n++;
    if (b->len < count * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: %zd bytes, expected at least %zd", name, b->len,
                     count * itemsize);
        return NULL;
    }
    return b->buf;
}

static PyObject *py_fk_jacobian(PyObject *self, PyObject *args) {
    int nj;
    Py_ssize_t n;
    PyObject *oc, *oq, *oR, *op, *oJ;
    if (!PyArg_ParseTuple(args, "inOOOOO", &nj, &n, &oc, &oq, &oR, &op, &oJ)) return NULL;
    if (nj < 1 || nj > MAXJ || n < 0) return PyErr_Format(PyExc_ValueError, "bad sizes");
    buffers bs = {.n = 0};
    const double *c = take(&bs, oc, REC * nj + 12, 8, 0, "chain");
    const double *q = c ? take(&bs, oq, n * nj, 8, 0, "q") : NULL;
    double *R = q ? take(&bs, oR, 9 * n, 8, 1, "R") : NULL;
    double *p = R ? take(&bs, op, 3 * n, 8, 1, "p") : NULL;
    double *J = p ? take(&bs, oJ, 6 * nj * n, 8, 1, "J") : NULL;
    if (J) pl_fk_jacobian(nj, c, n, q, R, p, J);
    release(&bs);
    if (!J) return NULL;
    Py_RETURN_NONE;
}

static PyObject *py_pose_errors(PyObject *self, PyObject *args) {
    int nj;
    Py_ssize_t n;
    PyObject *oc, *oq, *oRt, *opt, *oe, *oJ;
    if (!PyArg_ParseTuple(args, "inOOOOOO", &nj, &n, &oc, &oq, &oRt, &opt, &oe, &oJ))
        return NULL;
    if (nj < 1 || nj > MAXJ || n < 0) return PyErr_Format(PyExc_ValueError, "bad sizes");
    buffers bs = {.n = 0};
    const double *c = take(&bs, oc, REC * nj + 12, 8, 0, "chain");
    const double *q = c ? take(&bs, oq, n * nj, 8, 0, "q") : NULL;
    const double *Rt = q ? take(&bs, oRt, 9 * n, 8, 0, "R_t") : NULL;
    const double *pt = Rt ? take(&bs, opt, 3 * n, 8, 0, "p_t") : NULL;
    double *e = pt ? take(&bs, oe, 6 * n, 8, 1, "e") : NULL;
    double *J = e ? take(&bs, oJ, 6 * nj * n, 8, 1, "J") : NULL;
    if (J) pl_pose_errors(nj, c, n, q, Rt, pt, e, J);
    release(&bs);
    if (!J) return NULL;
    Py_RETURN_NONE;
}

static PyObject *py_levenberg_marquardt(PyObject *self, PyObject *args) {
    int nj, iters;
    Py_ssize_t n, group, tdiv;
    double pos_tol, rot_tol, damping, down, up;
    PyObject *oc, *olo, *ohi, *oRt, *opt, *oq, *oneed, *ope, *ore, *ook, *oat;
    if (!PyArg_ParseTuple(args, "inOOOOOOidddddnnOOOOO", &nj, &n, &oc, &olo, &ohi, &oRt, &opt,
                          &oq, &iters, &pos_tol, &rot_tol, &damping, &down, &up, &group, &tdiv,
                          &oneed, &ope, &ore, &ook, &oat))
        return NULL;
    if (nj < 1 || nj > MAXJ || n < 0 || group < 1 || n % group || iters < 0 || tdiv < 1 ||
        n % tdiv)
        return PyErr_Format(PyExc_ValueError, "bad sizes");
    if (!(pos_tol > 0 && rot_tol > 0))
        return PyErr_Format(PyExc_ValueError, "tolerances must be positive");
    buffers bs = {.n = 0};
    int ok = 1;
    const double *c = take(&bs, oc, REC * nj + 12, 8, 0, "chain");
    const double *lo = c ? take(&bs, olo, nj, 8, 0, "lower") : NULL;
    const double *hi = lo ? take(&bs, ohi, nj, 8, 0, "upper") : NULL;
    const double *Rt = hi ? take(&bs, oRt, 9 * (n / tdiv), 8, 0, "R_t") : NULL;
    const double *pt = Rt ? take(&bs, opt, 3 * (n / tdiv), 8, 0, "p_t") : NULL;
    double *q = pt ? take(&bs, oq, n * nj, 8, 1, "q") : NULL;
    const int64_t *need = NULL;
    if (q && oneed != Py_None) {
        need = take(&bs, oneed, n / group, 8, 0, "need");
        ok = need != NULL;
    }
    double *pe = q && ok ? take(&bs, ope, n, 8, 1, "pos_err") : NULL;
    double *re = pe ? take(&bs, ore, n, 8, 1, "rot_err") : NULL;
    uint8_t *conv = re ? take(&bs, ook, n, 1, 1, "converged") : NULL;
    int32_t *at = conv ? take(&bs, oat, n, 4, 1, "converged_at") : NULL;
    int rc = 0;
    if (at) {
        Py_BEGIN_ALLOW_THREADS
        rc = pl_levenberg_marquardt(nj, c, lo, hi, n, Rt, pt, q, iters, pos_tol, rot_tol,
                                    damping, down, up, group, tdiv, need, pe, re, conv, at);
        Py_END_ALLOW_THREADS
    }
    release(&bs);
    if (!at) return NULL;
    if (rc == -1) return PyErr_NoMemory();
    Py_RETURN_NONE;
}

static PyObject *py_dls(PyObject *self, PyObject *args) {
    int nj, iters, stall;
    Py_ssize_t n;
    double pos_tol, rot_tol, damping, max_step;
    PyObject *oc, *olo, *ohi, *oRt, *opt, *oq, *ope, *ore, *oit, *ook;
    if (!PyArg_ParseTuple(args, "inOOOOOOiddddiOOOO", &nj, &n, &oc, &olo, &ohi, &oRt, &opt, &oq,
                          &iters, &pos_tol, &rot_tol, &damping, &max_step, &stall, &ope, &ore,
                          &oit, &ook))
        return NULL;
    if (nj < 1 || nj > MAXJ || n < 0 || iters < 0 || stall < 0)
        return PyErr_Format(PyExc_ValueError, "bad sizes");
    if (!(pos_tol > 0 && rot_tol > 0 && max_step > 0 && damping >= 0))
        return PyErr_Format(PyExc_ValueError, "tolerances and max_step must be positive");
    buffers bs = {.n = 0};
    const double *c = take(&bs, oc, REC * nj + 12, 8, 0, "chain");
    const double *lo = c ? take(&bs, olo, nj, 8, 0, "lower") : NULL;
    const double *hi = lo ? take(&bs, ohi, nj, 8, 0, "upper") : NULL;
    const double *Rt = hi ? take(&bs, oRt, 9 * n, 8, 0, "R_t") : NULL;
    const double *pt = Rt ? take(&bs, opt, 3 * n, 8, 0, "p_t") : NULL;
    double *q = pt ? take(&bs, oq, n * nj, 8, 1, "q") : NULL;
    double *pe = q ? take(&bs, ope, n, 8, 1, "pos_err") : NULL;
    double *re = pe ? take(&bs, ore, n, 8, 1, "rot_err") : NULL;
    int32_t *used = re ? take(&bs, oit, n, 4, 1, "iters") : NULL;
    uint8_t *conv = used ? take(&bs, ook, n, 1, 1, "converged") : NULL;
    if (conv) {
        Py_BEGIN_ALLOW_THREADS
        pl_dls(nj, c, lo, hi, n, Rt, pt, q, iters, pos_tol, rot_tol, damping, max_step, stall, pe,
               re, used, conv);
        Py_END_ALLOW_THREADS
    }
    release(&bs);
    if (!conv) return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"fk_jacobian", py_fk_jacobian, METH_VARARGS, "fk_jacobian(nj, n, chain, q, R, p, J)"},
    {"pose_errors", py_pose_errors, METH_VARARGS, "pose_errors(nj, n, chain, q, R_t, p_t, e, J)"},
    {"levenberg_marquardt", py_levenberg_marquardt, METH_VARARGS,
     "levenberg_marquardt(nj, n, chain, lower, upper, R_t, p_t, q, iters, pos_tol, rot_tol, "
     "damping, down, up, group, tdiv, need|None, pos_err, rot_err, converged, converged_at)"},
    {"dls", py_dls, METH_VARARGS,
     "dls(nj, n, chain, lower, upper, R_t, p_t, q, iters, pos_tol, rot_tol, damping, max_step, "
     "stall, pos_err, rot_err, iters_used, converged)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, .m_name = "_native", .m_size = -1,
                                    .m_methods = methods};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&module); }

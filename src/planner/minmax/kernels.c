/* The min-max solver's scalar loops (planner.minmax.kernels): step-length ratios, curved-constraint
   roots, the diagonal part of the condensed matrix, strict feasibility and the fused elementwise
   updates of an iteration. Each reproduces its numpy twin in planner/minmax/kernels.py operation by
   operation (same IEEE double expressions in the same order; built with -ffp-contract=off so that no
   multiply-add is fused), so results are identical with or without a C compiler. */

#include <math.h>

/* min over dx_i < 0 of -x_i / dx_i; INFINITY if there is none; NAN if a ratio is NAN (as numpy's min) */
static double ratio(int n, const double *x, const double *dx) {
    double best = INFINITY;
    for (int i = 0; i < n; i++) {
        if (dx[i] < 0.0) {
            double r = -x[i] / dx[i];
            if (r != r) return NAN;
            if (r < best) best = r;
        }
    }
    return best;
}

/* out[0] = ratio(f, jdv) (if jdv), out[1] = ratio(lam, dlam) (if dlam) */
void mm_ratios(int n, const double *f, const double *jdv, const double *lam, const double *dlam,
               double *out) {
    out[0] = jdv ? ratio(n, f, jdv) : INFINITY;
    out[1] = dlam ? ratio(n, lam, dlam) : INFINITY;
}

/* smallest positive root over the curved rows of F + t J dv - t^2 b, b = F + J dv - F(v + dv);
   -1 if F(v + dv) is not finite, -2 if no row is curved, INFINITY if no positive root */
double mm_curved(int n, const double *f, const double *jdv, const double *f1) {
    for (int i = 0; i < n; i++)
        if (!isfinite(f1[i])) return -1.0;
    double t_min = INFINITY;
    int curved = 0;
    for (int i = 0; i < n; i++) {
        double a = jdv[i], ff = f[i];
        double bb = (ff + a) - f1[i];
        if (!(bb > 1e-14 * (1.0 + fabs(ff)))) continue;
        curved = 1;
        double disc = a * a + 4.0 * bb * ff;
        if (!(disc >= 0.0) || disc == INFINITY) continue;
        disc = sqrt(disc);
        double den = a > 0.0 ? 2.0 * bb : disc - a;
        if (den == 0.0) continue;
        double root = a > 0.0 ? (a + disc) / den : 2.0 * ff / den;
        if (0.0 < root && root < t_min) t_min = root;
    }
    return curved ? t_min : -2.0;
}

/* W[c, c] -= sum over single-entry rows r of J (column c) of (J[r, c] sd[r]) J[r, c]; J[r, c] at
   r row_stride + c col_stride, W row-major (n x n), work: n doubles (the per-column sums, accumulated
   in the order of the entries, as numpy's bincount does) */
void mm_condense_diag(int nnz, const long *rows, const long *cols, long row_stride, long col_stride,
                      const double *jac, const double *sd, int n, double *w, double *work) {
    for (int c = 0; c < n; c++) work[c] = 0.0;
    for (int k = 0; k < nnz; k++) {
        double val = jac[rows[k] * row_stride + cols[k] * col_stride];
        work[cols[k]] += (val * sd[rows[k]]) * val;
    }
    for (int c = 0; c < n; c++) w[c * (long)n + c] -= work[c];
}

/* top of an iteration: dscale = lam / F, sd = sign dscale, inv_f = 1 / F (m rows); out[0] = max |g_l|
   (n entries), out[1] = max lam F, out[2] = 1 if the nh entries of hess are finite (maxima are NAN if
   an entry is NAN, as numpy's) */
void mm_top(int m, const double *lam, const double *f, const double *sign, double *dscale, double *sd,
            double *inv_f, int n, const double *grad_l, long nh, const double *hess, double *out) {
    double gmax = -INFINITY, cmax = -INFINITY;
    int gnan = 0, cnan = 0;
    for (int i = 0; i < n; i++) {
        double a = fabs(grad_l[i]);
        if (a != a) gnan = 1; else if (a > gmax) gmax = a;
    }
    for (int i = 0; i < m; i++) {
        double c = lam[i] * f[i];
        if (c != c) cnan = 1; else if (c > cmax) cmax = c;
        dscale[i] = lam[i] / f[i];
        sd[i] = sign[i] * dscale[i];
        inv_f[i] = 1.0 / f[i];
    }
    int finite = 1;
    for (long i = 0; i < nh; i++)
        if (!isfinite(hess[i])) { finite = 0; break; }
    out[0] = gnan ? NAN : gmax;
    out[1] = cnan ? NAN : cmax;
    out[2] = finite;
}

/* predictor: dlam_aff = -lam - dscale jdv0; out[0], out[1] = the ratios of (f, jdv0) and (lam, dlam_aff) */
void mm_affine(int m, const double *lam, const double *f, const double *dscale, const double *jdv0,
               double *dlam_aff, double *out) {
    for (int i = 0; i < m; i++) dlam_aff[i] = -lam[i] - dscale[i] * jdv0[i];
    out[0] = ratio(m, f, jdv0);
    out[1] = ratio(m, lam, dlam_aff);
}

/* x + a dx for two pairs (the affine point of the predictor) */
void mm_axpy2(int m, double a, const double *x1, const double *dx1, double *o1, const double *x2,
              const double *dx2, double *o2) {
    for (int i = 0; i < m; i++) { o1[i] = x1[i] + a * dx1[i]; o2[i] = x2[i] + a * dx2[i]; }
}

/* dlam = mu inv_f - lam - dscale (jdv [+ q]) */
void mm_dlam(int m, double mu, const double *inv_f, const double *lam, const double *dscale,
             const double *jdv, const double *q, double *dlam) {
    if (q)
        for (int i = 0; i < m; i++) dlam[i] = mu * inv_f[i] - lam[i] - dscale[i] * (jdv[i] + q[i]);
    else
        for (int i = 0; i < m; i++) dlam[i] = mu * inv_f[i] - lam[i] - dscale[i] * jdv[i];
}

/* second-order correction: q = F(v + dv) - F - J dv where below -0.1 F, else 0; sdq = sd q;
   returns -1 if F(v + dv) is not finite, 1 if some q != 0, else 0 */
int mm_soc(int m, const double *f1, const double *f, const double *jdv, const double *sd, double *q,
           double *sdq) {
    for (int i = 0; i < m; i++)
        if (!isfinite(f1[i])) return -1;
    int any = 0;
    for (int i = 0; i < m; i++) {
        double qi = f1[i] - f[i] - jdv[i];
        qi = qi < -0.1 * f[i] ? qi : 0.0;
        if (qi != 0.0) any = 1;
        q[i] = qi;
        sdq[i] = sd[i] * qi;
    }
    return any;
}

/* lam + a dlam, floored at 1e-300 (NAN kept, as numpy's maximum) */
void mm_lam_update(int m, double a, const double *lam, const double *dlam, double *out) {
    for (int i = 0; i < m; i++) {
        double x = lam[i] + a * dlam[i];
        out[i] = (x != x || x > 1e-300) ? x : 1e-300;
    }
}

/* 1 if every f_i > 0 and finite, else 0 */
int mm_positive(int n, const double *f) {
    for (int i = 0; i < n; i++)
        if (!(f[i] > 0.0) || f[i] == INFINITY) return 0;
    return 1;
}

/* The RTI's C kernels (pinnvs.control.mpc.rti): the condensing's backward pass and the whole
 * QP part of one real-time iteration in one call.
 *
 * 1. pinnvs_condense_bwd: the backward pass of rti.condense alone (tested against NumPy).
 *    Row-major arrays: A (N, nx, nx), B (N, nx, nu), P (N+1, nx, N nu), Wx, qxc (N, nx),
 *    Wu, qu (N, nu); outputs H (N nu, N nu), h (N nu); work: at least 3 nx nx + nx nu + 2 nx.
 *    With M_N = diag(Wx_N), lambda_N = qxc_N:
 *      H_jj = B_j' M_{j+1} B_j + diag(Wu_j),  h_j = B_j' lambda_{j+1} + qu_j,
 *      H_ij = (P_{j+1})_i' M_{j+1} B_j  (i < j),
 *      M_j = diag(Wx_j) + A_j' M_{j+1} A_j,  lambda_j = qxc_j + A_j' lambda_{j+1}.
 *
 * 2. pinnvs_rti_qp: everything of RTISolver.iterate after the model's F and J (cost weights,
 *    forward sensitivities, the soft state box's active set, condensing, regularisation, the
 *    projected-Newton box QP, the update of X and U, and Eq. 20's cost and the largest slack of
 *    the new plan), the same arithmetic as the NumPy path, with BLAS/LAPACK (dgemm, dpotrf,
 *    dpotrs: SciPy's OpenBLAS, passed in as function pointers) for the products and the
 *    Cholesky factors. No allocation: every buffer comes from the caller (rti_args).
 *
 *    Move blocking (nblk < N): the inputs are held over blocks, stage i using block blk[i]
 *    (non-decreasing, blk[0] = 0, blk[N-1] = nblk - 1); the QP is then in the nblk nu block
 *    steps, P (N+1, nx, nblk nu) and H = sum_i P_i' Wx_i P_i + sum_i E_i' Wu_i E_i
 *    (E_i selects stage i's block), the same QP as the dense one with dU = E dV.
 */
#include <math.h>
#include <string.h>
#include <time.h>

#include "blas_rm.h"     /* dgemm_f, gemm_rm */

static double now_s(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

void pinnvs_condense_bwd(int N, int nx, int nu, const double *restrict A,
                         const double *restrict B, const double *restrict P,
                         const double *restrict Wx, const double *restrict qxc,
                         const double *restrict Wu, const double *restrict qu,
                         double *restrict H, double *restrict h, double *restrict work)
{
    const int nU = N * nu;
    /* disjoint slices of work: restrict-qualified so that the compiler vectorises */
    double *restrict M = work;
    double *restrict MA = work + nx * nx;
    double *restrict Mn = work + 2 * nx * nx;
    double *restrict MB = work + 3 * nx * nx;
    double *restrict lam = work + 3 * nx * nx + nx * nu;
    double *restrict lamn = work + 3 * nx * nx + nx * nu + nx;
    memset(M, 0, sizeof(double) * nx * nx);
    for (int r = 0; r < nx; ++r) {
        M[r * nx + r] = Wx[(N - 1) * nx + r];
        lam[r] = qxc[(N - 1) * nx + r];
    }
    for (int j = N - 1; j >= 0; --j) {
        const double *Bj = B + (long)j * nx * nu, *Aj = A + (long)j * nx * nx;
        /* MB = M Bj */
        for (int r = 0; r < nx; ++r) {
            double *mb = MB + r * nu;
            for (int c = 0; c < nu; ++c) mb[c] = 0.0;
            for (int k = 0; k < nx; ++k) {
                const double m = M[r * nx + k];
                const double *b = Bj + k * nu;
                for (int c = 0; c < nu; ++c) mb[c] += m * b[c];
            }
        }
        /* H_jj = Bj' MB + diag(Wu_j); h_j = Bj' lam + qu_j */
        for (int a = 0; a < nu; ++a) {
            double hv = qu[j * nu + a];
            for (int k = 0; k < nx; ++k) hv += Bj[k * nu + a] * lam[k];
            h[j * nu + a] = hv;
            for (int c = 0; c < nu; ++c) {
                double s = 0.0;
                for (int k = 0; k < nx; ++k) s += Bj[k * nu + a] * MB[k * nu + c];
                H[(long)(j * nu + a) * nU + j * nu + c] = s + (a == c ? Wu[j * nu + a] : 0.0);
            }
        }
        if (j == 0) break;
        /* H[0:nu j, block j] = P_{j+1}[:, :nu j]' MB, and its transpose */
        const double *Pj = P + (long)(j + 1) * nx * nU;
        const int w = nu * j;
        /* accumulate over k with P's rows contiguous in i */
        for (int i = 0; i < w; ++i)
            for (int c = 0; c < nu; ++c) H[(long)i * nU + j * nu + c] = 0.0;
        for (int k = 0; k < nx; ++k) {
            const double *prow = Pj + (long)k * nU, *mb = MB + k * nu;
            for (int i = 0; i < w; ++i) {
                const double p = prow[i];
                double *hrow = H + (long)i * nU + j * nu;
                for (int c = 0; c < nu; ++c) hrow[c] += p * mb[c];
            }
        }
        for (int i = 0; i < w; ++i)
            for (int c = 0; c < nu; ++c)
                H[(long)(j * nu + c) * nU + i] = H[(long)i * nU + j * nu + c];
        /* MA = M Aj; Mn = Aj' MA + diag(Wx_{j-1}); lamn = qxc_{j-1} + Aj' lam */
        for (int r = 0; r < nx; ++r) {
            double *ma = MA + r * nx;
            for (int c = 0; c < nx; ++c) ma[c] = 0.0;
            for (int k = 0; k < nx; ++k) {
                const double m = M[r * nx + k];
                const double *a = Aj + k * nx;
                for (int c = 0; c < nx; ++c) ma[c] += m * a[c];
            }
        }
        for (int r = 0; r < nx; ++r) {
            double *mn = Mn + r * nx;
            for (int c = 0; c < nx; ++c) mn[c] = 0.0;
            lamn[r] = qxc[(j - 1) * nx + r];
        }
        for (int k = 0; k < nx; ++k) {
            const double *a = Aj + k * nx, *ma = MA + k * nx;
            const double l = lam[k];
            for (int r = 0; r < nx; ++r) {
                const double akr = a[r];
                double *mn = Mn + r * nx;
                for (int c = 0; c < nx; ++c) mn[c] += akr * ma[c];
                lamn[r] += akr * l;
            }
        }
        for (int r = 0; r < nx; ++r) Mn[r * nx + r] += Wx[(j - 1) * nx + r];
        memcpy(M, Mn, sizeof(double) * nx * nx);
        memcpy(lam, lamn, sizeof(double) * nx);
    }
}

/* ---- one real-time iteration's QP part ---------------------------------------------------- */
typedef void (*dgemv_f)(const char *, const int *, const int *, const double *, const double *,
                        const int *, const double *, const int *, const double *, double *,
                        const int *);
typedef void (*dpotrf_f)(const char *, const int *, double *, const int *, int *);
typedef void (*dpotrs_f)(const char *, const int *, const int *, const double *, const int *,
                         double *, const int *, int *);

typedef struct {
    int N, nx, nu, nb, nblk, max_iter;
    double reg, tol;
    const double *J;       /* (N, nx, nx + nu): [A_i | B_i] */
    const double *F;       /* (N, nx): F(Xbar_i, Ubar_i) */
    const double *Xbar;    /* (N + 1, nx), Xbar[0] = eta[k] */
    const double *Ubar;    /* (N, nu) */
    const double *eta_d;   /* (nx) */
    const double *u_ref;   /* (nu): the hover input */
    const double *wx, *wu; /* (N): Eq. 20's stage weights */
    const double *Q, *R;   /* (nx), (nu): diagonals */
    const int *x_idx;      /* (nb): bounded states */
    const double *x_lo, *x_hi, *rho_x; /* (nb) */
    const double *u_lo, *u_hi;         /* (nu) */
    const int *blk;        /* (N): block of each stage (move blocking), or NULL */
    double *X, *U;         /* outputs (N + 1, nx), (N, nu) */
    double *out;           /* outputs [J, slack_max, qp_factorisations, then the seconds of
                            * sensitivities, condensing, QP, update + cost] */
    double *P;             /* (N + 1, nx, nV), nV = nblk nu: caller zeroes it once */
    double *c;             /* (N + 1, nx) */
    double *Wx, *qx;       /* (N, nx) */
    double *H, *h;         /* (nV, nV), (nV) */
    double *work;          /* pinnvs_rti_work_size doubles */
    int *iwork;            /* 2 nV ints */
    int warm_qp;           /* guess the box QP's active set from the warm plan's inputs */
    signed char *guess;    /* (nV): that guess (work) */
    signed char *act;      /* (nV): the box QP's active set (output) */
    dgemm_f dgemm;
    dpotrf_f dpotrf;
    dpotrs_f dpotrs;
    dgemv_f dgemv;
} rti_args;

long pinnvs_rti_work_size(int N, int nx, int nu, int nblk)
{
    const long nV = (long)nblk * nu;
    (void)N;
    return 3L * nx * nx + 2L * nx * nu + 4L * nx + nV * nV + 9L * nV + (long)nx * nV + 16;
}

/* 1/2 x'Hx + h'x and Hx (H symmetric: a row-major H is its own column-major transpose) */
static double quad(dgemv_f gemv, const double *H, const double *x, const double *h, int n,
                   double *Hx)
{
    const double one = 1.0, zero = 0.0;
    const int inc = 1;
    gemv("N", &n, &n, &one, H, &n, x, &inc, &zero, Hx, &inc);
    double f = 0.0;
    for (int i = 0; i < n; ++i) f += x[i] * (0.5 * Hx[i] + h[i]);
    return f;
}

/* argmin 1/2 x'Hx + h'x, lb <= x <= ub: rti.box_qp's projected Newton, step for step.
 * guess (n: -1 at the lower bound, +1 at the upper, 0 free; NULL or all 0: none), e.g. the
 * previous step's active set shifted: the first Newton system is then the free block of the
 * guess (x on the guessed bounds) instead of the whole H; the iterations that follow are the
 * same and end at the same minimiser (the QP is strictly convex), in fewer factorisations
 * when the guess is right. act (n, or NULL): the active set of the result, for the next guess.
 * Returns the number of Cholesky factorisations, or -1 if a factor failed. */
static int box_qp_c(const rti_args *a, int n, const double *H, const double *h,
                    const double *lb, const double *ub, double *x, double *work, int *iwork,
                    const signed char *guess, signed char *act_out)
{
    double *L = work;                 /* n n */
    double *g = L + (long)n * n;      /* n */
    double *dx = g + n, *xn = dx + n, *Hx = xn + n, *rhs = Hx + n;
    int *fr = iwork;
    int info = 0, one = 1;
    int warm = 0;
    if (guess != NULL)
        for (int i = 0; i < n; ++i)
            if (guess[i] != 0) { warm = 1; break; }
    if (!warm) {
        memcpy(L, H, sizeof(double) * n * n);
        a->dpotrf("L", &n, L, &n, &info);
        if (info != 0) return -1;
        for (int i = 0; i < n; ++i) x[i] = -h[i];
        a->dpotrs("L", &n, &one, L, &n, x, &n, &info);
        int inside = 1;
        for (int i = 0; i < n; ++i)
            if (!(x[i] >= lb[i] && x[i] <= ub[i])) { inside = 0; break; }
        if (inside) {
            if (act_out != NULL) memset(act_out, 0, (size_t)n);
            return 1;
        }
    } else {
        /* x on the guessed bounds, the free block solved: H_ff x_f = -(h_f + H_fa x_a) */
        int nf = 0;
        for (int i = 0; i < n; ++i) {
            if (guess[i] < 0) x[i] = lb[i];
            else if (guess[i] > 0) x[i] = ub[i];
            else { x[i] = 0.0; fr[nf++] = i; }
        }
        for (int p = 0; p < nf; ++p) {
            const double *hr = H + (long)fr[p] * n;
            double s = h[fr[p]];
            for (int j = 0; j < n; ++j) s += hr[j] * x[j];    /* x_f = 0 here */
            rhs[p] = -s;
            for (int q = 0; q < nf; ++q) L[(long)p * nf + q] = hr[fr[q]];
        }
        if (nf > 0) {
            a->dpotrf("L", &nf, L, &nf, &info);
            if (info != 0) return -1;
            a->dpotrs("L", &nf, &one, L, &nf, rhs, &nf, &info);
            for (int p = 0; p < nf; ++p) x[fr[p]] = rhs[p];
        }
    }
    double scale = 1.0;
    for (int i = 0; i < n; ++i) {
        x[i] = fmin(fmax(x[i], lb[i]), ub[i]);
        if (fabs(h[i]) > scale) scale = fabs(h[i]);
    }
    int nfac = 1;
    for (int it = 0; it < a->max_iter; ++it) {
        const double f0 = quad(a->dgemv, H, x, h, n, Hx);
        int nf = 0;
        double gmax = 0.0;
        for (int i = 0; i < n; ++i) {
            g[i] = Hx[i] + h[i];
            const int act = (x[i] <= lb[i] && g[i] > 0) || (x[i] >= ub[i] && g[i] < 0);
            if (!act) {
                fr[nf++] = i;
                if (fabs(g[i]) > gmax) gmax = fabs(g[i]);
            }
        }
        if (nf == 0 || gmax <= a->tol * scale) break;
        for (int p = 0; p < nf; ++p) {
            const double *hr = H + (long)fr[p] * n;
            for (int q = 0; q < nf; ++q) L[(long)p * nf + q] = hr[fr[q]];
            rhs[p] = -g[fr[p]];
        }
        a->dpotrf("L", &nf, L, &nf, &info);
        if (info != 0) return -1;
        a->dpotrs("L", &nf, &one, L, &nf, rhs, &nf, &info);
        ++nfac;
        memset(dx, 0, sizeof(double) * n);
        for (int p = 0; p < nf; ++p) dx[fr[p]] = rhs[p];
        double alpha = 1.0;
        for (int ls = 0; ls < 30; ++ls) {
            double gd = 0.0;
            for (int i = 0; i < n; ++i) {
                xn[i] = fmin(fmax(x[i] + alpha * dx[i], lb[i]), ub[i]);
                gd += g[i] * (xn[i] - x[i]);
            }
            if (quad(a->dgemv, H, xn, h, n, Hx) <= f0 + 1e-4 * gd) break;
            alpha *= 0.5;
        }
        if (memcmp(xn, x, sizeof(double) * n) == 0) break;
        memcpy(x, xn, sizeof(double) * n);
    }
    if (act_out != NULL)
        for (int i = 0; i < n; ++i)
            act_out[i] = (signed char)(x[i] <= lb[i] ? -1 : (x[i] >= ub[i] ? 1 : 0));
    return nfac;
}

/* Returns the QP's factorisations (>= 1), -1 if the condensed Hessian is not positive
 * definite. */
int pinnvs_rti_qp(const rti_args *a)
{
    const int N = a->N, nx = a->nx, nu = a->nu, nb = a->nb, ldj = nx + nu;
    const int blocked = a->blk != NULL && a->nblk < N;
    const int nV = blocked ? a->nblk * nu : N * nu;
    double *P = a->P, *c = a->c, *Wx = a->Wx, *qx = a->qx, *H = a->H, *h = a->h;
    /* work layout */
    double *M = a->work, *MA = M + nx * nx, *MB = MA + nx * nx, *MBt = MB + nx * nu;
    double *lam = MBt + nx * nu, *lamn = lam + nx;
    double *lb = lamn + 3 * nx, *ub = lb + nV, *dU = ub + nV, *qpw = dU + nV;
    double *WP = qpw + (long)nV * nV + 6L * nV;   /* (nx, nV): blocked condensing */
    double t0 = now_s(), t1, t2, t3;
    /* 1. cost weights and the forward sensitivities c (gaps rolled out) and P */
    memset(c, 0, sizeof(double) * nx);
    for (int i = 0; i < N; ++i) {
        const double *Ai = a->J + (long)i * nx * ldj, *Bi = Ai + nx;
        const double *d_x = a->F + (long)i * nx, *xb1 = a->Xbar + (long)(i + 1) * nx;
        double *ci = c + (long)i * nx, *ci1 = ci + nx;
        for (int r = 0; r < nx; ++r) {
            ci1[r] = d_x[r] - xb1[r];
            Wx[i * nx + r] = a->wx[i] * a->Q[r];
            qx[i * nx + r] = Wx[i * nx + r] * (xb1[r] - a->eta_d[r]);
        }
        if (i > 0) {      /* c_{i+1} = A_i c_i + d_i (a row-major A is BLAS's A'; c_0 = 0) */
            const double one = 1.0;
            const int inc = 1;
            a->dgemv("T", &nx, &nx, &one, Ai, &ldj, ci, &inc, &one, ci1, &inc);
        }
        double *Pi = P + (long)i * nx * nV, *Pi1 = Pi + (long)nx * nV;
        const int col = blocked ? a->blk[i] * nu : i * nu;   /* this stage's input columns */
        int w = col;                                          /* columns already reached */
        if (blocked && i > 0) {
            w = (a->blk[i - 1] + 1) * nu;
        }
        if (i > 0 && w > 0)
            gemm_rm(a->dgemm, 0, 0, nx, w, nx, 1.0, Ai, ldj, Pi, nV, 0.0, Pi1, nV);
        if (blocked && w > col) {          /* the block continues: add B_i to its columns */
            for (int r = 0; r < nx; ++r)
                for (int k = 0; k < nu; ++k) Pi1[(long)r * nV + col + k] += Bi[(long)r * ldj + k];
        } else {
            for (int r = 0; r < nx; ++r)
                for (int k = 0; k < nu; ++k) Pi1[(long)r * nV + col + k] = Bi[(long)r * ldj + k];
        }
    }
    /* 2. the soft state box at the linearised prediction Xbar + c: its active set */
    for (int i = 0; i < N; ++i) {
        const double *xb1 = a->Xbar + (long)(i + 1) * nx, *ci1 = c + (long)(i + 1) * nx;
        for (int q = 0; q < nb; ++q) {
            const int s = a->x_idx[q];
            const double xh = xb1[s] + ci1[s];
            const int over = xh > a->x_hi[q], under = xh < a->x_lo[q];
            if (over || under) {
                const double bound = over ? a->x_hi[q] : a->x_lo[q];
                Wx[i * nx + s] += a->rho_x[q];
                qx[i * nx + s] += a->rho_x[q] * (xb1[s] - bound);
            }
        }
        /* the constant-term gradient at dX = c: qxc = qx + Wx c (kept in qx) */
        for (int r = 0; r < nx; ++r) qx[i * nx + r] += Wx[i * nx + r] * ci1[r];
    }
    t1 = now_s();
    /* 3. condense */
    if (!blocked) {
        memset(M, 0, sizeof(double) * nx * nx);
        for (int r = 0; r < nx; ++r) {
            M[r * nx + r] = Wx[(N - 1) * nx + r];
            lam[r] = qx[(N - 1) * nx + r];
        }
        for (int j = N - 1; j >= 0; --j) {
            const double *Aj = a->J + (long)j * nx * ldj, *Bj = Aj + nx;
            const double *wu = a->wu;
            /* MB = M Bj (nx, nu) */
            gemm_rm(a->dgemm, 0, 0, nx, nu, nx, 1.0, M, nx, Bj, ldj, 0.0, MB, nu);
            /* H_jj = Bj' MB + Wu_j;  h_j = Bj' lam + qu_j */
            double *Hjj = H + (long)j * nu * nV + j * nu;
            gemm_rm(a->dgemm, 1, 0, nu, nu, nx, 1.0, Bj, ldj, MB, nu, 0.0, Hjj, nV);
            for (int p = 0; p < nu; ++p) {
                const double Wu = wu[j] * a->R[p];
                Hjj[(long)p * nV + p] += Wu;
                double s = Wu * (a->Ubar[j * nu + p] - a->u_ref[p]);
                for (int k = 0; k < nx; ++k) s += Bj[(long)k * ldj + p] * lam[k];
                h[j * nu + p] = s;
            }
            if (j == 0) break;
            /* H[0:nu j, block j] = P_{j+1}[:, :nu j]' MB, and the transpose */
            const double *Pj1 = P + (long)(j + 1) * nx * nV;
            const int w = nu * j;
            gemm_rm(a->dgemm, 1, 0, w, nu, nx, 1.0, Pj1, nV, MB, nu, 0.0, H + j * nu, nV);
            for (int i = 0; i < w; ++i)
                for (int p = 0; p < nu; ++p)
                    H[(long)(j * nu + p) * nV + i] = H[(long)i * nV + j * nu + p];
            /* M <- Aj' M Aj + diag(Wx_{j-1});  lam <- qxc_{j-1} + Aj' lam */
            gemm_rm(a->dgemm, 0, 0, nx, nx, nx, 1.0, M, nx, Aj, ldj, 0.0, MA, nx);
            gemm_rm(a->dgemm, 1, 0, nx, nx, nx, 1.0, Aj, ldj, MA, nx, 0.0, M, nx);
            for (int r = 0; r < nx; ++r) {
                M[r * nx + r] += Wx[(j - 1) * nx + r];
                lamn[r] = qx[(j - 1) * nx + r];
            }
            for (int k = 0; k < nx; ++k) {
                const double *ak = Aj + (long)k * ldj;
                const double l = lam[k];
                for (int r = 0; r < nx; ++r) lamn[r] += ak[r] * l;
            }
            memcpy(lam, lamn, sizeof(double) * nx);
        }
    } else {
        /* H = sum_i P_i' Wx_i P_i + sum_i E_i' Wu_i E_i; h = sum_i P_i' qxc_i + E_i' qu_i */
        memset(H, 0, sizeof(double) * nV * nV);
        memset(h, 0, sizeof(double) * nV);
        for (int i = 1; i <= N; ++i) {
            const double *Pi = P + (long)i * nx * nV, *w_ = Wx + (long)(i - 1) * nx;
            const double *q_ = qx + (long)(i - 1) * nx;
            const int w = (a->blk[i - 1] + 1) * nu;
            for (int r = 0; r < nx; ++r) {
                for (int k = 0; k < w; ++k) WP[(long)r * nV + k] = w_[r] * Pi[(long)r * nV + k];
                for (int k = 0; k < w; ++k) h[k] += q_[r] * Pi[(long)r * nV + k];
            }
            gemm_rm(a->dgemm, 1, 0, w, w, nx, 1.0, Pi, nV, WP, nV, 1.0, H, nV);
        }
        for (int i = 0; i < N; ++i) {
            const int col = a->blk[i] * nu;
            for (int p = 0; p < nu; ++p) {
                const double Wu = a->wu[i] * a->R[p];
                H[(long)(col + p) * nV + col + p] += Wu;
                h[col + p] += Wu * (a->Ubar[i * nu + p] - a->u_ref[p]);
            }
        }
    }
    t2 = now_s();
    /* 4. regularisation, bounds, the box QP */
    if (a->reg != 0.0) {
        /* max |H_ij| of a positive semi-definite H is its largest diagonal entry
         * (|H_ij| <= sqrt(H_ii H_jj)): no scan of the whole matrix */
        double hmax = 0.0;
        for (int k = 0; k < nV; ++k) hmax = fmax(hmax, fabs(H[(long)k * nV + k]));
        for (int k = 0; k < nV; ++k) H[(long)k * nV + k] += a->reg * hmax;
    }
    /* the box of the steps: stage i's input Ubar_i + dU_(blk i) in [u_lo, u_hi] for every
     * stage of a block (one box per stage without blocking) */
    for (int k = 0; k < nV; ++k) {
        lb[k] = -INFINITY;
        ub[k] = INFINITY;
    }
    for (int i = 0; i < N; ++i) {
        const int col = blocked ? a->blk[i] * nu : i * nu;
        for (int p = 0; p < nu; ++p) {
            lb[col + p] = fmax(lb[col + p], a->u_lo[p] - a->Ubar[i * nu + p]);
            ub[col + p] = fmin(ub[col + p], a->u_hi[p] - a->Ubar[i * nu + p]);
        }
    }
    /* the warm plan's inputs that sit on a bound (to round-off) guess the QP's active set:
     * a saturated input of the shifted plan is likely to stay saturated */
    if (a->warm_qp) {
        for (int i = 0; i < N; ++i) {
            const int col = blocked ? a->blk[i] * nu : i * nu;
            if (blocked && i > 0 && a->blk[i] == a->blk[i - 1]) continue;
            for (int p = 0; p < nu; ++p) {
                const double v = a->Ubar[i * nu + p], lo = a->u_lo[p], hi = a->u_hi[p];
                const double eps = 1e-12 * (1.0 + fabs(hi - lo));
                a->guess[col + p] = (signed char)(v <= lo + eps ? -1 : (v >= hi - eps ? 1 : 0));
            }
        }
    }
    const int nfac = box_qp_c(a, nV, H, h, lb, ub, dU, qpw, a->iwork,
                              a->warm_qp ? a->guess : NULL, a->act);
    if (nfac < 0) return -1;
    t3 = now_s();
    /* 5. the new iterate: U = clip(Ubar + E dU), X = Xbar + c + P dU */
    for (int i = 0; i < N; ++i) {
        const int col = blocked ? a->blk[i] * nu : i * nu;
        for (int p = 0; p < nu; ++p) {
            const double v = a->Ubar[i * nu + p] + dU[col + p];
            a->U[i * nu + p] = fmin(fmax(v, a->u_lo[p]), a->u_hi[p]);
        }
    }
    memcpy(a->X, a->Xbar, sizeof(double) * nx);
    for (int i = 1; i <= N; ++i) {
        const double *Pi = P + (long)i * nx * nV;
        int w = blocked ? (a->blk[i - 1] + 1) * nu : i * nu;
        double *xi = a->X + (long)i * nx;
        for (int r = 0; r < nx; ++r) xi[r] = a->Xbar[(long)i * nx + r] + c[(long)i * nx + r];
        const double one = 1.0;
        const int inc = 1;
        a->dgemv("T", &w, &nx, &one, Pi, &nV, dU, &inc, &one, xi, &inc);   /* += P_i dU */
    }
    /* 6. Eq. 20 plus the slack penalty at the new plan, and the largest slack */
    double J = 0.0, smax = 0.0;
    for (int i = 1; i <= N; ++i) {
        const double *xi = a->X + (long)i * nx, *ui = a->U + (long)(i - 1) * nu;
        double sx = 0.0, su = 0.0, ss = 0.0;
        for (int r = 0; r < nx; ++r) {
            const double e = xi[r] - a->eta_d[r];
            sx += e * e * a->Q[r];
        }
        for (int p = 0; p < nu; ++p) {
            const double e = ui[p] - a->u_ref[p];
            su += e * e * a->R[p];
        }
        for (int q = 0; q < nb; ++q) {
            const double v = xi[a->x_idx[q]];
            const double s = fmax(0.0, fmax(v - a->x_hi[q], a->x_lo[q] - v));
            ss += s * s * a->rho_x[q];
            if (s > smax) smax = s;
        }
        J += a->wx[i - 1] * sx + a->wu[i - 1] * su + ss;
    }
    a->out[0] = J;
    a->out[1] = smax;
    a->out[2] = nfac;
    a->out[3] = t1 - t0;
    a->out[4] = t2 - t1;
    a->out[5] = t3 - t2;
    a->out[6] = now_s() - t3;
    return nfac;
}

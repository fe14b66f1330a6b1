/* Learned models' flow maps and Jacobians for all stages in one call, generic in the weights
 * (pinnvs.control.mpc.codegen's "kernel" backend).
 *
 * The weights are data, not code: one compiled library serves every trained network of any
 * architecture (the layer sizes are arguments), so a newly trained model costs no compile.
 *
 * pinnvs_mlp_fj: a tanh MLP y = W_L tanh(... tanh(W_1 z + b_1) ...) + b_L on a batch of B
 *   rows and its Jacobian dy/dz[:, j0:j0+nj] in closed form (pinnvs.learn.mlp.mlp_jacobian's
 *   reverse order, J = W_L D_(L-1) W_(L-1) ... D_1 W_1 with D_l = diag(1 - h_l^2)), every
 *   product one dgemm over the stacked batch.
 *
 * pinnvs_flownet_fj: the PINN / data-driven flow map of pinnvs.learn.flow,
 *   Phi = eta + T (c + s * N([T / T_scale, (eta - m_eta) / s_eta, (u - m_u) / s_u])),
 *   A = I + T diag(s) J_eta diag(1 / s_eta), B = T diag(s) J_u diag(1 / s_u).
 *
 * Row-major arrays throughout; BLAS's dgemm (SciPy's OpenBLAS) is passed in as a pointer.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "blas_rm.h"     /* dgemm_f, gemm_rm */

/* tanh without a libm call, branch-free so that the compiler vectorises it over a layer:
 * tanh|x| = (1 - e) / (1 + e) with e = exp(-2 min(|x|, 20)) = 2^k p(r) (range reduction,
 * |r| <= ln2 / 2, a degree-13 Taylor polynomial, 2^k from its exponent bits); below
 * |x| = 1/8 the odd Taylor series of tanh to x^17 (no cancellation in 1 - e). Both are
 * computed and one is selected. Absolute error about 1e-16 against libm's tanh (tested);
 * tanh(+-inf) = +-1; NaN stays NaN. */
static inline double tanh_fast(double x)
{
    const double ax = fabs(x);
    const double x2 = x * x;
    double ps = 6404582.0 / 10854718875.0;
    ps = ps * x2 - 929569.0 / 638512875.0;
    ps = ps * x2 + 21844.0 / 6081075.0;
    ps = ps * x2 - 1382.0 / 155925.0;
    ps = ps * x2 + 62.0 / 2835.0;
    ps = ps * x2 - 17.0 / 315.0;
    ps = ps * x2 + 2.0 / 15.0;
    ps = ps * x2 - 1.0 / 3.0;
    const double ys = ax + ax * x2 * ps;
    const double t = -2.0 * (ax < 20.0 ? ax : 20.0);          /* in [-40, 0]; NaN -> -40 */
    const double shift = 6755399441055744.0;                  /* 1.5 2^52: round to nearest */
    const double kf = (t * 1.4426950408889634 + shift) - shift;
    const double r = (t - kf * 0.6931471803691238) - kf * 1.9082149292705877e-10;
    double p = 1.0 / 6227020800.0;
    p = p * r + 1.0 / 479001600.0;
    p = p * r + 1.0 / 39916800.0;
    p = p * r + 1.0 / 3628800.0;
    p = p * r + 1.0 / 362880.0;
    p = p * r + 1.0 / 40320.0;
    p = p * r + 1.0 / 5040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    const uint64_t bits = (uint64_t)((int64_t)kf + 1023) << 52;   /* 2^k, k in [-58, 0] */
    double scale;
    memcpy(&scale, &bits, sizeof scale);
    const double e = p * scale;
    double y = ax < 0.125 ? ys : (1.0 - e) / (1.0 + e);
    y = ax == ax ? y : ax;                                    /* NaN stays NaN */
    return copysign(y, x);
}

/* work: at least pinnvs_mlp_work_size(L, sizes, B) doubles */
long pinnvs_mlp_work_size(int L, const int *sizes, int B)
{
    long hid = 0, wmax = 0;
    for (int l = 1; l < L; ++l) {
        hid += sizes[l];
        if (sizes[l] > wmax) wmax = sizes[l];
    }
    return (long)B * hid + 2L * B * sizes[L] * wmax + 8;
}

/* Ws[l] (sizes[l+1], sizes[l]), bs[l] (sizes[l+1]); Z (B, sizes[0]); outputs Y (B, n_out),
 * G (B, n_out, nj) = dY/dZ[:, j0:j0+nj]. W1J: NULL, or W_1[:, j0:j0+nj] copied and padded
 * with zero columns to njp >= nj (a multiple of the SIMD width makes the last product
 * faster); then G is (B, n_out, njp), its last njp - nj columns zero. */
void pinnvs_mlp_fj(int L, const int *sizes, const double *const *Ws, const double *const *bs,
                   int B, const double *Z, int j0, int nj, const double *W1J, int njp,
                   double *Y, double *G, double *work, dgemm_f dgemm)
{
    const int n_out = sizes[L];
    double *Hs[64];
    double *p = work;
    for (int l = 1; l < L; ++l) {
        Hs[l] = p;
        p += (long)B * sizes[l];
    }
    long wmax = 0;
    for (int l = 1; l < L; ++l)
        if (sizes[l] > wmax) wmax = sizes[l];
    double *G1 = p, *G2 = p + (long)B * n_out * wmax;
    /* forward */
    const double *in = Z;
    for (int l = 0; l < L; ++l) {
        const int n_in = sizes[l], n_o = sizes[l + 1];
        double *o = (l == L - 1) ? Y : Hs[l + 1];
        for (int b = 0; b < B; ++b) memcpy(o + (long)b * n_o, bs[l], sizeof(double) * n_o);
        gemm_rm(dgemm, 0, 1, B, n_o, n_in, 1.0, in, n_in, Ws[l], n_in, 1.0, o, n_o);
        if (l < L - 1)
            for (long k = 0; k < (long)B * n_o; ++k) o[k] = tanh_fast(o[k]);
        in = o;
    }
    if (G == NULL) return;
    const double *Wj = W1J != NULL ? W1J : Ws[0] + j0;
    const int ldw = W1J != NULL ? njp : sizes[0], ncol = W1J != NULL ? njp : nj;
    if (L == 1) {                 /* affine: the Jacobian is W_1's columns */
        for (int b = 0; b < B; ++b)
            for (int r = 0; r < n_out; ++r)
                memcpy(G + ((long)b * n_out + r) * ncol, Wj + (long)r * ldw,
                       sizeof(double) * ncol);
        return;
    }
    /* backward: G1 = W_L D_(L-1) per row (B n_out, w), then through the hidden layers */
    int w = sizes[L - 1];
    for (int b = 0; b < B; ++b) {
        const double *h = Hs[L - 1] + (long)b * w;
        for (int r = 0; r < n_out; ++r) {
            const double *wr = Ws[L - 1] + (long)r * w;
            double *g = G1 + ((long)b * n_out + r) * w;
            for (int k = 0; k < w; ++k) g[k] = wr[k] * (1.0 - h[k] * h[k]);
        }
    }
    for (int l = L - 2; l >= 1; --l) {
        const int wn = sizes[l];
        /* G2 = G1 W_(l+1) : (B n_out, wn) */
        gemm_rm(dgemm, 0, 0, B * n_out, wn, w, 1.0, G1, w, Ws[l], wn, 0.0, G2, wn);
        for (int b = 0; b < B; ++b) {
            const double *h = Hs[l] + (long)b * wn;
            for (int r = 0; r < n_out; ++r) {
                double *g = G2 + ((long)b * n_out + r) * wn;
                for (int k = 0; k < wn; ++k) g[k] *= 1.0 - h[k] * h[k];
            }
        }
        double *t = G1;
        G1 = G2;
        G2 = t;
        w = wn;
    }
    /* G = G1 W_1[:, j0:j0+nj] (padded) */
    gemm_rm(dgemm, 0, 0, B * n_out, ncol, w, 1.0, G1, w, Wj, ldw, 0.0, G, ncol);
}

/* The PINN / data-driven flow map at B = N stages: F (N, nx), J (N, nx, nx + nu).
 * sc: [1/T_scale] then m_eta, 1/s_eta (nx each), m_u, 1/s_u (nu each), c, s (nx each).
 * W1J (sizes[1], njp): W_1's columns of eta and u, zero-padded to njp >= nx + nu.
 * work: pinnvs_mlp_work_size(...) + N (1 + nx + nu) + N nx njp doubles. */
void pinnvs_flownet_fj(int L, const int *sizes, const double *const *Ws,
                       const double *const *bs, const double *W1J, int njp, int N, int nx,
                       int nu, double T, const double *sc, const double *eta, const double *u,
                       double *F, double *J, double *work, dgemm_f dgemm)
{
    const int n_in = 1 + nx + nu, nz = nx + nu;
    const double inv_Ts = sc[0], *m_eta = sc + 1, *is_eta = m_eta + nx, *m_u = is_eta + nx;
    const double *is_u = m_u + nu, *c_out = is_u + nu, *s_out = c_out + nx;
    double *Z = work, *G = Z + (long)N * n_in, *mw = G + (long)N * nx * njp;
    for (int b = 0; b < N; ++b) {
        double *z = Z + (long)b * n_in;
        z[0] = T * inv_Ts;
        for (int k = 0; k < nx; ++k) z[1 + k] = (eta[(long)b * nx + k] - m_eta[k]) * is_eta[k];
        for (int k = 0; k < nu; ++k) z[1 + nx + k] = (u[(long)b * nu + k] - m_u[k]) * is_u[k];
    }
    pinnvs_mlp_fj(L, sizes, Ws, bs, N, Z, 1, nz, W1J, njp, F, G, mw, dgemm);
    for (int b = 0; b < N; ++b) {
        double *f = F + (long)b * nx;
        const double *e = eta + (long)b * nx;
        for (int r = 0; r < nx; ++r) {
            f[r] = e[r] + T * (c_out[r] + s_out[r] * f[r]);
            const double ts = T * s_out[r];
            const double *g = G + ((long)b * nx + r) * njp;
            double *j = J + ((long)b * nx + r) * nz;
            for (int k = 0; k < nx; ++k) j[k] = ts * g[k] * is_eta[k];
            for (int k = 0; k < nu; ++k) j[nx + k] = ts * g[nx + k] * is_u[k];
            j[r] += 1.0;
        }
    }
}

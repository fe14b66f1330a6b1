/* The backward pass of the RTI's condensing (pinnvs.control.mpc.rti.condense), in C.
 *
 * Row-major arrays: A (N, nx, nx), B (N, nx, nu), P (N+1, nx, N nu), Wx, qxc (N, nx),
 * Wu, qu (N, nu); outputs H (N nu, N nu), h (N nu); work: at least 3 nx nx + nx nu + 2 nx.
 * With M_N = diag(Wx_N), lambda_N = qxc_N:
 *   H_jj = B_j' M_{j+1} B_j + diag(Wu_j),  h_j = B_j' lambda_{j+1} + qu_j,
 *   H_ij = (P_{j+1})_i' M_{j+1} B_j  (i < j),
 *   M_j = diag(Wx_j) + A_j' M_{j+1} A_j,  lambda_j = qxc_j + A_j' lambda_{j+1}.
 */
#include <string.h>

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

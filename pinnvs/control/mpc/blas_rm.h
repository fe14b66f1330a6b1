/* Row-major matrix products through column-major BLAS, shared by the RTI's C kernels
 * (condense.c) and the learned models' kernels (model_kernels.c); included by both, shipped
 * beside them as package data and hashed with each source (codegen.compile_package_source).
 *
 * dgemm is SciPy's OpenBLAS dgemm, passed in by the caller as a function pointer. */
#ifndef PINNVS_BLAS_RM_H
#define PINNVS_BLAS_RM_H

typedef void (*dgemm_f)(const char *, const char *, const int *, const int *, const int *,
                        const double *, const double *, const int *, const double *,
                        const int *, const double *, double *, const int *);

/* row-major C (m x n) = alpha op(A) op(B) + beta C, through column-major BLAS
 * (C' = op(B)' op(A)'); ta, tb: transpose A, B; nothing to do when m or n is 0 */
static void gemm_rm(dgemm_f g, int ta, int tb, int m, int n, int k, double alpha,
                    const double *A, int lda, const double *B, int ldb, double beta, double *C,
                    int ldc)
{
    if (m <= 0 || n <= 0) return;
    const char a = ta ? 'T' : 'N', b = tb ? 'T' : 'N';
    g(&b, &a, &n, &m, &k, &alpha, B, &ldb, A, &lda, &beta, C, &ldc);
}

#endif

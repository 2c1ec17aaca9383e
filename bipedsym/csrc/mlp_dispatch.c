/* The portable build's entry points: the AVX2 copy where the CPU has AVX2, else the generic x86-64
   one, and for gram the AVX-512 copy where the CPU (and the OS) has AVX-512F; all compute the same
   bits (no contraction, fixed-order sums), the vector ones four at a time. */
#include "cpu.h"

/* the prototypes of each copy, then of the entry points */
#define KERNEL_API "mlp_api.h"
#include "copies_api.h"

double mlp_residual(int I, int H, long N, const double* th, const double* xt, const double* y, double* r,
                    double* e, double bound) {
  return (cpu_avx2() ? mlp_residual_avx2 : mlp_residual_base)(I, H, N, th, xt, y, r, e, bound);
}
void mlp_jacobian_rows(int I, int H, long N, const double* th, const double* xt, const double* r, const double* e,
                       double* jt, double* sums) {
  (cpu_avx2() ? mlp_jacobian_rows_avx2 : mlp_jacobian_rows_base)(I, H, N, th, xt, r, e, jt, sums);
}
void gram(int R, long N, const double* A, double* G) {
  (cpu_avx512f() ? gram_avx512 : cpu_avx2() ? gram_avx2 : gram_base)(R, N, A, G);
}
int chol_solve(int P, const double* A, double mu, const double* b, double* L, double* x, double* lmin,
               double* dmax) {
  return (cpu_avx2() ? chol_solve_avx2 : chol_solve_base)(P, A, mu, b, L, x, lmin, dmax);
}

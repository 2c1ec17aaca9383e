/* The LM kernels' exported functions (defined in mlp_kernel.h, bound by bipedsym.learn.mlp_kernel,
   whose docstring gives each one's contract), named by KNAME: mlp_kernel.h includes this file under
   its copy's names (f_base, f_avx2, f_avx512, or f), mlp_dispatch.c (through copies_api.h) once per
   copy and once for the entry points, hence no include guard. */
double KNAME(mlp_residual)(int I, int H, long N, const double* th, const double* xt, const double* y, double* r,
                           double* e, double bound);
void KNAME(mlp_jacobian_rows)(int I, int H, long N, const double* th, const double* xt, const double* r,
                              const double* e, double* jt, double* sums);
void KNAME(gram)(int R, long N, const double* A, double* G);
int KNAME(chol_solve)(int P, const double* A, double mu, const double* b, double* L, double* x, double* lmin,
                      double* dmax);

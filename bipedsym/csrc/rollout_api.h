/* The rollout kernel's exported functions (defined in rollout_kernel.h and its dispatch files, bound
   by bipedsym.learn.rollout_kernel, whose docstring gives the contract), named by KNAME:
   rollout_kernel.h includes this file under its copy's names (f_base, f_avx2, f_avx512, or f),
   rollout_dispatch.c (through copies_api.h) once per copy and once for the entry points; the rest is
   declared once. */
#ifndef BIPEDSYM_ROLLOUT_API_H
#define BIPEDSYM_ROLLOUT_API_H
typedef struct rollout_model rollout_model; /* rollout_kernel.h */

/* Which copy the portable x86-64 build runs (0 generic, 1 AVX2 + FMA, 2 AVX-512), -1 in a one-copy
   build; rollout_set_isa(level) (tests) runs a lower one than the CPU allows, -1 the widest again. */
int rollout_isa(void);
void rollout_set_isa(int level);
#endif

int KNAME(rollout)(const rollout_model* m, const double* S, long n_rows, long n_starts, const long* starts,
                   long steps, const double* ground, long n_ground, double* out);
void KNAME(tanh_array)(long n, const double* z, double* out);

/* The portable x86-64 build's entry points: the AVX-512 copy where the CPU has AVX-512F, else the
   AVX2 + FMA one where it has both, else generic x86-64. The two AVX copies contract products and
   sums to FMA and give the same bits; the generic one (no FMA) differs from them in the last bits. */
#include "cpu.h"

/* the prototypes of each copy, then of the entry points */
#define KERNEL_API "rollout_api.h"
#include "copies_api.h"

static int forced = -1;
void rollout_set_isa(int level) { forced = level; } /* tests: run a lower copy than the CPU allows */
static int level(void) {
  const int has = cpu_avx512_full() ? 2 : cpu_avx2_fma() ? 1 : 0;
  return forced >= 0 && forced < has ? forced : has;
}
int rollout_isa(void) { return level(); }
int rollout(const rollout_model* m, const double* S, long n_rows, long n_starts, const long* starts, long steps,
            const double* ground, long n_ground, double* out) {
  const int l = level();
  return (l == 2 ? rollout_avx512 : l == 1 ? rollout_avx2 : rollout_base)(m, S, n_rows, n_starts, starts, steps,
                                                                          ground, n_ground, out);
}
void tanh_array(long n, const double* z, double* out) {
  const int l = level();
  (l == 2 ? tanh_array_avx512 : l == 1 ? tanh_array_avx2 : tanh_array_base)(n, z, out);
}

/* Load-time CPU dispatch of the portable build (bipedsym.cbuild): which instruction sets this CPU
   (and its OS: libgcc checks that the OS saves the wider registers) runs. Each kernel is compiled
   once per instruction set, as KNAME(f) = f_base, f_avx2, f_avx512 (the files <kernel>_<isa>.c),
   and its dispatch file calls the widest copy these checks allow. The answers are cached. */
#ifndef BIPEDSYM_CPU_H
#define BIPEDSYM_CPU_H

static inline int cpu_has(int* cached, int (*check)(void)) {
  if (*cached < 0) *cached = check();
  return *cached;
}

static inline int cpu_check_avx2(void) {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx2");
}

static inline int cpu_check_avx2_fma(void) {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}

static inline int cpu_check_avx512f(void) {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f");
}

/* AVX-512 with the subsets the rollout kernel's 8-wide code uses (and AVX2 + FMA). */
static inline int cpu_check_avx512_full(void) {
  __builtin_cpu_init();
  return cpu_check_avx2_fma() && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
         __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512bw");
}

static inline int cpu_avx2(void) { static int c = -1; return cpu_has(&c, cpu_check_avx2); }
static inline int cpu_avx2_fma(void) { static int c = -1; return cpu_has(&c, cpu_check_avx2_fma); }
static inline int cpu_avx512f(void) { static int c = -1; return cpu_has(&c, cpu_check_avx512f); }
static inline int cpu_avx512_full(void) { static int c = -1; return cpu_has(&c, cpu_check_avx512_full); }

#endif

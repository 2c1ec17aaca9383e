/* The rollout kernel for AVX-512 (8 doubles a vector). */
#pragma GCC target("avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")
#define KNAME(f) f##_avx512
#include "rollout_kernel.h"

/* The rollout kernel for AVX2 + FMA. */
#pragma GCC target("avx2,fma")
#define KNAME(f) f##_avx2
#include "rollout_kernel.h"

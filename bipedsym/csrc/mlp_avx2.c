/* The LM kernels for AVX2 (the portable build's copy for Haswell, Zen and later). */
#pragma GCC target("avx2")
#define KNAME(f) f##_avx2
#include "mlp_kernel.h"

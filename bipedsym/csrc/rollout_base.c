/* The rollout kernel for generic x86-64 (no FMA). */
#define KNAME(f) f##_base
#include "rollout_kernel.h"

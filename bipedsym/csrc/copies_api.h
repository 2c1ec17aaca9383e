/* The prototypes of a dispatched kernel's every copy and of its entry points, for <kernel>_dispatch.c:
   the header KERNEL_API (a <kernel>_api.h, whose prototypes are named by KNAME) included under each
   copy's names (f_base, f_avx2, f_avx512) and once under the entry points' (f). No include guard: a
   dispatch file includes it once, with its KERNEL_API. */
#ifndef KERNEL_API
#error "define KERNEL_API, the kernel's <kernel>_api.h, before including copies_api.h"
#endif
#define KNAME(f) f##_base
#include KERNEL_API
#undef KNAME
#define KNAME(f) f##_avx2
#include KERNEL_API
#undef KNAME
#define KNAME(f) f##_avx512
#include KERNEL_API
#undef KNAME
#define KNAME(f) f
#include KERNEL_API
#undef KNAME

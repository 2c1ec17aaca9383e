/* The LM kernels as one copy, for the flags the build gives (native, or not x86-64). */
#include "mlp_kernel.h"

/* The rollout kernel as one copy, for the flags the build gives (native, or not x86-64): no dispatch. */
#include "rollout_kernel.h"

int rollout_isa(void) { return -1; }
void rollout_set_isa(int level) { (void)level; }

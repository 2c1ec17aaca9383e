"""Optimal control on the generated CasADi functions: a periodic walking step by direct
collocation and IPOPT (`gait`)."""

from bipedsym.ocp.gait import (
    GAIT_ARRAYS,
    GAIT_META,
    SWAP,
    Gait,
    GaitSettings,
    dynamics_residual,
    figures,
    initial_guess,
    load_gait,
    solve,
    surrogate_example,
)

__all__ = ["GAIT_ARRAYS", "GAIT_META", "SWAP", "Gait", "GaitSettings", "dynamics_residual", "figures",
           "initial_guess", "load_gait", "solve", "surrogate_example"]

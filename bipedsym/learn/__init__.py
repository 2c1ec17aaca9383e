"""Learning the dynamics: Levenberg-Marquardt (`lm`), the paper's small networks and their inputs
(`networks`, with compiled training kernels in `mlp_kernel`), the trained one-step model and its
loader (`surrogate`), and the paper's evaluation indices (`metrics`).

Nothing is imported here: `networks` and `lm` need torch (the ``train`` extra), `surrogate` and
`metrics` do not.
"""

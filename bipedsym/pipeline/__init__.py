"""The pipeline stages that `make` and the `bipedsym` command run, apart from the library they
drive: the walking data set and seed sweeps (`dataset`), training and evaluating the paper's
networks (`train`), the benchmarks against MuJoCo (`bench`), and the figures (`figures`).

Nothing is imported here: each stage pulls in only what it needs.
"""

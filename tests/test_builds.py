"""The portable and native builds of the compiled code (`bipedsym.cbuild`, `$BIPEDSYM_BUILD`).

The portable build promises the same bits on every x86-64 CPU. That cannot be run on another CPU
here, so it is checked where the CPU enters: the portable kernels compiled for SSE2 only, with
their AVX2 clone, and for this machine's whole instruction set (-march=native, AVX-512 where
present) give identical results; its own exp, J^T J and Cholesky match the libraries they replace
to rounding; and LM training on them matches the native build's to rounding.
"""

from __future__ import annotations

import platform

import numpy as np
import pytest
import torch

from bipedsym import cbuild
from bipedsym.learn import mlp_kernel
from bipedsym.learn.networks import MLPNormalEquations, NARXNetwork, n_mlp_params

X86 = platform.machine() in ("x86_64", "AMD64")


@pytest.fixture
def portable(monkeypatch):
    monkeypatch.setenv("BIPEDSYM_BUILD", "portable")


def _problem(n=1531, n_inputs=5, n_hidden=7, seed=0):
    rng = np.random.default_rng(seed)
    xt = rng.normal(size=(n_inputs, n))
    y = np.tanh(xt[0] - 0.5 * xt[1]) + 0.1 * rng.normal(size=n)
    theta = rng.normal(size=n_mlp_params(n_inputs, n_hidden))
    theta[: n_hidden * n_inputs] *= 4.0  # some units saturate (exp over- and underflow)
    return xt, y, n_hidden, theta


def test_build_mode_is_validated(monkeypatch):
    monkeypatch.setenv("BIPEDSYM_BUILD", "fast")
    with pytest.raises(ValueError, match=r"BIPEDSYM_BUILD == 'fast', must be one of \('portable', 'native'\)"):
        cbuild.build_mode()
    monkeypatch.delenv("BIPEDSYM_BUILD")
    assert cbuild.build_mode() == "portable"  # the default, chosen for reproducibility (README)
    assert "-march=native" not in cbuild.arch_flags()
    monkeypatch.setenv("BIPEDSYM_BUILD", "native")
    assert cbuild.arch_flags() == ("-march=native",)


@pytest.mark.skipif(not X86, reason="instruction-set variants are x86-64's")
def test_portable_kernels_give_the_same_bits_for_every_instruction_set(portable):
    xt, y, h, theta = _problem()
    variants = {"sse2 only": ("-DBIPEDSYM_NO_CLONES",), "sse2 + avx2 clone": (),
                "this cpu (-march=native)": ("-DBIPEDSYM_NO_CLONES", "-march=native")}
    outs = {}
    for name, flags in variants.items():
        k = mlp_kernel.MLPKernel(xt, y, h, extra_flags=flags)
        sse = k.residual(theta)
        jtj, jte = k.normal_equations(theta)
        x, info, l_min, d_max = mlp_kernel.chol_solve(jtj, 1e-3, jte, lib=k._lib)  # this build's Cholesky
        assert info == 0
        outs[name] = [np.array([sse, l_min, d_max]), k.e.copy(), k.r.copy(), jtj.copy(), jte.copy(), x]
    ref = outs.pop("sse2 + avx2 clone")
    for name, arrays in outs.items():
        for a, b in zip(arrays, ref, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.skipif(not X86, reason="instruction-set variants are x86-64's")
def test_portable_gram_gives_the_same_bits_for_every_block_size(portable):
    """gram's blocks differ by instruction set (4 x 2 rows with SSE2, 6 x 2 AVX2, 8 x 4 AVX-512):
    every row count around those blocks and every sample tail (N mod 4), one copy per set; the
    8 x 4 block also from plain vector types, so that CPUs without AVX-512 check its arithmetic."""
    variants = {"sse2": ("-DBIPEDSYM_NO_CLONES",), "avx2": ("-DBIPEDSYM_NO_CLONES", "-mavx2"),
                "8 x 4, plain vectors": ("-DBIPEDSYM_NO_CLONES", "-DBIPEDSYM_GRAM_8X4"),
                "dispatched": (), "this cpu": ("-DBIPEDSYM_NO_CLONES", "-march=native")}
    libs = {name: mlp_kernel.library(extra_flags=flags) for name, flags in variants.items()}
    rng = np.random.default_rng(3)
    for rows in (1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 13, 25, 50):
        for n in (1, 3, 4, 6, 9, 402):
            a = rng.normal(size=(rows, n))
            out = {}
            for name, lib in libs.items():
                g = np.full((rows, rows), np.nan)
                lib.gram(rows, n, a.ctypes.data, g.ctypes.data)
                out[name] = g
            ref = out.pop("sse2")
            assert np.isfinite(ref).all()  # every entry written
            for name, g in out.items():
                np.testing.assert_array_equal(g, ref, err_msg=f"{name}, {rows} x {n}")


def test_portable_exp_is_within_a_few_ulp_and_saturates(portable):
    x = np.concatenate([np.linspace(-720.0, 720.0, 200_001), [np.nan, np.inf, -np.inf, 0.0, -0.0]])
    k = mlp_kernel.MLPKernel(x[None, :] / 2.0, np.zeros(len(x)), 1)
    k.residual(np.array([1.0, 0.0, 1.0, 0.0]))  # z = x, r = 1 / (exp(x) + 1)
    r = k.r[0]
    with np.errstate(over="ignore"):
        ref = 1.0 / (np.exp(x) + 1.0)
    inside = np.abs(x) < 700.0
    ulp = np.spacing(ref[inside])
    assert np.max(np.abs(r[inside] - ref[inside]) / ulp) <= 4.0
    big = np.isfinite(x) & (np.abs(x) >= 700.0)
    np.testing.assert_allclose(r[big], ref[big], rtol=0, atol=1e-300)  # 0 and 1 at the ends
    assert np.isnan(r[-5]) and r[-4] == 0.0 and r[-3] == 1.0 and r[-2] == r[-1] == 0.5


def test_gram_and_cholesky_match_blas_and_lapack_to_rounding(portable):
    rng = np.random.default_rng(1)
    for rows, n in ((1, 1), (3, 7), (50, 6801), (51, 4)):
        a = rng.normal(size=(rows, n))
        g = np.empty((rows, rows))
        mlp_kernel.library().gram(rows, n, a.ctypes.data, g.ctypes.data)
        ref = a @ a.T
        scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))  # |a_i| |a_j| bounds each entry
        np.testing.assert_allclose(g, ref, rtol=0, atol=8 * n * np.finfo(float).eps * scale.max())
        assert np.array_equal(g, g.T)  # symmetric to the bit: each pair summed once
    a = rng.normal(size=(40, 12))
    spd = a.T @ a
    b = rng.normal(size=12)
    x, info, l_min, d_max = mlp_kernel.chol_solve(spd, 1e-3, b)
    assert info == 0 and d_max == pytest.approx(np.diag(spd).max() + 1e-3, rel=1e-15)
    np.testing.assert_allclose(x, np.linalg.solve(spd + 1e-3 * np.eye(12), -b), rtol=1e-10, atol=0)
    assert l_min == pytest.approx(np.diag(np.linalg.cholesky(spd + 1e-3 * np.eye(12))).min(), rel=1e-12)
    _, info, _, _ = mlp_kernel.chol_solve(-spd, 0.0, b)
    assert info == 1  # the first pivot is negative
    with pytest.raises(ValueError, match=r"chol_solve needs a \(P, P\) and b \(P,\)"):
        mlp_kernel.chol_solve(spd, 0.0, b[:3])


def test_cholesky_takes_each_entrys_products_in_order(portable):
    """The column-oriented factorisation (vectorised across rows) rounds every entry as the plain
    row-by-row loop does, products in the order k = 0 .. j-1: the same bits as that loop in Python."""
    import math

    rng = np.random.default_rng(4)
    for p in (1, 2, 5, 13, 30):
        a = rng.normal(size=(p, p + 2))
        spd, b, mu = a @ a.T, rng.normal(size=p), 1e-3
        L = [[0.0] * p for _ in range(p)]
        for j in range(p):
            s = spd[j, j] + mu
            for k in range(j):
                s -= L[j][k] * L[j][k]
            L[j][j] = math.sqrt(s)
            for i in range(j + 1, p):
                t = spd[i, j]
                for k in range(j):
                    t -= L[i][k] * L[j][k]
                L[i][j] = t / L[j][j]
        y = [0.0] * p
        for i in range(p):
            t = -b[i]
            for k in range(i):
                t -= L[i][k] * y[k]
            y[i] = t / L[i][i]
        for i in reversed(range(p)):
            t = y[i]
            for k in range(i + 1, p):
                t -= L[k][i] * y[k]
            y[i] = t / L[i][i]
        x, info, l_min, _ = mlp_kernel.chol_solve(spd, mu, b)
        assert info == 0 and l_min == min(L[j][j] for j in range(p))
        np.testing.assert_array_equal(x, y)


def test_portable_and_native_normal_equations_agree_to_rounding(monkeypatch):
    xt, y, h, theta = _problem()
    out = {}
    for mode in ("portable", "native"):
        monkeypatch.setenv("BIPEDSYM_BUILD", mode)
        ne = MLPNormalEquations(torch.from_numpy(xt.T.copy()), torch.from_numpy(y), h, backend="c")
        th = torch.from_numpy(theta)
        e = ne.residual(th).numpy().copy()
        jtj, jte, _ = ne(th)
        out[mode] = (e, jtj.numpy(), jte.numpy())
    for a, b in zip(out["portable"], out["native"], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())


def test_training_on_either_build_reaches_the_same_network(monkeypatch):
    rng = np.random.default_rng(2)
    X = rng.normal(size=(600, 3))
    t = np.tanh(X @ [0.7, -0.4, 0.2]) + 0.05 * X[:, 0] ** 2
    preds = {}
    for mode in ("portable", "native"):
        monkeypatch.setenv("BIPEDSYM_BUILD", mode)
        net = NARXNetwork(n_hidden=5, n_restarts=1, seed=1, max_epochs=30, val_fraction=0.0, backend="c").fit(X, t)
        assert net.restarts_[0]["n_epochs"] == 30
        preds[mode] = net.predict(X)
    np.testing.assert_allclose(preds["portable"], preds["native"], rtol=0, atol=1e-8 * np.ptp(t))


#: Environment that sends every library this process uses down the code path of an older CPU:
#: glibc's libm without its FMA/AVX2 variants, torch's baseline kernels, MKL at SSE4.2, OpenBLAS's
#: Nehalem kernels, NumPy without its AVX2/AVX-512 loops.
OLDER_CPU = {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-FMA4,-AVX512F", "ATEN_CPU_CAPABILITY": "default",
             "MKL_ENABLE_INSTRUCTIONS": "SSE4_2", "OPENBLAS_CORETYPE": "Nehalem",
             "NPY_DISABLE_CPU_FEATURES": "X86_V3,X86_V4,AVX512_ICL,AVX512_SPR"}

_TRAIN = """
import hashlib, json
import numpy as np
from bipedsym.learn.networks import NARXNetwork
rng = np.random.default_rng(4)
X = rng.normal(size=(800, 5))
# only exactly rounded operations here (no matmul, no tanh): the data must not depend on the CPU
t = 0.7 * X[:, 0] * X[:, 1] - 0.3 * X[:, 2] ** 2 + 0.5 * np.abs(X[:, 3]) + 0.01 * rng.normal(size=800)
net = NARXNetwork(n_hidden=7, n_restarts=2, seed=3, max_epochs=60).fit(X, t)
h = hashlib.sha256(net.predict(X).tobytes())
h.update(json.dumps(net.restarts_, sort_keys=True).encode())
print(h.hexdigest())
"""


@pytest.mark.skipif(not X86, reason="the emulated CPU paths are x86-64's")
def test_portable_training_gives_the_same_bits_down_an_older_cpus_library_paths(tmp_path):
    """The whole portable LM path (initialisation, kernels, solve, early stopping, predictions) run
    here and with every library on an older CPU's code path: the same networks to the bit."""
    import os
    import subprocess
    import sys

    def run(extra):
        env = {**os.environ, "BIPEDSYM_BUILD": "portable", "PYTHONWARNINGS": "ignore", **extra}
        r = subprocess.run([sys.executable, "-c", _TRAIN], capture_output=True, text=True, env=env, timeout=1200)
        assert r.returncode == 0, r.stderr
        return r.stdout.strip()

    assert run({}) == run(OLDER_CPU)

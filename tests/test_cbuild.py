"""The compiled-code cache cannot break a run: damaged libraries are rebuilt, an unusable cache folder
is replaced by a private temporary one, and without a compiler every path says what to do."""

from __future__ import annotations

import ctypes
import os
import stat
import warnings

import numpy as np
import pytest

from bipedsym import cbuild


def _sources(body="int f(void) { return 3; }\n"):
    def write(folder):
        (folder / "k.c").write_text(body)
        return [folder / "k.c"]
    return write


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv("BIPEDSYM_CACHE", str(folder))
    return folder


def test_cache_folder_is_created_private_to_the_user(cache):
    lib = cbuild.shared_library("ok", ["v1"], _sources(), ["-O2"])
    assert lib.parent == cache and stat.S_IMODE(cache.stat().st_mode) == 0o700
    digest, compiler = lib.with_suffix(".sha256").read_text().splitlines()
    assert digest == cbuild._digest(lib) and compiler == f"compiler: {cbuild.compiler_version()}"


@pytest.mark.parametrize("damage", ["truncated", "garbage", "foreign", "record lost"])
def test_a_damaged_library_is_detected_and_rebuilt(cache, damage):
    lib = cbuild.shared_library("ok", ["v1"], _sources(), ["-O2"])
    good = lib.read_bytes()
    if damage == "truncated":
        lib.write_bytes(good[: len(good) // 3])
    elif damage == "garbage":
        lib.write_bytes(os.urandom(len(good)))
    elif damage == "foreign":  # another library under this name (a copied cache, a stale build)
        other = cbuild.shared_library("other", ["v1"], _sources("int f(void) { return 4; }\n"), ["-O2"])
        lib.write_bytes(other.read_bytes())
    else:
        lib.with_suffix(".sha256").unlink()
    assert not cbuild._recorded(lib)
    # the record check alone (no loading) finds the damage and rebuilds the library
    assert cbuild.shared_library("ok", ["v1"], _sources(), ["-O2"]) == lib and lib.read_bytes() == good
    dll = cbuild.load_library("ok", ["v1"], _sources(), ["-O2"])
    dll.f.restype = ctypes.c_int
    assert dll.f() == 3 and cbuild._recorded(lib)


def test_a_library_that_matches_its_record_but_fails_to_load_is_rebuilt(cache):
    lib = cbuild.shared_library("ok", ["v1"], _sources(), ["-O2"])
    lib.write_bytes(b"not an ELF file")
    lib.with_suffix(".sha256").write_text(cbuild._digest(lib) + "\n")  # record forged to match
    dll = cbuild.load_library("ok", ["v1"], _sources(), ["-O2"])
    dll.f.restype = ctypes.c_int
    assert dll.f() == 3


@pytest.mark.parametrize("problem", ["read-only", "a file"])
def test_an_unusable_cache_falls_back_to_a_private_temporary_folder(cache, problem, monkeypatch):
    if problem == "read-only":
        cache.mkdir(mode=0o500)
        if os.access(cache, os.W_OK):  # root writes anywhere: the check it would fail, for anyone else
            monkeypatch.setattr(os, "access", lambda path, mode: False)
    else:
        cache.write_text("not a folder")
    cbuild._fallback_dir.cache_clear()
    with pytest.warns(RuntimeWarning, match="compiled-code cache .* using the private temporary folder"):
        lib = cbuild.shared_library("ok", ["v1"], _sources(), ["-O2"])
    assert lib.exists() and lib.parent != cache and stat.S_IMODE(lib.parent.stat().st_mode) == 0o700


def test_a_cache_owned_by_another_user_is_not_used(cache, monkeypatch):
    cache.mkdir(mode=0o700)
    monkeypatch.setattr(os, "getuid", lambda: cache.stat().st_uid + 1)
    cbuild._fallback_dir.cache_clear()
    with pytest.warns(RuntimeWarning, match="belongs to another user"):
        lib = cbuild.shared_library("ok", ["v1"], _sources(), ["-O2"])
    assert lib.parent != cache


def test_without_a_compiler_training_falls_back_to_torch_and_simulate_says_what_to_do(cache, monkeypatch):
    from bipedsym import Params, Terrain, simulate
    from bipedsym.learn import mlp_kernel
    from bipedsym.sim import compiled
    from bipedsym.sim.command import JointCommand

    monkeypatch.setenv("CC", str(cache.parent / "no-such-cc"))
    mlp_kernel._available.cache_clear()
    mlp_kernel._library.cache_clear()
    compiled._library.cache_clear()
    compiled.compiled_sample.cache_clear()  # an earlier test's sampler would hold its library
    try:
        with pytest.warns(RuntimeWarning, match="training uses the torch path"):
            assert not mlp_kernel.available()
        p = Params()
        q0 = np.array([0.0, 1.3, 0.0, 0.2, -0.2, 0.0, 0.0])
        hold = JointCommand(q0[3:], kp=300.0, kd=3.0)
        with pytest.raises(RuntimeError, match=r"cannot run the C compiler .* set CC .* backend='numpy'"):
            simulate(p, Terrain.flat(), lambda t, q, qd: hold, q0, np.zeros(7), 0.01)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the NumPy reference needs no compiler and warns of nothing
            traj = simulate(p, Terrain.flat(), lambda t, q, qd: hold, q0, np.zeros(7), 0.01, backend="numpy")
        assert traj.q.shape == (2, 7) and np.isfinite(traj.q).all()
    finally:
        mlp_kernel._available.cache_clear()
        mlp_kernel._library.cache_clear()
        compiled._library.cache_clear()
        compiled.compiled_sample.cache_clear()


@pytest.mark.parametrize("mode", [0o777, 0o1777, 0o720])
def test_a_cache_others_can_write_to_is_not_used(cache, mode):
    """Anyone who can write into the cache could plant a library (and its record) to be loaded."""
    cache.mkdir()
    cache.chmod(mode)
    cbuild._fallback_dir.cache_clear()
    with pytest.warns(RuntimeWarning, match="writable by group or others"):
        lib = cbuild.shared_library("ok", ["v1"], _sources(), ["-O2"])
    assert lib.parent != cache


def test_a_library_that_is_a_link_or_not_this_users_is_rebuilt(cache, monkeypatch, tmp_path):
    lib = cbuild.shared_library("ok", ["v1"], _sources(), ["-O2"])
    planted = tmp_path / "planted.so"
    planted.write_bytes(lib.read_bytes())
    lib.unlink()
    lib.symlink_to(planted)  # a link with a matching record
    assert not cbuild._recorded(lib)
    rebuilt = cbuild.shared_library("ok", ["v1"], _sources(), ["-O2"])
    assert rebuilt == lib and not lib.is_symlink() and cbuild._recorded(lib)
    uid = os.getuid()
    monkeypatch.setattr(os, "getuid", lambda: uid + 1)  # now the files look like another user's
    assert not cbuild._recorded(lib)


def test_an_empty_cache_variable_means_the_default(monkeypatch):
    monkeypatch.setenv("BIPEDSYM_CACHE", "")
    assert cbuild.cache_dir() == cbuild.Path.home() / ".cache" / "bipedsym"


def test_a_warm_cache_serves_a_machine_without_a_compiler(cache, monkeypatch):
    """The key hashes the compiler command, not its version: a library built where gcc runs loads
    where no gcc is found (a container image, a cluster node), and its record says which compiler
    built it. Another CC (clang, flags in CC) is another key."""
    monkeypatch.delenv("CC", raising=False)
    lib = cbuild.shared_library("warm", ["v1"], _sources(), ["-O2"])
    assert cbuild.recorded_compiler(lib) == cbuild.compiler_version() and "|" in cbuild.recorded_compiler(lib)
    monkeypatch.setenv("CC", "gcc -O0")
    assert cbuild.shared_library("warm", ["v1"], _sources(), ["-O2"]) != lib
    monkeypatch.delenv("CC")
    empty = cache.parent / "empty-path"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))  # no gcc on this "machine"
    dll = cbuild.load_library("warm", ["v1"], _sources(), ["-O2"], symbols=("f",))
    dll.f.restype = ctypes.c_int
    assert dll.f() == 3
    with pytest.raises(RuntimeError, match="cannot run the C compiler"):  # what is not cached still needs one
        cbuild.shared_library("cold", ["v1"], _sources(), ["-O2"])


def test_cc_is_split_as_a_shell_would(cache, monkeypatch):
    """CC='env gcc' (as CC='ccache gcc' would be) runs `env` with `gcc` as its first argument."""
    monkeypatch.setenv("CC", "env  gcc")
    assert cbuild.compiler_command() == ["env", "gcc"]
    dll = cbuild.load_library("split", ["v1"], _sources(), ["-O2"], symbols=("f",))
    dll.f.restype = ctypes.c_int
    assert dll.f() == 3
    monkeypatch.setenv("CC", "gcc 'unbalanced")
    with pytest.raises(RuntimeError, match="cannot be split"):
        cbuild.shared_library("split2", ["v1"], _sources(), ["-O2"])


def test_a_cached_library_without_the_callers_functions_is_rebuilt(cache):
    """A library that loads but lacks a function its caller binds (a stale build under this key) is
    rebuilt, not an AttributeError later."""
    lib = cbuild.shared_library("syms", ["v1"], _sources(), ["-O2"])
    other = cbuild.shared_library("nosyms", ["v1"], _sources("int g(void) { return 4; }\n"), ["-O2"])
    lib.write_bytes(other.read_bytes())  # loads, and matches a record made for it
    lib.with_suffix(".sha256").write_text(cbuild._digest(lib) + "\n")
    dll = cbuild.load_library("syms", ["v1"], _sources(), ["-O2"], symbols=("f",))
    dll.f.restype = ctypes.c_int
    assert dll.f() == 3

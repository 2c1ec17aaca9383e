"""Compile C sources with the system compiler into a cached shared library, and load it (ctypes).

Every compiled path of bipedsym uses it: the simulator's sample loop (`bipedsym.sim.compiled`,
around CasADi-generated code), the walking controller (`bipedsym.control.compiled_walking`), the
LM kernels (`bipedsym.learn.mlp_kernel`) and the rollout kernel (`bipedsym.learn.rollout_kernel`).
Their C lives in the package folder ``bipedsym/csrc`` (`SOURCE_DIR`; docs/native.md), compiled on
first use: each build copies the folder into a fresh temporary folder, adds the headers it
generates from the Python layouts (`write_c_sources`) and what CasADi generates, and hashes all of
it into the library's key (`source_key`), so an edited source rebuilds.

Builds (``$BIPEDSYM_BUILD``, see `build_mode`):

``portable`` (the default)
    Generic x86-64 code (``-march=x86-64 -mtune=generic``; the LM kernels add an AVX2 copy picked at
    load time), no FMA contraction, no fast-math, and in the LM kernels no CPU-dispatched library
    code at all (own exp, fixed-order sums, own J^T J and Cholesky instead of BLAS/LAPACK, no libm):
    LM's path and Table 1 are the same bits on every x86-64 CPU for a given data set (tested down
    an older CPU's library paths). The simulator's generated code, and the Python controller, still
    call libm's sin, cos and exp, whose last bits glibc picks by CPU (FMA or not) and version: the
    data set is the same on CPUs with FMA (Haswell, Zen and later) under one glibc, and a CPU
    without FMA or another glibc may move a chaotic walk. One library serves every CPU of a cluster.
``native``
    ``-march=native`` (the key then includes the CPU), libmvec's vector exp and OpenBLAS in LM:
    results may move in the last bits, and chaotic LM paths in their third digit, between CPUs.

Libraries live under ``$BIPEDSYM_CACHE`` (default ``~/.cache/bipedsym``, created private to the
user), named by a key the caller derives from everything that shapes the code, with the flags, the
compiler command (``$CC``) and the build added here, but not the compiler's version: a warm cache
serves a machine without a compiler. Each library
has a ``.sha256`` record beside it (its digest, then the compiler that built it); a library that
does not match its record (truncated, overwritten, foreign), that is a link or another user's
file, that does not load or lacks a function its caller binds is rebuilt. A cache folder that cannot be used
(read-only, not a folder, owned by someone else, writable by group or others) is replaced by a
private temporary folder, with a warning.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shlex
import stat
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from functools import cache
from pathlib import Path

BUILDS = ("portable", "native")

#: The package's C sources (``.c``, ``.h``): every line of C bipedsym compiles but what CasADi and the
#: layout headers generate.
SOURCE_DIR = Path(__file__).resolve().parent / "csrc"
#: Warnings every build turns on; the package's own sources compile clean with them
#: (tests/test_csrc.py builds each with -Werror).
WARNINGS = ("-Wall", "-Wextra")


@cache
def _source_files() -> tuple[tuple[str, bytes], ...]:
    files = sorted(p for p in SOURCE_DIR.iterdir() if p.suffix in (".c", ".h"))
    return tuple((p.name, p.read_bytes()) for p in files)


def source_key(generated: Mapping[str, str] = {}) -> list[bytes | str]:  # noqa: B006  (read only)
    """The key parts of the package's C sources and of the headers a build generates (name -> text):
    every file's name and bytes."""
    parts: list[bytes | str] = []
    for name, data in _source_files():
        parts += [name, data]
    for name, text in sorted(generated.items()):
        parts += [name, text]
    return parts


def write_c_sources(folder: Path, generated: Mapping[str, str] = {}) -> None:  # noqa: B006  (read only)
    """Copy the package's C sources (`SOURCE_DIR`) into `folder` and write the generated headers
    there (name -> text); a generated header may not shadow a source."""
    for name, data in _source_files():
        (folder / name).write_bytes(data)
    for name, text in generated.items():
        if (SOURCE_DIR / name).exists():
            raise ValueError(f"the generated header {name!r} would replace the source {SOURCE_DIR / name}")
        (folder / name).write_text(text)


def build_mode() -> str:
    """The build of compiled code: ``$BIPEDSYM_BUILD``, ``"portable"`` (default) or ``"native"``.

    Raises
    ------
    ValueError
        Any other value (named, with the allowed ones).
    """
    mode = os.environ.get("BIPEDSYM_BUILD", "portable").strip() or "portable"
    if mode not in BUILDS:
        raise ValueError(f"BIPEDSYM_BUILD == {mode!r}, must be one of {BUILDS}")
    return mode


def arch_flags() -> tuple[str, ...]:
    """Target flags of the current build: ``-march=native``, or generic code for the machine type."""
    if build_mode() == "native":
        return ("-march=native",)
    if platform.machine() in ("x86_64", "AMD64"):
        return ("-march=x86-64", "-mtune=generic")
    return ()


def cache_dir() -> Path:
    """Folder of the compiled libraries: ``$BIPEDSYM_CACHE`` (unset or empty: ``~/.cache/bipedsym``),
    not created here."""
    return Path(os.environ.get("BIPEDSYM_CACHE") or Path.home() / ".cache" / "bipedsym")


@cache
def _fallback_dir(reason: str) -> Path:
    folder = Path(tempfile.mkdtemp(prefix="bipedsym-cache-"))  # 0700, this process's user only
    warnings.warn(f"the compiled-code cache {reason}; using the private temporary folder {folder} instead "
                  f"(set BIPEDSYM_CACHE to a writable folder to keep compiled code between runs)",
                  RuntimeWarning, stacklevel=3)
    return folder


def usable_cache_dir() -> Path:
    """`cache_dir`, resolved and created private to the user (0700) if missing; when it cannot be
    used a private temporary folder, with a warning. Unusable: not a folder, not writable, owned by
    another user, or writable by group or others (anyone who can write there could plant a library
    that this process would load)."""
    folder = cache_dir()
    try:
        if not folder.exists():
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        folder = folder.resolve(strict=True)
        st = folder.lstat()
    except OSError as exc:
        return _fallback_dir(f"{folder} cannot be created ({exc.strerror or exc})")
    if not stat.S_ISDIR(st.st_mode):
        return _fallback_dir(f"{folder} is not a folder")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return _fallback_dir(f"{folder} belongs to another user (uid {st.st_uid})")
    if st.st_mode & 0o022:
        return _fallback_dir(f"{folder} is writable by group or others (mode {stat.S_IMODE(st.st_mode):o}; "
                             f"chmod go-w it)")
    if not os.access(folder, os.W_OK | os.X_OK):
        return _fallback_dir(f"{folder} is not writable")
    return folder


def compiler() -> str:
    """The C compiler command: ``$CC`` or ``gcc`` (split as a shell would: ``CC='ccache gcc'``)."""
    return os.environ.get("CC", "").strip() or "gcc"


def compiler_command() -> list[str]:
    """`compiler` as the words of a command (`shlex.split`)."""
    try:
        words = shlex.split(compiler())
    except ValueError as exc:  # an unbalanced quote
        raise RuntimeError(f"CC == {compiler()!r} cannot be split into a command ({exc})") from None
    return words or ["gcc"]


@cache
def _compiler_version(cc: str) -> str:
    try:
        r = subprocess.run([*shlex.split(cc), "--version"], capture_output=True, text=True, timeout=30)
        first = r.stdout.splitlines()[0] if r.stdout else ""
    except (OSError, subprocess.SubprocessError, ValueError):
        first = ""
    return f"{cc}|{first}"


def compiler_version() -> str:
    """The compiler command and the first line of its ``--version`` ("" if it does not run)."""
    return _compiler_version(compiler())


def cpu_tag() -> str:
    """What -march=native compiles for: the machine and its CPU model and flags (a shared cache
    folder must not hand one CPU's library to another)."""
    info = ""
    try:
        text = Path("/proc/cpuinfo").read_text()
        info = "|".join(line for line in text.splitlines() if line.startswith(("model name", "flags")))[:4000]
    except OSError:
        pass
    return f"{platform.machine()}|{platform.processor()}|{hashlib.sha256(info.encode()).hexdigest()[:12]}"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _own_file(path: Path) -> bool:
    """A regular file (not a link) of this process's user."""
    st = path.lstat()
    return stat.S_ISREG(st.st_mode) and (not hasattr(os, "getuid") or st.st_uid == os.getuid())


def _recorded(lib: Path) -> bool:
    """Whether `lib` and its ``.sha256`` record are this user's regular files and match (the record's
    first line is the digest; the compiler that built it follows)."""
    record = lib.with_suffix(".sha256")
    try:
        lines = record.read_text().splitlines() if _own_file(lib) and _own_file(record) else []
        return bool(lines) and lines[0].strip() == _digest(lib)
    except OSError:
        return False


def recorded_compiler(lib: Path) -> str:
    """The compiler and its version that built a cached library, as its record says ("" if unknown)."""
    try:
        lines = lib.with_suffix(".sha256").read_text().splitlines()
    except OSError:
        return ""
    return next((line.split(":", 1)[1].strip() for line in lines[1:] if line.startswith("compiler:")), "")


def shared_library(stem: str, key_parts: Sequence[bytes | str], write_sources: Callable[[Path], list[Path]],
                   flags: Sequence[str], libs: Sequence[str] = ("-lm",), *, hint: str = "",
                   rebuild: bool = False) -> Path:
    """Path of the cached library ``<stem>_<key>.so``, compiling it first if it is missing or does
    not match its record.

    Parameters
    ----------
    stem : str
        File name prefix.
    key_parts : sequence of bytes or str
        Everything the code depends on (sources, versions, sizes); hashed with this module's source,
        the flags, the compiler command (``$CC``'s words), the build, and in the native build
        `cpu_tag`. Not the compiler's version: a cache filled where a compiler runs serves a
        machine without one (a container image, a cluster node); the compiler and its version are
        recorded beside each library (`recorded_compiler`).
    write_sources : callable(folder) -> list of Path
        Writes the C sources into a fresh temporary folder and returns their paths.
    flags, libs : sequence of str
        Compiler flags (``-shared -fPIC`` are added) and libraries to link.
    hint : str
        Appended to the message when no compiler runs (what the caller can do instead).
    rebuild : bool
        Compile even if a recorded library exists (it failed to load).

    Raises
    ------
    RuntimeError
        The compiler does not run or failed (its command and the end of its error output are in
        the message).
    """
    mode = build_mode()
    h = hashlib.sha256()
    tag = cpu_tag() if mode == "native" else platform.machine()
    # The compiler command (CC's words: a wrapper, the compiler, flags in CC) but not its version, so a
    # warm cache serves a machine without a compiler, and CC='gcc -O0' or clang build their own.
    for part in (*key_parts, Path(__file__).read_bytes(), " ".join(compiler_command()), mode, *flags, *libs, tag):
        h.update(part if isinstance(part, bytes) else part.encode())
        h.update(b"\0")
    folder = usable_cache_dir()
    lib = folder / f"{stem}_{h.hexdigest()[:20]}.so"
    if not rebuild and _recorded(lib):
        return lib
    with tempfile.TemporaryDirectory(dir=folder, prefix=f".build-{stem}-") as tmp:
        sources = write_sources(Path(tmp))
        out = Path(tmp) / f"{stem}.so"
        cmd = [*compiler_command(), *flags, "-fPIC", "-shared", *map(str, sources), "-o", str(out), *libs]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as exc:
            raise RuntimeError(f"cannot run the C compiler {compiler()!r} ({exc.strerror or exc}): install gcc "
                               f"or set CC to a C compiler{hint}") from exc
        if r.returncode != 0:
            raise RuntimeError(f"compiling {stem} failed ({' '.join(cmd)}):\n{r.stderr[-2000:]}")
        record = Path(tmp) / "record"
        record.write_text(f"{_digest(out)}\ncompiler: {compiler_version()}\n")
        # Library first, then its record: a reader that sees the new record sees the new library;
        # an interrupted build leaves at worst a library without a matching record (rebuilt).
        os.replace(out, lib)
        os.replace(record, lib.with_suffix(".sha256"))
    return lib


def _load_fresh(lib: Path) -> ctypes.CDLL:
    """`lib` loaded as the file now under that name: the dynamic loader hands back a library it
    already loaded from a path, so a rebuilt one is loaded through a hard link of its own name
    (removed at once; the mapping stays)."""
    link = lib.with_name(f".{lib.stem}.{os.getpid()}.{time.monotonic_ns()}{lib.suffix}")
    try:
        os.link(lib, link)
    except OSError:  # no hard links here: the name itself
        return ctypes.CDLL(str(lib))
    try:
        return ctypes.CDLL(str(link))
    finally:
        link.unlink(missing_ok=True)


def load_library(stem: str, key_parts: Sequence[bytes | str], write_sources: Callable[[Path], list[Path]],
                 flags: Sequence[str], libs: Sequence[str] = ("-lm",), *, hint: str = "",
                 symbols: Sequence[str] = ()) -> ctypes.CDLL:
    """`shared_library`, loaded; a cached library that fails to load, or lacks one of `symbols` (the
    functions its caller binds), is rebuilt once."""
    args = (stem, key_parts, write_sources, flags, libs)

    def missing(dll: ctypes.CDLL) -> list[str]:
        return [name for name in symbols if not hasattr(dll, name)]

    try:
        dll = ctypes.CDLL(str(shared_library(*args, hint=hint)))
        if not missing(dll):
            return dll
    except OSError:
        pass
    lib = shared_library(*args, hint=hint, rebuild=True)
    try:
        dll = _load_fresh(lib)
    except OSError as exc:  # e.g. a cache on a noexec file system
        raise RuntimeError(f"cannot load the compiled library {lib} ({exc}); set BIPEDSYM_CACHE to a folder "
                           f"on a file system that allows running code{hint}") from exc
    if missing(dll):
        raise RuntimeError(f"the compiled library {lib} lacks {', '.join(missing(dll))} even when rebuilt{hint}")
    return dll


def loads_or_warns(load: Callable[[], object], fallback: str, *, stacklevel: int = 2) -> bool:
    """Whether `load()` builds and loads its library here; if it cannot (no working C compiler, a
    failed build), a RuntimeWarning says that `fallback` is used instead, and why. Callers cache the
    answer per build, so the warning comes once."""
    try:
        load()
    except (RuntimeError, OSError) as exc:
        warnings.warn(f"{fallback}: {exc}", RuntimeWarning, stacklevel=stacklevel + 1)
        return False
    return True

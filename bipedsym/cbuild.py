"""Compile C sources with the system compiler into a cached shared library (for ctypes).

Both compiled paths of bipedsym use it: the simulator's sample function (`bipedsym.compiled`,
CasADi-generated code) and the network kernels of LM training (`bipedsym.mlp_kernel`). Libraries
live under ``$BIPEDSYM_CACHE`` (default ``~/.cache/bipedsym``), named by a key the caller derives
from everything that shapes the code; the key always includes the CPU (-march=native) and the
compiler and its version.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path


def cache_dir() -> Path:
    """Folder of the compiled libraries: ``$BIPEDSYM_CACHE`` or ``~/.cache/bipedsym``."""
    return Path(os.environ.get("BIPEDSYM_CACHE", Path.home() / ".cache" / "bipedsym"))


def compiler() -> str:
    """The C compiler command: ``$CC`` or ``gcc``."""
    return os.environ.get("CC", "gcc")


@cache
def compiler_version() -> str:
    """The compiler command and the first line of its ``--version`` ("" if it does not run)."""
    try:
        r = subprocess.run([compiler(), "--version"], capture_output=True, text=True, timeout=30)
        first = r.stdout.splitlines()[0] if r.stdout else ""
    except (OSError, subprocess.SubprocessError):
        first = ""
    return f"{compiler()}|{first}"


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


def shared_library(stem: str, key_parts: Sequence[bytes | str], write_sources: Callable[[Path], list[Path]],
                   flags: Sequence[str], libs: Sequence[str] = ("-lm",)) -> Path:
    """Path of the cached library ``<stem>_<key>.so``, compiling it first if it is missing.

    Parameters
    ----------
    stem : str
        File name prefix.
    key_parts : sequence of bytes or str
        Everything the code depends on (sources, versions, sizes); hashed with this module's source,
        the flags, the compiler and its version, and `cpu_tag` into the file name.
    write_sources : callable(folder) -> list of Path
        Writes the C sources into a fresh temporary folder and returns their paths.
    flags, libs : sequence of str
        Compiler flags (``-shared -fPIC`` are added) and libraries to link.

    Raises
    ------
    RuntimeError
        The compiler failed (its command and the end of its error output are in the message).
    """
    h = hashlib.sha256()
    for part in (*key_parts, Path(__file__).read_bytes(), compiler_version(), *flags, *libs, cpu_tag()):
        h.update(part if isinstance(part, bytes) else part.encode())
        h.update(b"\0")
    lib = cache_dir() / f"{stem}_{h.hexdigest()[:20]}.so"
    if lib.exists():
        return lib
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        sources = write_sources(Path(tmp))
        out = Path(tmp) / f"{stem}.so"
        cmd = [compiler(), *flags, "-fPIC", "-shared", *map(str, sources), "-o", str(out), *libs]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as exc:
            raise RuntimeError(f"cannot run the C compiler {compiler()!r} (set $CC): {exc}") from exc
        if r.returncode != 0:
            raise RuntimeError(f"compiling {stem} failed ({' '.join(cmd)}):\n{r.stderr[-2000:]}")
        os.replace(out, lib)  # atomic: a concurrent or interrupted build never leaves a half file
    return lib

"""Every file bipedsym writes goes through here, so that no reader ever meets half of one.

Three levels, each built on the one before:

* **One file** (`replacing`, `write_bytes`, `write_text`, `write_json`, `savez`): the content goes to
  a temporary file beside the target, ``.{stem}.{pid}.{random}.tmp{suffix}`` (created exclusively,
  so two threads or processes never share one), which is given the permissions the umask allows
  (``0o666 & ~umask``, as `open` would; `tempfile` alone makes 0600), flushed to disk, and renamed
  over the target. On any exception, KeyboardInterrupt included, the temporary file is removed and
  the old target is left as it was.
* **A pair** (`write_pair`, `read_pair`): ``NAME.npz`` (arrays) with its ``NAME.json`` sidecar
  (metadata), the one artefact format of a model folder (`write_folder`) with one file: the json is
  its manifest, which lists the npz with the SHA-256 of its bytes (``files``: {"NAME.npz": hash}).
  Both are written to temporaries before either is renamed, the npz first, the json last, so
  `read_pair` refuses an npz without its json, a json without its npz, and a pair from two
  different runs, naming the file. The npz's own format is unchanged; a json that lists no hash of
  the npz is refused. A pair renamed as a whole still reads (the hash decides, not the listed name),
  and so does one written before this format (``npz_sha256``, `LEGACY_PAIR_HASH`). The two renames
  happen under an exclusive lock (`PAIR_LOCK`, one lock file per folder), so two writers of one
  path end with one writer's pair, never one's npz beside the other's json.
* **A result set** (`result_set`): the files of one run of a pipeline stage (`make train`: metrics,
  table, predictions, models/, figures; `bipedsym dataset --figures`: the data set pair and its
  figures) are built in a hidden staging folder inside the output folder, ``.{tag}.{pid}.{random}.tmp``,
  and only moved in when the whole set is written. The move replaces the run's own files one by
  one (each rename atomic; a folder such as models/ is moved aside, then the new one in) and leaves
  every other file of the output folder alone: results/ also holds the gait, the benchmark and the
  data set's figures. An own file the new run did not write (figures skipped) is removed, as it
  belongs to the run before. Before the first rename a **journal** (`JOURNAL`, naming the staging
  folder, the command line that writes the set, and every move, with what each destination holds
  before and after it, by content: `_identity`) is written into the output folder, and it is removed
  after the last: a move-in that a kill cut short (SIGKILL, a power loss) leaves the journal behind,
  and the next reader (`reading`, `read_pair`) or writer of several files (`result_set`,
  `write_files` and so `write_pair` and `write_folder`, `remove_pair`) of the folder finishes it from
  the staging folder before it reads or renames anything, and looks for a journal again once it
  holds its lock (`recover`, `_settled`: rolled forward, so the folder holds the new set whole). The
  one-file writers (`write_bytes`, `write_json`, `savez`, `replacing`) do not look for journals:
  they write files no set names, or files inside a staging folder. The roll-forward follows nothing
  out of the folder but the destinations its writer names again (`elsewhere`: it makes the moves
  inside the folder and leaves the others, and the journal, to that writer, whose command the
  message names), and removes nothing but the staging folder. A destination that holds neither what
  the journal recorded nor the new file was replaced since by a writer that does not recover (a
  `git checkout`, a copy by hand): that writer's files stand, and the journal is retired (moved into
  its staging folder, with a warning naming it), so a journal never puts a killed run's file over a
  newer one. A journal that cannot be finished (damaged, its staged files gone, a folder that cannot
  be written) stops only the readers and writers of the files it names. Runs that finish at the same
  time take turns (an exclusive `flock` on the output folder), and a reader that holds the shared
  lock (`reading`) never sees a set half moved in; a failure while moving in (an exception, not a
  kill) puts the previous files back, or, where that fails too, keeps them in a `PREVIOUS` folder
  (`SwapFailed`). Locks of one folder are taken in one order, its own lock, then its `PAIR_LOCK`,
  then any other lock file alone (`locked`), and a forked child holds none of its parent's. Why not
  one rename of a whole folder: it would have to replace results/ itself and with it the files of
  the other stages. A staging folder of a run killed before its journal was written is left
  behind, hidden, and swept (`sweep_stale`).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import math
import os
import re
import shlex
import shutil
import stat
import sys
import tempfile
import threading
import time
import warnings
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path, PurePosixPath
from typing import NamedTuple

import numpy as np

_UMASK_LOCK = threading.Lock()


def umask() -> int:
    """The process's file-creation mask. Read from /proc where the kernel shows it (Linux >= 4.7),
    else by setting a restrictive mask and restoring the old one at once, under a lock, so that no
    other thread of ours creates a file in between with a wider mask than the user's."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        old = os.umask(0o077)
        os.umask(old)
    return old


def file_mode() -> int:
    """Permissions of a new file under the current umask, as `open(path, "w")` would give it."""
    return 0o666 & ~umask()


class NotAFileOutput(ValueError):
    """An output path names something that is not a regular file (a device, a pipe, a folder, a link)."""


def check_output(path: str | Path) -> None:
    """Refuse an existing output that is not a regular file, before anything is written.

    Files are written by renaming a new file over the name (`replacing`), which would replace a
    device node (``/dev/null``), a named pipe or a socket with a regular file, and a symbolic link
    with a file of its own (not the file the link points to); so each of those is refused, naming
    what it is: give the real path instead. A missing path or a regular file is fine.
    """
    path = Path(path)
    try:
        st = path.lstat()
    except OSError:  # missing, or under a file or a folder we may not search: the write itself says so
        return
    if stat.S_ISREG(st.st_mode):
        return
    if stat.S_ISLNK(st.st_mode):
        target = os.path.realpath(path)
        raise NotAFileOutput(f"{path} is a symbolic link (to {target}): bipedsym replaces outputs by renaming a new "
                             f"file over the name, which would replace the link, not its target; give the real path")
    kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode) or
            stat.S_ISBLK(st.st_mode) else "a named pipe" if stat.S_ISFIFO(st.st_mode) else
            "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
    raise NotAFileOutput(f"{path} is {kind}, not a regular file: bipedsym writes an output by replacing the file "
                         f"there, and will not replace {kind}")


def _temp_beside(path: Path) -> Path:
    """A new, empty, exclusively created temporary file beside `path` (same file system, so the
    final rename is atomic), named after the target, this process and a random part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.{os.getpid()}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    return Path(name)


def _finish(tmp: Path) -> None:
    """Give a written temporary file the umask's permissions and flush it to disk."""
    os.chmod(tmp, file_mode())
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _sync_dir(path: Path) -> None:
    """Flush a folder's entries (the renames into it) to disk, where the platform allows."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path` for a writer that needs a file name (matplotlib,
    Pillow, np.savez); when the block ends normally it becomes `path`, on an exception it is removed.
    The temporary name keeps the target's suffix, for writers that choose the format by it."""
    path = Path(path)
    check_output(path)
    tmp = _temp_beside(path)
    try:
        yield tmp
        _finish(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _sync_dir(path.parent)


def write_bytes(path: str | Path, data: bytes) -> Path:
    with replacing(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    return write_bytes(path, text.encode())


def json_safe(obj):
    """A JSON-safe copy of nested dicts, lists and tuples: non-finite floats become None (JSON has
    no NaN), NumPy scalars plain numbers."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def json_bytes(obj, **kwargs) -> bytes:
    """The JSON every bipedsym file uses: indent 1, a final newline."""
    return (json.dumps(obj, indent=1, **kwargs) + "\n").encode()


def _not_a_number(constant: str):
    raise ValueError(f"{constant} is not a number JSON allows (bipedsym writes no NaN or Infinity: an edited "
                     f"or foreign file)")


def _infinity_only(constant: str) -> float:
    if constant == "NaN":
        raise ValueError("NaN is not a number JSON allows (bipedsym writes no NaN: an edited or foreign file)")
    return float(constant)


def loads(raw: bytes | str, *, infinity: bool = False):
    """`json.loads` that refuses NaN, Infinity and -Infinity, which Python's json reads by default
    although JSON has no such numbers (a ValueError naming the constant): for files bipedsym wrote,
    whose non-finite floats are None (`json_safe`). With `infinity`, ±Infinity are read (a data set's
    json records a fall check switched off as ``Infinity``, as its settings have it); NaN never."""
    return json.loads(raw, parse_constant=_infinity_only if infinity else _not_a_number)


def write_json(path: str | Path, obj, **kwargs) -> Path:
    return write_bytes(path, json_bytes(obj, **kwargs))


def npz_bytes(**arrays) -> bytes:
    """np.savez into memory; zip entries carry numpy's fixed 1980 timestamp, so same arrays, same bytes."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def savez(path: str | Path, **arrays) -> Path:
    """np.savez, atomically."""
    return write_bytes(path, npz_bytes(**arrays))


def write_files(contents: Mapping[str | Path, bytes], *, lock: str | Path | None = None) -> list[Path]:
    """Write several files that belong together: every one to its temporary file first, then all
    renamed, in the order given (put the file that vouches for the others last). Nothing is renamed
    unless every file was written. `lock`, a lock file's path: the renames (not the writing) happen
    under an exclusive lock on it (`locked`), so writers of the same files take turns there. A result
    set's move-in into a target's folder that a kill cut short is finished first (`recover`), and
    looked for again under `lock` (a set moved in under that lock, killed in between: `_settled`), so
    that its journal never later puts the killed run's file over one of these; a journal that cannot
    be finished stops the write only when it names one of the targets."""
    for path in contents:
        check_output(path)  # every target, before any is written
    temps: list[tuple[Path, Path]] = []
    try:
        for path, data in contents.items():
            path = Path(path)
            tmp = _temp_beside(path)
            temps.append((tmp, path))
            tmp.write_bytes(data)
            _finish(tmp)
        lock_path = None if lock is None else Path(lock)
        targets: dict[Path, list[Path]] = {}
        for _, path in temps:
            targets.setdefault(path.parent, []).append(path)
        with contextlib.ExitStack() as stack:
            # the folder of `lock` last: `_settled` recovers (the folder's lock) before it takes `lock`
            for parent in sorted(targets, key=lambda f: lock_path is not None and f == lock_path.parent):
                take: Callable[[], contextlib.AbstractContextManager] = contextlib.nullcontext
                if lock_path is not None and parent == lock_path.parent:
                    take = lambda: locked(lock_path.parent, lock_file=lock_path.name)  # noqa: E731
                stack.enter_context(_settled(parent, take, targets[parent]))
            if lock_path is not None and lock_path.parent not in targets:
                stack.enter_context(locked(lock_path.parent, lock_file=lock_path.name))
            for tmp, path in temps:
                os.replace(tmp, path)
    except BaseException:
        for tmp, _ in temps:
            tmp.unlink(missing_ok=True)
        raise
    for parent in {path.parent for _, path in temps}:
        _sync_dir(parent)
    return [path for _, path in temps]


def same_file_system(a: str | Path, b: str | Path) -> bool:
    """Whether paths `a` and `b` (or, where one does not exist yet, its nearest existing folder)
    lie on one file system, so that a rename can move a file from one to the other."""
    def device(path: Path) -> int:
        path = Path(os.path.abspath(path))
        while not os.path.exists(path) and path.parent != path:
            path = path.parent
        return os.stat(path).st_dev

    return device(Path(a)) == device(Path(b))


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# -- the artefact format: files listed with their SHA-256 in a JSON manifest ------------------------
# (a model folder: `write_folder`; a pair NAME.npz + NAME.json: `write_pair`, a folder of one file)

#: The key of a manifest that lists its files, name -> SHA-256 (a model folder's, a pair's json).
FOLDER_FILES = "files"
#: What a pair's json recorded before the one format, the npz's SHA-256: still read (`read_pair`), not written.
LEGACY_PAIR_HASH = "npz_sha256"


def manifest_bytes(meta: Mapping, files: Mapping[str, bytes], **json_kwargs) -> bytes:
    """The JSON manifest of `files` (name -> bytes): `meta` plus ``files``, each file's SHA-256.
    `meta` is written as it is (`json_safe` it first where non-finite floats must become None)."""
    return json_bytes({**meta, FOLDER_FILES: {name: sha256(data) for name, data in files.items()}}, **json_kwargs)


def _parsed_manifest(path: Path, raw: bytes, what: str, remedy: str, *, infinity: bool = False) -> dict:
    """The manifest `path` (`raw` its bytes) as a JSON object listing files with their SHA-256, each
    a relative path inside its folder; a ValueError naming the file otherwise (`loads`' `infinity`)."""
    try:
        meta = loads(raw, infinity=infinity)
    except ValueError as exc:  # UnicodeDecodeError included
        raise ValueError(f"{path} is not valid JSON ({exc}); {remedy}") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path} holds {type(meta).__name__}, expected a JSON object; {remedy}")
    files = meta.get(FOLDER_FILES)
    if not (isinstance(files, dict) and all(isinstance(v, str) for v in files.values())):
        raise ValueError(f"{path} lists no files with their SHA-256 (key {FOLDER_FILES!r}): not a complete {what} "
                         f"manifest; {remedy}")
    for name in files:
        listed_path(path.parent, name, path)
    return meta


def _checked_listed(name: str, manifest: Path, meta: Mapping, raw: bytes, remedy: str) -> bytes:
    """`raw`, the bytes of the file `name` beside `manifest`, if they are what the manifest (parsed:
    `meta`) records for it."""
    path, recorded = manifest.parent / name, meta[FOLDER_FILES].get(name)
    if recorded is None:
        raise ValueError(f"{path} is not listed in {manifest}: the two come from different runs; {remedy}")
    if sha256(raw) != recorded:
        raise ValueError(f"{path} does not match {manifest} (its SHA-256 differs from the recorded one): written by "
                         f"another run or changed; {remedy}")
    return raw


def write_folder(folder: str | Path, files: Mapping[str, bytes], manifest_name: str, manifest: Mapping) -> Path:
    """A model folder: `files` (name -> bytes) and the JSON manifest `manifest_name`, which holds
    `manifest` plus ``files``, each file's SHA-256; all written together (`write_files`), the
    manifest last, so a manifest always vouches for the files beside it. Returns the manifest's path.
    A result set holding the folder (`result_set` into its parent) whose move-in a kill cut short is
    finished first (`recover`; one that cannot be finished stops this only when it names the folder)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _recover_for(folder.parent, [folder])
    contents: dict[str | Path, bytes] = {folder / name: data for name, data in files.items()}
    contents[folder / manifest_name] = manifest_bytes(json_safe(manifest), files)
    write_files(contents)
    return folder / manifest_name


def listed_path(folder: str | Path, name, manifest: str | Path) -> Path:
    """folder / name for a file that `manifest` lists; ValueError, naming both, when the name is not
    a relative path inside the folder (absolute, with "..", empty, not a string): a manifest is
    never followed out of its folder."""
    parts = PurePosixPath(name).parts if isinstance(name, str) else ()
    if not parts or name.startswith("/") or "\\" in name or ".." in parts or any(":" in part for part in parts):
        raise ValueError(f"{manifest} lists {name!r}, which is not a file inside {folder}: the manifest was "
                         f"edited or damaged; refused")
    return Path(folder).joinpath(*parts)


def read_manifest(folder: str | Path, manifest_name: str, *, what: str, remedy: str = "run `make train` again"
                  ) -> tuple[bytes, dict]:
    """The raw bytes and the parsed JSON object of a model folder's manifest (`write_folder`).
    FileNotFoundError when it is missing; ValueError, naming the file, when it is not a JSON object
    or lists no files."""
    path = Path(folder) / manifest_name
    if not path.exists():
        raise FileNotFoundError(f"no {what} at {str(Path(folder))!r} (missing {manifest_name}); {remedy}")
    raw = path.read_bytes()
    return raw, _parsed_manifest(path, raw, what, remedy)


def read_listed(folder: str | Path, manifest_name: str, meta: Mapping, name: str, *, what: str,
                remedy: str = "run `make train` again") -> bytes:
    """The bytes of file `name` of a model folder, checked against its manifest `meta`
    (`read_manifest`): listed there, present, and of the recorded SHA-256."""
    folder = Path(folder)
    path, manifest = folder / name, folder / manifest_name
    if name not in meta[FOLDER_FILES]:
        raise ValueError(f"{path} is not listed in {manifest}: the folder mixes two runs; {remedy}")
    if not path.exists():
        raise ValueError(f"{path} is missing: the {what} folder is incomplete; {remedy}")
    return _checked_listed(name, manifest, meta, path.read_bytes(), remedy)


#: The lock file, one per folder, under which a folder's pairs are renamed in (exclusive: `write_pair`,
#: `remove_pair`, a `result_set` with ``pair_lock``, `recover`) and read (shared: `read_pair`, where the
#: file exists): a lock file, not the folder, because an exclusive flock over NFS (a cluster's sweep
#: folder) needs a file open for writing. Taken after the folder's own lock, never before (`locked`).
PAIR_LOCK = ".pairs.lock"


def write_pair(path: str | Path, arrays: Mapping[str, np.ndarray], meta: Mapping, **json_kwargs) -> Path:
    """PATH (.npz) and PATH.json written as a pair (see the module docstring); `meta` is not
    changed, the json holds it plus ``files``, {PATH's name: its SHA-256} (`manifest_bytes`). Both
    renames happen under `PAIR_LOCK`."""
    path = Path(path)
    data = npz_bytes(**arrays)
    sidecar = manifest_bytes(meta, {path.name: data}, **json_kwargs)
    write_files({path: data, path.with_suffix(".json"): sidecar}, lock=path.parent / PAIR_LOCK)
    return path


def remove_pair(path: str | Path) -> None:
    """Remove the pair PATH (.npz) and PATH.json, the json first (an npz alone is never read as a
    pair), under `PAIR_LOCK`, once a result set's move-in a kill cut short there is finished (`recover`,
    and looked for again under the lock: `_settled`)."""
    path = Path(path)
    with _settled(path.parent, lambda: locked(path.parent, lock_file=PAIR_LOCK), [path, path.with_suffix(".json")]):
        path.with_suffix(".json").unlink(missing_ok=True)
        path.unlink(missing_ok=True)


def _read_pair_bytes(path: Path, what: str, remedy: str) -> tuple[bytes, dict]:
    # A set holding this pair (`result_set`) whose move-in a kill cut short is finished first, and
    # looked for again under the lock (`_settled`; a journal that cannot be finished stops this read
    # only when it names the pair). A writer's two renames (under PAIR_LOCK) wait for this read; a
    # folder no writer has locked yet (no lock file: a copied or committed data set) is read without
    # one, creating nothing.
    with _settled(path.parent, lambda: locked(path.parent, shared=True, lock_file=PAIR_LOCK, create=False),
                  [path, path.with_suffix(".json")]):
        return _read_pair_locked(path, what, remedy)


def _read_pair_locked(path: Path, what: str, remedy: str) -> tuple[bytes, dict]:
    sidecar = path.with_suffix(".json")
    has_npz, has_json = path.exists(), sidecar.exists()
    if not has_npz and not has_json:
        raise FileNotFoundError(f"no {what} at {str(path)!r}; {remedy}")
    if not has_json:
        raise ValueError(f"{sidecar} is missing: {path} has no metadata beside it (an interrupted write or "
                         f"a partial copy); {remedy}")
    if not has_npz:
        raise ValueError(f"{path} is missing: {sidecar} is there without its arrays; {remedy}")
    raw = sidecar.read_bytes()
    try:
        meta = loads(raw, infinity=True)
    except ValueError as exc:  # UnicodeDecodeError included
        raise ValueError(f"{sidecar} is not valid JSON ({exc}); {remedy}") from None
    data = path.read_bytes()
    if isinstance(meta, dict) and FOLDER_FILES not in meta and isinstance(meta.get(LEGACY_PAIR_HASH), str):
        # written by bipedsym before the one format (results/gait.json of a checkout, a user's data set):
        # the same hash under its old key, read as such
        if sha256(data) != meta[LEGACY_PAIR_HASH]:
            raise ValueError(f"{path} does not match {sidecar} (its SHA-256 differs from the recorded "
                             f"{LEGACY_PAIR_HASH}): the two files come from different runs or the npz was changed; "
                             f"{remedy}")
        return data, meta
    meta = _parsed_manifest(sidecar, raw, "pair", remedy, infinity=True)
    listed = sorted(meta[FOLDER_FILES])
    if len(listed) != 1:
        raise ValueError(f"{sidecar} lists {listed}, not its npz alone: it was not written with {path} by "
                         f"bipedsym, or was edited; {remedy}")
    # a pair renamed as a whole (walk.npz and walk.json copied to run3.*) lists its first name: the hash decides
    name = listed[0]
    if name != path.name and sha256(data) == meta[FOLDER_FILES][name]:
        return data, meta
    if name != path.name:
        raise ValueError(f"{path} does not match {sidecar}, which lists {name!r} (its SHA-256 differs from the "
                         f"recorded one): the two files come from different runs or the npz was changed; {remedy}")
    return _checked_listed(name, sidecar, meta, data, remedy), meta


def pair_meta(path: str | Path, *, what: str = "file", remedy: str = "write it again") -> dict:
    """The metadata of a pair written by `write_pair`, after checking that the pair is whole."""
    return _read_pair_bytes(Path(path), what, remedy)[1]


def read_pair(path: str | Path, *, what: str = "file", remedy: str = "write it again") -> tuple[dict, dict]:
    """(arrays, metadata) of a pair written by `write_pair`; refuses an orphan or a mismatched pair
    with a ValueError naming the file (FileNotFoundError when neither file exists). The arrays come
    from the same bytes that were checked."""
    data, meta = _read_pair_bytes(Path(path), what, remedy)
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path} is not a readable .npz ({exc}); {remedy}") from None
    return arrays, meta


# -- result sets ------------------------------------------------------------------------------------


class SwapFailed(OSError):
    """Moving a result set in failed and putting the previous files back failed too."""


class _Held:
    """A lock this process holds (`locked`): the folder's real path, the lock file (None: the folder
    itself), whether shared, and the open file descriptor that holds it (None once closed)."""

    __slots__ = ("key", "lock_file", "shared", "fd")

    def __init__(self, key: str, lock_file: str | None, shared: bool, fd: int) -> None:
        self.key, self.lock_file, self.shared = key, lock_file, shared
        self.fd: int | None = fd


#: The locks this thread holds, a list of `_Held` (`locked`), for the lock-order check.
_HELD = threading.local()
#: Every lock this process holds, in any thread, and the lock that guards the set (also across a
#: `fork`, which waits for it: a lock's descriptor is never opened in the parent and missed in the child).
_ALL_HELD: set[_Held] = set()
_ALL_HELD_LOCK = threading.Lock()


def _before_fork() -> None:
    _ALL_HELD_LOCK.acquire()


def _after_fork_in_parent() -> None:
    _ALL_HELD_LOCK.release()


def _after_fork_in_child() -> None:
    """A forked child holds none of its parent's locks: it closes its copies of their descriptors (an
    flock lasts while any copy is open, so a child's copy would hold the parent's lock for the child's
    lifetime) and forgets them (the parent's thread's list would refuse the child's own locks as
    asked for twice). The parent keeps its locks. A child that forks inside a `locked` block runs the
    rest of the block without the lock: don't fork under a lock."""
    global _ALL_HELD_LOCK
    for held in _ALL_HELD:
        if held.fd is not None:
            with contextlib.suppress(OSError):
                os.close(held.fd)
            held.fd = None
    _ALL_HELD.clear()
    _HELD.__dict__["locks"] = []
    _ALL_HELD_LOCK = threading.Lock()  # acquired by `_before_fork` in the parent


if hasattr(os, "register_at_fork"):  # pragma: no branch - POSIX
    os.register_at_fork(before=_before_fork, after_in_parent=_after_fork_in_parent,
                        after_in_child=_after_fork_in_child)


def _lock_rank(lock_file: str | None) -> int:
    """The place of a folder's lock in the one order (`locked`): the folder's own 0, its PAIR_LOCK 1,
    any other lock file of it (a sweep's ``.summary.lock``) 2."""
    return 0 if lock_file is None else 1 if lock_file == PAIR_LOCK else 2


@contextlib.contextmanager
def locked(folder: str | Path, *, shared: bool = False, lock_file: str | None = None,
           create: bool = True) -> Iterator[None]:
    """An advisory lock on a folder, held for the block: POSIX flock on the folder itself, or, with
    `lock_file`, on that file in it (created unless `create` is False, opened for writing: what an
    exclusive flock needs over NFS, where a cluster's sweep folder lives). Exclusive for a writer
    (moving a result set in, renaming a pair in, updating a sweep's summary), shared for reading
    one (`reading`). Where the folder or the lock file cannot be opened the block runs unlocked.
    The project's one lock.

    Locks of one folder are taken in one order: the folder's own lock (`result_set`, `recover`,
    `reading`), then its `PAIR_LOCK` (`write_pair`, `read_pair`, a set moved in with ``pair_lock``),
    then any other lock file (a sweep's ``.summary.lock``, `dataset.write_summary`), which is taken
    alone: nothing else of the folder under it. So no reader and writer each hold the lock the other
    waits for. A thread that asks for a lock before one it holds in that order, for a second lock
    file of the last kind, or again for a lock it holds (unless both are shared), would wait for
    itself: it gets a RuntimeError naming the locks instead. A process forked while it holds locks
    does not hand them to the child (`_after_fork_in_child`); don't fork inside the block.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    key = os.path.realpath(folder)
    held: list[_Held] = _HELD.__dict__.setdefault("locks", [])
    rank = _lock_rank(lock_file)
    for other in held:
        if other.key != key:
            continue
        other_rank = _lock_rank(other.lock_file)
        if other_rank > rank or (rank == other_rank == 2 and other.lock_file != lock_file):
            raise RuntimeError(f"lock order: the lock {lock_file or 'on the folder'} of {folder} asked for while "
                               f"its {other.lock_file} is held; a folder's locks are taken in one order (the "
                               f"folder's, then {PAIR_LOCK}, then any other lock file alone), or readers and "
                               f"writers deadlock")
        if other.lock_file == lock_file and not (shared and other.shared):
            raise RuntimeError(f"lock order: the lock {lock_file or 'on the folder'} of {folder} asked for again "
                               f"while this thread holds it: it would wait for itself")
    fd: int | None
    with _ALL_HELD_LOCK:  # a fork waits: the child sees the descriptor in `_ALL_HELD` or not at all
        try:
            fd = os.open(Path(folder) / lock_file, os.O_RDWR | (os.O_CREAT if create else 0), file_mode()) \
                if lock_file else os.open(Path(folder), os.O_RDONLY)
        except OSError:  # no such folder (the reader reports what is missing) or not ours to open
            fd = None
        else:
            entry = _Held(key, lock_file, shared, fd)
            _ALL_HELD.add(entry)
    if fd is None:
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
        held.append(entry)
        yield
    finally:
        if entry in held:
            held.remove(entry)
        with _ALL_HELD_LOCK:
            _ALL_HELD.discard(entry)
            mine, entry.fd = entry.fd, None  # None: a forked child closed its copy already
        if mine is not None:
            os.close(mine)  # releases the lock


#: How often `reading`, `read_pair` and the pair writers finish a cut-short move-in and look again
#: before giving up.
_SETTLE_TRIES = 5


def _journal_destinations(folder: Path) -> list[str] | None:
    """The real paths of the destinations `folder`'s journal names: [] without a journal, None when
    it cannot be read (then it may name anything)."""
    try:
        journal = loads((folder / JOURNAL).read_bytes())
    except FileNotFoundError:
        return []
    except (OSError, ValueError):
        return None
    try:
        return [os.path.realpath(os.path.join(os.path.abspath(folder), row["to"])) for row in journal["moves"]]
    except (TypeError, KeyError, ValueError):  # not a list of moves with destinations
        return None


def _names_any(folder: Path, paths: Iterable[str | Path] | None) -> bool:
    """Whether `folder` holds a journal that names one of `paths` (a destination that is one of them,
    or a folder holding one, or inside one); `paths` None: any path inside `folder`."""
    if not os.path.lexists(folder / JOURNAL):
        return False
    destinations = _journal_destinations(folder)
    if destinations is None:
        return True
    if paths is None:
        return any(_inside(d, folder) for d in destinations)
    return any(_inside(p, d) or _inside(d, p) for p in paths for d in destinations)


def _recover_for(folder: Path, paths: Iterable[str | Path] | None) -> None:
    """`recover` for a caller that reads or writes only `paths` in `folder` (None: anything there):
    a journal that cannot be finished (refused, or one whose destinations outside the folder only its
    writer may move) stops the caller only when it names one of them; others go ahead."""
    try:
        recover(folder)
    except (ValueError, OSError):
        if _names_any(folder, paths):
            raise


@contextlib.contextmanager
def _settled(folder: Path, lock: Callable[[], contextlib.AbstractContextManager],
             paths: Iterable[str | Path] | None = None) -> Iterator[None]:
    """Run the block under `lock()` with no journal in `folder` that names `paths` (None: anything in
    it). A move-in a kill cut short is finished first (`_recover_for`); a journal found under the lock
    (a writer that started and was killed after that check) is finished too, with the lock released
    (a folder's lock comes before its PAIR_LOCK), and the lock taken again."""
    paths = None if paths is None else list(paths)
    for _ in range(_SETTLE_TRIES):
        _recover_for(folder, paths)
        with lock():
            if not _names_any(folder, paths):
                yield
                return
    raise OSError(f"{folder / JOURNAL} came back {_SETTLE_TRIES} times while {folder} waited to be read or "
                  f"written: writers moving sets into it keep being killed; try again")


@contextlib.contextmanager
def reading(folder: str | Path) -> Iterator[None]:
    """Hold off `result_set` from moving files into `folder` while the block reads them (a shared
    lock; writers that do not take it, such as a copy by hand, are not held off). A move-in that a
    kill cut short is finished first (`recover`), and looked for again under the lock."""
    folder = Path(folder)
    with _settled(folder, lambda: locked(folder, shared=True)):
        yield


def _move_aside(src: Path, dst: Path) -> None:
    """Keep `src` at `dst` for a roll-back: a second hard link where possible, so `src` never goes
    missing before its replacement arrives; a rename for folders (and where links are not allowed)."""
    if src.is_dir() and not src.is_symlink():
        os.rename(src, dst)
        return
    try:
        os.link(src, dst, follow_symlinks=False)
    except OSError:
        os.rename(src, dst)


#: Where `result_set` keeps the previous files when a failed move-in could not put them back
#: (`SwapFailed`): ``{PREVIOUS}.{YYYYmmddTHHMMSS}.{pid}`` in the output folder, left for the user.
PREVIOUS = ".result_set.previous"


def _swap_in(stage: Path, target: Path, moves: list[tuple[str, Path]]) -> None:
    """Move each staged `stage / name` to its destination (a name the run did not write: the
    destination, an own file of an earlier run, is removed), in order; on an exception every move
    made is undone (SwapFailed when that fails too, the previous files kept in a `PREVIOUS` folder)."""
    backup = stage / ".previous"
    undo: list[tuple[Path, Path]] = []  # renames that put things back, in the order they are undone last-first
    try:
        for name, dst in moves:
            new, old = stage / name, backup / name
            if os.path.lexists(dst):
                old.parent.mkdir(parents=True, exist_ok=True)
                _move_aside(dst, old)
                undo.append((old, dst))
            if os.path.lexists(new):
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(new, dst)
                undo.append((dst, new))
            elif os.path.lexists(dst):  # an own file of an earlier run that this run did not write
                _remove(dst)
    except BaseException as exc:
        try:
            for src, dst in reversed(undo):
                os.replace(src, dst)
        except BaseException as again:
            # The journal stays, and the next `recover` removes the staging folder: the previous
            # files leave it first.
            kept = target / f"{PREVIOUS}.{time.strftime('%Y%m%dT%H%M%S')}.{os.getpid()}"
            try:
                os.rename(backup, kept)
                where = f"the previous files are kept in {kept}"
            except OSError:
                where = (f"the previous files are in {backup}, which the next reader removes once it has "
                         f"finished: copy them out first")
            raise SwapFailed(f"moving the new files into {target} failed ({exc!r}) and so did putting the "
                             f"previous ones back ({again!r}); the next reader of {target} finishes moving the "
                             f"new set in, and {where}") from exc
        raise


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


#: The journal of a result set being moved in (`result_set`), in the folder it moves into: written
#: under the folder's exclusive lock before the first rename and removed after the last, so a
#: move-in cut short by a kill is found and finished by the next reader or writer (`recover`).
JOURNAL = ".result_set.journal.json"
JOURNAL_FORMAT = "bipedsym.result_set_journal/3"
#: Where a retired journal goes (`_roll_forward`): into its staging folder, under this name.
RETIRED_JOURNAL = "journal.retired.json"


def _identity(path: Path) -> str | None:
    """What is at `path` now, as a journal records it: None for nothing; else its kind and the SHA-256
    of its content (a file's bytes, a link's target; a folder's entries, by name and identity) and,
    for a file or a link, its modification time to the second. A rename keeps all of these on any file
    system; inode numbers are not used, as sshfs, 9p (WSL) and some network file systems change them
    across a remount or a reboot, and a time to the second survives the file systems that lose its
    nanoseconds. A writer that replaces the file changes them, even with the same bytes (a `git
    checkout` of the file as it was)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    if stat.S_ISDIR(st.st_mode):
        h = hashlib.sha256()
        for name in sorted(os.listdir(path)):  # links are not followed
            h.update(f"{name}\0{_identity(path / name)}\n".encode())
        return f"folder:{h.hexdigest()}"
    second = st.st_mtime_ns // 1_000_000_000
    if stat.S_ISLNK(st.st_mode):
        return f"link:{sha256(os.fsencode(os.readlink(path)))}:{second}"
    if stat.S_ISREG(st.st_mode):
        return f"file:{file_sha256(path)}:{second}"
    return f"other:{stat.S_IFMT(st.st_mode):o}:{st.st_ino}"  # never a result set's: not opened


def _inside(path: str | Path, folder: str | Path) -> bool:
    """Whether `path`, its links resolved, lies in `folder` (its links resolved) or is it."""
    inner, outer = os.path.realpath(path), os.path.realpath(folder)
    return inner == outer or inner.startswith(outer.rstrip(os.sep) + os.sep)


def _command() -> tuple[str, str]:
    """This process's command line as one would type it again (a package run as ``python -m``
    given so), and its working folder: what a journal records for its message (`_pending`)."""
    argv = list(sys.argv) or [sys.executable]
    if os.path.basename(argv[0]) == "__main__.py":
        argv[:1] = [sys.executable, "-m", os.path.basename(os.path.dirname(os.path.abspath(argv[0])))]
    try:
        cwd = os.getcwd()
    except OSError:  # the working folder was removed
        cwd = ""
    return shlex.join(argv), cwd


def _journal_bytes(stage: Path, target: Path, moves: list[tuple[str, Path]]) -> bytes:
    """The journal: the staging folder (a name in `target`), the command that writes the set and its
    working folder (`_command`), and each move: the staged name, the destination relative to `target`
    (with "..", for a destination elsewhere), whether the run wrote it, and what the destination holds
    now and what the run puts there (`_identity`)."""
    rows = []
    for name, dst in moves:
        to = Path(os.path.relpath(os.path.abspath(dst), os.path.abspath(target))).as_posix()
        rows.append({"name": name, "to": to, "written": os.path.lexists(stage / name), "old": _identity(dst),
                     "new": _identity(stage / name)})
    command, cwd = _command()
    return json_bytes({"format": JOURNAL_FORMAT, "stage": stage.name, "command": command, "cwd": cwd,
                       "moves": rows})


class _Move(NamedTuple):
    """One move of a journal: the staged path, the destination, whether the run wrote it, the
    destination's identity before the move and after it (`_identity`), whether this caller may make
    it (inside the folder, or a destination its writer names again), and the journal's row."""

    src: Path
    dst: Path
    written: bool
    old: str | None
    new: str | None
    ours: bool
    row: dict


def _read_journal(folder: Path, elsewhere: Iterable[str | Path] = ()) -> tuple[Path, list[_Move], dict] | None:
    """(staging folder, moves, the journal) of `folder`'s journal, None when there is none. A
    ValueError naming it when it is damaged: not of this format, a staging folder or a name that
    leads out of its folder (by "..", an absolute path or a link). A destination outside `folder`
    (by "..") is one this caller may move only when it is one of `elsewhere` (the paths its writer
    passes again); it is not looked at otherwise."""
    path = folder / JOURNAL
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    vouched = {os.path.realpath(p) for p in elsewhere}

    def damaged(why: str) -> ValueError:
        return ValueError(f"{path} is damaged ({why}): a result set's move-in into {folder} was cut short and "
                          f"cannot be finished; check the folder's files, then delete {path}")

    try:
        journal = loads(raw)
    except ValueError as exc:
        raise damaged(str(exc)) from None
    if not (isinstance(journal, dict) and journal.get("format") == JOURNAL_FORMAT):
        raise damaged(f"not a result-set journal of this version, {JOURNAL_FORMAT!r}")
    name = journal.get("stage")
    if not (isinstance(name, str) and os.path.basename(name) == name and _TEMPORARY.match(name)
            and isinstance(journal.get("moves"), list)):
        raise damaged(f"its staging folder {name!r} is not a staging folder's name")
    stage = folder / name
    if os.path.lexists(stage) and not (stage.is_dir() and not stage.is_symlink()):
        raise damaged(f"{stage} is not a folder")
    moves: list[_Move] = []
    for row in journal["moves"]:
        try:
            to, written, old, new = row["to"], row["written"], row["old"], row["new"]
            src = listed_path(stage, row["name"], path)
        except (ValueError, TypeError, KeyError) as exc:
            raise damaged(f"a damaged move {row!r}: {exc}") from None
        if not (isinstance(to, str) and to and isinstance(written, bool)
                and all(v is None or isinstance(v, str) for v in (old, new))):
            raise damaged(f"a damaged move {row!r}")
        if os.path.isabs(to) or "\\" in to:
            raise damaged(f"the destination {to!r} is not relative to the folder")
        if ".." in PurePosixPath(to).parts:
            dst = Path(os.path.normpath(os.path.join(os.path.abspath(folder), to)))
            ours = os.path.realpath(dst) in vouched
        else:
            try:
                dst = listed_path(folder, to, path)
            except ValueError as exc:
                raise damaged(str(exc)) from None
            if not _inside(dst.parent, folder):
                raise damaged(f"the destination {to!r} leads out of {folder} through a link")
            ours = True
        if not (_inside(src.parent, stage) and _inside((stage / ".previous" / row["name"]).parent, stage)):
            raise damaged(f"the staged {row['name']!r} leads out of {stage} through a link")
        moves.append(_Move(src, dst, written, old, new, ours, row))
    return stage, moves, journal


def recover(folder: str | Path, *, elsewhere: Iterable[str | Path] = ()) -> bool:
    """Finish a result set's move-in into `folder` that a kill cut short (its `JOURNAL` is there):
    under the folder's exclusive lock (and its PAIR_LOCK, where one exists), every staged file still
    in the staging folder is moved to its destination and every own file the run did not write is
    moved into the staging folder, in the journal's order (each step is idempotent, so a kill during
    this is finished by the next call too); then the journal and the staging folder go. Returns
    whether there was one to finish (or retire). Costs one `lstat` when there is none.

    Nothing outside `folder` is followed but the destinations in `elsewhere` (the paths a set
    spanning two folders names again: `result_set`'s ``elsewhere``): the moves inside `folder` are
    made, the journal keeps the others, and a ValueError names them and the command that wrote the
    set (run it again: it finishes them). Nothing is removed but the staging folder; a damaged
    journal, or one whose staged file is missing, is refused (a ValueError naming it). A destination
    that holds neither what the journal recorded there nor what the run put there was replaced since
    by a writer that did not finish the journal (a `git checkout`, a copy by hand): that writer's
    files stand, nothing is moved, and the journal is retired into its staging folder
    (`RETIRED_JOURNAL`, with a RuntimeWarning naming it), which then goes as a stale temporary
    (`sweep_stale`). A folder that cannot be written is an OSError saying so."""
    folder = Path(folder)
    if not os.path.lexists(folder / JOURNAL):
        return False
    with locked(folder):
        return _roll_forward(folder, elsewhere)


def _pending(journal: Path, doc: dict, theirs: list[_Move]) -> ValueError:
    """The refusal of a journal whose destinations outside its folder this caller may not move."""
    command, cwd = doc.get("command"), doc.get("cwd")
    again = (f"run `{command}` again" + (f" in {cwd}" if isinstance(cwd, str) and cwd else "")
             if isinstance(command, str) and command else "run the command that wrote it again")
    names = ", ".join(str(m.dst) for m in theirs[:2]) + (f" and {len(theirs) - 2} more" if len(theirs) > 2 else "")
    return ValueError(f"{journal} names {names}, outside {journal.parent}: the move-in of a set that spans two "
                      f"folders was cut short, and only its writer, which names those paths again, may finish "
                      f"it: {again}, or check those files and delete {journal}")


def _roll_forward(folder: Path, elsewhere: Iterable[str | Path] = ()) -> bool:
    """`recover`'s work, with the folder's exclusive lock held."""
    found = _read_journal(folder, elsewhere)  # read under the lock: another reader may have finished it
    if found is None:
        return False
    stage, moves, doc = found
    journal = folder / JOURNAL
    ours, theirs = [m for m in moves if m.ours], [m for m in moves if not m.ours]
    if theirs and not ours:  # nothing this caller may move: not even the journal is rewritten
        raise _pending(journal, doc, theirs)
    try:
        for m in ours:  # all checked before anything moves
            if _identity(m.dst) not in (m.old, m.new, None):
                _retire(journal, stage, m.dst)
                return True
        for m in ours:
            if m.written and (_identity(m.src) != m.new if os.path.lexists(m.src) else _identity(m.dst) != m.new):
                raise ValueError(f"{journal} cannot be finished: the staged {m.src} is missing or changed; check "
                                 f"the folder's files, then delete {journal}")
        with locked(folder, lock_file=PAIR_LOCK, create=False):  # pairs among the files: their readers wait
            for m in ours:
                aside = stage / ".previous" / m.src.relative_to(stage)
                if m.written and os.path.lexists(m.src):
                    if os.path.lexists(m.dst) and m.dst.is_dir() and not m.dst.is_symlink():
                        _set_aside(m.dst, aside)
                    m.dst.parent.mkdir(parents=True, exist_ok=True)
                    os.replace(m.src, m.dst)
                elif not m.written and os.path.lexists(m.dst):
                    _set_aside(m.dst, aside)
            for parent in {m.dst.parent for m in ours}:
                _sync_dir(parent)
            if theirs:  # left for the writer that names them again, with the staging folder
                write_bytes(journal, json_bytes({**doc, "moves": [m.row for m in theirs]}))
            else:
                journal.unlink()
            _sync_dir(folder)
    except OSError as exc:
        if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            raise OSError(exc.errno, f"{folder} holds a result set whose move-in was cut short ({JOURNAL}), and it "
                                     f"cannot be finished here ({exc}): read it once where it can be written "
                                     f"(that finishes it), or ask the folder's owner to") from exc
        raise OSError(f"{folder} holds a result set whose move-in was cut short ({JOURNAL}), and finishing it "
                      f"failed: {exc}") from exc
    if theirs:
        raise _pending(journal, doc, theirs)
    shutil.rmtree(stage, ignore_errors=True)  # the staging folder `_read_journal` checked: in `folder`, no link
    return True


def _retire(journal: Path, stage: Path, changed: Path) -> None:
    """Move `journal` into its staging folder (`RETIRED_JOURNAL`), leaving every destination as it is:
    `changed` was replaced since the kill by a writer that did not finish the journal (a checkout, a
    copy by hand), whose decision stands. The staging folder, no longer named by a journal, goes as
    a stale temporary (`sweep_stale`)."""
    stage.mkdir(exist_ok=True)  # a name in the folder, checked by `_read_journal`
    kept = stage / RETIRED_JOURNAL
    os.replace(journal, kept)
    _sync_dir(journal.parent)
    warnings.warn(f"{journal}: a result set's move-in that a kill cut short was not finished, because {changed} was "
                  f"replaced since (a checkout or a copy by hand, which stands); the journal is retired to {kept}, "
                  f"with the killed run's files, removed by the next run once an hour old", RuntimeWarning,
                  stacklevel=4)


def _set_aside(path: Path, aside: Path) -> None:
    """Move `path` (a destination the journal vouched for) to `aside`, in the staging folder."""
    if os.path.lexists(aside):  # the same, kept by the killed move-in for its roll-back
        _remove(aside)
    aside.parent.mkdir(parents=True, exist_ok=True)
    os.rename(path, aside)


#: A temporary this module names (`_temp_beside`: ".NAME.PID.RANDOM.tmp[.SUFFIX]"; a result set's
#: staging folder: ".TAG.PID.RANDOM.tmp"), with the process id of its writer.
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[^.]+\.tmp(\.[^.]+)?$")
#: `sweep_stale` leaves a temporary of a dead process alone until it is this old, s: a writer on
#: another machine sharing the folder (a cluster's workers) has a process id this one cannot see.
STALE_AFTER_S = 3600.0


def _alive(pid: int) -> bool:
    """Whether process `pid` exists here (an impossible pid counts as alive: such a file is not ours)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OSError, OverflowError, ValueError):  # exists, another user's; or no pid at all
        return True
    return True


def sweep_stale(folder: str | Path, *, older_than_s: float = STALE_AFTER_S) -> list[Path]:
    """Remove the temporaries that writers killed outright (SIGKILL, a power loss) left in `folder`:
    files and staging folders named as this module names them, whose process is no longer alive on
    this machine and which were last changed more than `older_than_s` ago. Returns what was removed;
    anything else, and anything that cannot be removed, is left as it is."""
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    now = time.time()
    try:  # a staging folder a journal names holds a set to be moved in (`recover`), not litter
        journal = loads((Path(folder) / JOURNAL).read_bytes())
        pending = journal.get("stage") if isinstance(journal, dict) else None
    except (OSError, ValueError):
        pending = None
    for entry in entries:
        m = _TEMPORARY.match(entry.name)
        if m is None or entry.name == pending or int(m["pid"]) == os.getpid() or _alive(int(m["pid"])):
            continue
        try:
            if now - entry.stat(follow_symlinks=False).st_mtime < older_than_s:
                continue
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
        except OSError:
            continue
        removed.append(Path(entry.path))
    return removed


@contextlib.contextmanager
def result_set(target: str | Path, names: Iterable[str], *, tag: str = "run",
               elsewhere: Mapping[str, str | Path] | None = None, pair_lock: bool = False) -> Iterator[Path]:
    """Build a run's files in a staging folder and move them into `target` as a whole.

    Yields the staging folder; write every file of the set under it with the relative names in
    `names` (files or folders; "figures/fig6.png" moves one file into target/figures/). When the
    block ends normally, the staged names replace those in `target`, in the order given (put the
    file that vouches for the others last) and an own name the run did not write is removed from
    `target`; other files in `target` are not touched. `elsewhere` maps a name to a destination
    outside `target` (on the same file system: each move is a rename), for a set that spans two
    folders (a data set and its figures); the journal and the lock stay in `target`, and only a
    writer that names those destinations again finishes their moves of a move-in a kill cut short
    (`recover`; any reader or writer of `target` finishes the moves inside it).
    `pair_lock`: the set holds data-set pairs (`write_pair`) in `target`, so the moves also happen
    under its `PAIR_LOCK` (taken after the folder's lock, `locked`), and `read_pair` and
    `write_pair` never meet half of one. On an exception nothing in `target` changes. The staging
    folder is removed either way. The moves are journaled (`JOURNAL`): a kill while they run
    leaves the journal, and the next `recover` of `target` (every reader and every writer of
    several files calls it) finishes them. A journal left in `target` that this call cannot finish
    (its writer's moves outside `target`, a damaged one) is a ValueError before the block runs,
    saying what to do: a folder holds one journal at a time.
    """
    target = Path(target)
    names = list(names)
    moves = [(n, Path((elsewhere or {}).get(n, target / n))) for n in names]
    vouched = list((elsewhere or {}).values())
    target.mkdir(parents=True, exist_ok=True)
    recover(target, elsewhere=vouched)  # a move-in a kill cut short, before this one
    sweep_stale(target)  # what runs killed outright left behind
    stage = Path(tempfile.mkdtemp(dir=target, prefix=f".{tag}.{os.getpid()}.", suffix=".tmp"))
    keep = False
    try:
        yield stage
        with locked(target):
            _roll_forward(target, vouched)  # one a kill cut short while this run waited for the lock
            with locked(target, lock_file=PAIR_LOCK) if pair_lock else contextlib.nullcontext():
                write_bytes(target / JOURNAL, _journal_bytes(stage, target, moves))
                try:
                    _swap_in(stage, target, moves)
                except SwapFailed:
                    keep = True  # the journal stays too: `recover` finishes the move from the staging folder
                    raise
                except BaseException:
                    os.unlink(target / JOURNAL)  # the previous files are back, under the same lock
                    raise
                for parent in {dst.parent for _, dst in moves}:
                    _sync_dir(parent)
                os.unlink(target / JOURNAL)  # the set is whole: nothing to finish
    finally:
        if not keep:
            shutil.rmtree(stage, ignore_errors=True)

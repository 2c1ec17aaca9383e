"""Every file bipedsym writes goes through here, so that no reader ever meets half of one.

Three levels, each built on the one before:

* **One file** (`replacing`, `write_bytes`, `write_text`, `write_json`, `savez`): the content goes to
  a temporary file beside the target, ``.{stem}.{pid}.{random}.tmp{suffix}`` (created exclusively,
  so two threads or processes never share one), which is given the permissions the umask allows
  (``0o666 & ~umask``, as `open` would; `tempfile` alone makes 0600), flushed to disk, and renamed
  over the target. On any exception, KeyboardInterrupt included, the temporary file is removed and
  the old target is left as it was.
* **A pair** (`write_pair`, `read_pair`): ``NAME.npz`` (arrays) with its ``NAME.json`` sidecar
  (metadata). Both are written to temporaries before either is renamed, the npz first; the json,
  renamed last, records the SHA-256 of the npz bytes (``npz_sha256``), so `read_pair` refuses an
  npz without its json, a json without its npz, and a pair from two different runs, naming the
  file. The npz's own format is unchanged; a json from before the hash was recorded is accepted
  as it is.
* **A result set** (`result_set`): the files of one run of a pipeline stage (`make train`: metrics,
  table, predictions, models/, figures) are built in a hidden staging folder inside the output
  folder, ``.{tag}.{pid}.{random}.tmp``, and only moved in when the whole set is written. The move
  replaces the run's own files one by one (each rename atomic; a folder such as models/ is moved
  aside, then the new one in) and leaves every other file of the output folder alone: results/
  also holds the gait, the benchmark and the data set's figures. An own file the new run did not
  write (figures skipped) is removed, as it belongs to the run before. Runs that finish at the same
  time take turns (an exclusive `flock` on the output folder), and a reader that holds the shared
  lock (`reading`) never sees a set half moved in; a failure while moving in puts the previous
  files back. Why not one rename of a whole folder: it would have to replace results/
  itself and with it the files of the other stages. A run killed outright (SIGKILL, power loss)
  may leave its staging folder behind, hidden; it is safe to delete.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import re
import shutil
import stat
import tempfile
import threading
import time
import zipfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path, PurePosixPath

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


def write_files(contents: Mapping[str | Path, bytes]) -> list[Path]:
    """Write several files that belong together: every one to its temporary file first, then all
    renamed, in the order given (put the file that vouches for the others last). Nothing is renamed
    unless every file was written."""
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
        for tmp, path in temps:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in temps:
            tmp.unlink(missing_ok=True)
        raise
    for parent in {path.parent for _, path in temps}:
        _sync_dir(parent)
    return [path for _, path in temps]


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# -- pairs: NAME.npz with its NAME.json ------------------------------------------------------------

PAIR_HASH = "npz_sha256"


#: The key of a model folder's manifest that lists its files, name -> SHA-256 (`write_folder`).
FOLDER_FILES = "files"


def write_folder(folder: str | Path, files: Mapping[str, bytes], manifest_name: str, manifest: Mapping) -> Path:
    """A model folder: `files` (name -> bytes) and the JSON manifest `manifest_name`, which holds
    `manifest` plus ``files``, each file's SHA-256; all written together (`write_files`), the
    manifest last, so a manifest always vouches for the files beside it. Returns the manifest's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    listed = {**manifest, FOLDER_FILES: {name: sha256(data) for name, data in files.items()}}
    contents: dict[str | Path, bytes] = {folder / name: data for name, data in files.items()}
    contents[folder / manifest_name] = json_bytes(json_safe(listed))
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
    try:
        meta = json.loads(raw)
    except ValueError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc}); {remedy}") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path} holds {type(meta).__name__}, expected a JSON object; {remedy}")
    files = meta.get(FOLDER_FILES)
    if not (isinstance(files, dict) and all(isinstance(v, str) for v in files.values())):
        raise ValueError(f"{path} lists no files with their SHA-256 (key {FOLDER_FILES!r}): not a complete {what} "
                         f"manifest; {remedy}")
    for name in files:
        listed_path(folder, name, path)
    return raw, meta


def read_listed(folder: str | Path, manifest_name: str, meta: Mapping, name: str, *, what: str,
                remedy: str = "run `make train` again") -> bytes:
    """The bytes of file `name` of a model folder, checked against its manifest `meta`
    (`read_manifest`): listed there, present, and of the recorded SHA-256."""
    folder = Path(folder)
    path, manifest = folder / name, folder / manifest_name
    recorded = meta[FOLDER_FILES].get(name)
    if recorded is None:
        raise ValueError(f"{path} is not listed in {manifest}: the folder mixes two runs; {remedy}")
    if not path.exists():
        raise ValueError(f"{path} is missing: the {what} folder is incomplete; {remedy}")
    raw = path.read_bytes()
    if sha256(raw) != recorded:
        raise ValueError(f"{path} does not match {manifest} (its SHA-256 differs from the recorded one): written by "
                         f"another run or changed; {remedy}")
    return raw


def write_pair(path: str | Path, arrays: Mapping[str, np.ndarray], meta: Mapping, **json_kwargs) -> Path:
    """PATH (.npz) and PATH.json written as a pair (see the module docstring); `meta` is not
    changed, the json holds it plus ``npz_sha256``."""
    path = Path(path)
    data = npz_bytes(**arrays)
    sidecar = json_bytes({**meta, PAIR_HASH: sha256(data)}, **json_kwargs)
    write_files({path: data, path.with_suffix(".json"): sidecar})
    return path


def _read_pair_bytes(path: Path, what: str, remedy: str) -> tuple[bytes, dict]:
    sidecar = path.with_suffix(".json")
    has_npz, has_json = path.exists(), sidecar.exists()
    if not has_npz and not has_json:
        raise FileNotFoundError(f"no {what} at {str(path)!r}; {remedy}")
    if not has_json:
        raise ValueError(f"{sidecar} is missing: {path} has no metadata beside it (an interrupted write or "
                         f"a partial copy); {remedy}")
    if not has_npz:
        raise ValueError(f"{path} is missing: {sidecar} is there without its arrays; {remedy}")
    try:
        meta = json.loads(sidecar.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{sidecar} is not valid JSON ({exc}); {remedy}") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{sidecar} holds {type(meta).__name__}, expected a JSON object; {remedy}")
    data = path.read_bytes()
    expected = meta.get(PAIR_HASH)
    if not isinstance(expected, str):
        # without the hash nothing ties the two files together: refused, not read unchecked
        raise ValueError(f"{sidecar} records no {PAIR_HASH} (got {expected!r}): it was not written with {path} by "
                         f"bipedsym, or was edited; {remedy}")
    if sha256(data) != expected:
        raise ValueError(f"{path} does not match {sidecar} (its SHA-256 differs from the recorded {PAIR_HASH}): "
                         f"the two files come from different runs or the npz was changed; {remedy}")
    return data, meta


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


@contextlib.contextmanager
def locked(folder: str | Path, *, shared: bool = False, lock_file: str | None = None) -> Iterator[None]:
    """An advisory lock on a folder, held for the block: POSIX flock on the folder itself, or, with
    `lock_file`, on that file in it (created, opened for writing: what an exclusive flock needs over
    NFS, where a cluster's sweep folder lives). Exclusive for a writer (moving a result set in,
    updating a sweep's summary), shared for reading one (`reading`). The project's one lock."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    try:
        fd = os.open(Path(folder) / lock_file, os.O_RDWR | os.O_CREAT, file_mode()) if lock_file else \
            os.open(Path(folder), os.O_RDONLY)
    except OSError:  # no such folder (the reader reports what is missing) or not ours to open
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def reading(folder: str | Path):
    """Hold off `result_set` from moving files into `folder` while the block reads them (a shared
    lock; writers that do not take it, such as a copy by hand, are not held off)."""
    return locked(folder, shared=True)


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


def _swap_in(stage: Path, target: Path, names: Iterable[str]) -> None:
    backup = stage / ".previous"
    undo: list[tuple[Path, Path]] = []  # renames that put things back, in the order they are undone last-first
    try:
        for name in names:
            new, dst, old = stage / name, target / name, backup / name
            if os.path.lexists(dst):
                old.parent.mkdir(parents=True, exist_ok=True)
                _move_aside(dst, old)
                undo.append((old, dst))
            if os.path.lexists(new):
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(new, dst)
                undo.append((dst, new))
            elif os.path.lexists(dst):  # an own file of an earlier run that this run did not write
                if dst.is_dir() and not dst.is_symlink():
                    shutil.rmtree(dst)
                else:
                    dst.unlink()
    except BaseException as exc:
        try:
            for src, dst in reversed(undo):
                os.replace(src, dst)
        except BaseException as again:
            raise SwapFailed(f"moving the new files into {target} failed ({exc!r}) and so did putting the "
                             f"previous ones back ({again!r}): they are kept in {backup}") from exc
        raise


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
    for entry in entries:
        m = _TEMPORARY.match(entry.name)
        if m is None or int(m["pid"]) == os.getpid() or _alive(int(m["pid"])):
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
def result_set(target: str | Path, names: Iterable[str], *, tag: str = "run") -> Iterator[Path]:
    """Build a run's files in a staging folder and move them into `target` as a whole.

    Yields the staging folder; write every file of the set under it with the relative names in
    `names` (files or folders; "figures/fig6.png" moves one file into target/figures/). When the
    block ends normally, the staged names replace those in `target`, in the order given (put the
    file that vouches for the others last) and an own name the run did not write is removed from
    `target`; other files in `target` are not touched. On an exception nothing in `target` changes.
    The staging folder is removed either way.
    """
    target = Path(target)
    names = list(names)
    target.mkdir(parents=True, exist_ok=True)
    sweep_stale(target)  # what runs killed outright left behind
    stage = Path(tempfile.mkdtemp(dir=target, prefix=f".{tag}.{os.getpid()}.", suffix=".tmp"))
    keep = False
    try:
        yield stage
        with locked(target):
            _swap_in(stage, target, names)
        for parent in {(target / n).parent for n in names}:
            _sync_dir(parent)
    except SwapFailed:
        keep = True
        raise
    finally:
        if not keep:
            shutil.rmtree(stage, ignore_errors=True)

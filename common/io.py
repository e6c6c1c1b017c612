"""Reading the user's files and checking output paths: one place for the ways they go wrong.

A file that is missing, unreadable, truncated or of the wrong kind is bad input, not a bug:
`reading(path, what)` turns the known failure classes (OSError, JSON that does not parse,
pyarrow's errors for a corrupt parquet file, safetensors' errors) into one UserError that
names the file and what was wrong. Anything else keeps its traceback.

    with reading(path, "dataset file"):
        table = pq.read_table(path)
    info = read_json_object(path, "dataset metadata")
    check_output_dir(out, "--out")          # before any simulation or training
    recorded_path(out)                      # relative to its checkout: how a record names it

Writing goes through one atomic path, so that a crash leaves the old file or the new one,
never half of it (the dataset's commit order and the checkpoint's rely on it):

    write_atomic(path, data)                # bytes: temporary name, fsync, rename
    write_json(path, obj)
    write_parquet(path, table)              # snappy, as LeRobot writes them
    table = read_parquet(path, "dataset file", columns=[...])
"""
from __future__ import annotations

import io
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from common.errors import UserError


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


def _reason(e: BaseException, path) -> str:
    """What was wrong with a file, from the exception its reader raised."""
    if isinstance(e, json.JSONDecodeError):
        return f"is not valid JSON ({e.msg} at line {e.lineno} column {e.colno})"
    if isinstance(e, UnicodeDecodeError):
        return "is not UTF-8 text"
    if isinstance(e, FileNotFoundError):
        return "not found"
    if isinstance(e, OSError) and e.strerror:
        return f"cannot be read ({e.strerror})"
    kind = type(e).__module__.split(".")[0]
    if kind == "pyarrow":         # "Could not open Parquet input source '<path>': <why>"
        why = _one_line(e).split(f"'{path}': ")[-1]
        return f"is not a readable parquet file ({why})"
    if kind == "safetensors" or type(e).__name__ == "SafetensorError":
        return f"is not a valid safetensors file ({_one_line(e)})"
    return f"cannot be read ({_one_line(e)})"


def _file_errors() -> tuple[type[BaseException], ...]:
    """The exception classes of a broken file, from the readers that are installed.

    Evaluated only when an exception is matched, so importing this module imports neither
    pyarrow nor safetensors."""
    errors: list[type[BaseException]] = [OSError, json.JSONDecodeError, UnicodeDecodeError]
    try:
        import pyarrow as pa

        errors.append(pa.ArrowException)
    except ImportError:
        pass
    try:
        from safetensors import SafetensorError

        errors.append(SafetensorError)
    except ImportError:
        pass
    return tuple(errors)


@contextmanager
def reading(path: str | os.PathLike, what: str):
    """Raise UserError "<what> '<path>' <what was wrong>" for the known failures of the block."""
    try:
        yield
    except UserError:
        raise
    except _file_errors() as e:
        raise UserError(f"{what} '{path}' {_reason(e, path)}") from None


def read_json_object(path: str | os.PathLike, what: str) -> dict:
    """The JSON object in `path`; UserError when it is missing, corrupt or not an object."""
    with reading(path, what):
        obj = json.loads(Path(path).read_text())
    if not isinstance(obj, dict):
        raise UserError(f"{what} '{path}': expected a JSON object, got "
                        f"{_JSON_TYPES.get(type(obj), type(obj).__name__)}")
    return obj


_JSON_TYPES = {list: "a list", str: "a string", int: "a number", float: "a number",
               bool: "a boolean", type(None): "null"}


@contextmanager
def writing(path: str | os.PathLike, what: str):
    """Raise UserError naming the file when the block cannot write it (full disk, read-only)."""
    try:
        yield
    except OSError as e:
        raise UserError(f"cannot write {what} '{path}': {e.strerror or _one_line(e)}") from None


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to a temporary name beside `path`, fsync it and rename it over `path`
    (atomic on POSIX: readers see the old or the new file, never half); UserError naming the
    file when it cannot be written."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    with writing(path, "file"):
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        except OSError:
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, path)


def recorded_path(path: str | os.PathLike) -> str:
    """How a record names a file: relative to the checkout that holds it (the nearest folder
    above it with a `.git` entry, a worktree's included), so that records committed from a
    pinned worktree or an absolute `--out` read the same on every clone. A path outside any
    checkout is kept as given."""
    resolved = Path(path).resolve()
    for root in resolved.parents:
        if (root / ".git").exists():
            return resolved.relative_to(root).as_posix() or "."
    return os.path.normpath(path)


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes (hex)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_json(path: str | os.PathLike, obj) -> None:
    """`obj` as indented JSON, atomically (write_atomic)."""
    write_atomic(path, (json.dumps(obj, indent=2) + "\n").encode())


def write_parquet(path: str | os.PathLike, table) -> None:
    """A pyarrow table as a snappy parquet file, atomically (write_atomic)."""
    import pyarrow.parquet as pq      # here, so that importing this module does not load pyarrow

    sink = io.BytesIO()
    pq.write_table(table, sink, compression="snappy")
    write_atomic(path, sink.getvalue())


def read_parquet(path: str | os.PathLike, what: str, **kw):
    """The parquet table at `path` (ParquetFile.read's keywords: columns=…); UserError
    naming `what` for a missing or corrupt file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    with reading(path, what):
        # the file read whole in one open, then parsed from memory: given a path, pyarrow
        # stats the file and opens it again later, so a writer's rename in between
        # (write_atomic) gave it a torn file. ParquetFile.read on this thread, not
        # pq.read_table: the latter goes through pyarrow's dataset scanner, which starts
        # Arrow's thread pool even with use_threads=False, and that pool's workers, alive at
        # exit, aborted `collect` ("terminate called without an active exception",
        # apache/arrow#34314). These files are small.
        return pq.ParquetFile(pa.BufferReader(Path(path).read_bytes())).read(use_threads=False, **kw)


def _check_writable(directory: Path, what: str, path: Path) -> None:
    # An unnamed temporary file: permission bits alone do not tell (root ignores them, a
    # read-only mount does not show in them), and nothing is left behind.
    try:
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as e:
        raise UserError(f"{what} '{path}': cannot write in '{directory}' "
                        f"({e.strerror or _one_line(e)})") from None


def check_output_dir(path: str | os.PathLike, what: str) -> None:
    """UserError unless `path` is, or can be created as, a directory this process can write.

    Called before the work whose results go there, so that a bad --out costs nothing."""
    if not str(path).strip():   # an unset shell variable: would write into the current directory
        raise UserError(f"{what} is empty: expected a directory path")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{what} '{path}' is an existing file: expected a directory")
    parent = path
    while not parent.exists():              # the directory that would hold the new ones
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"{what} '{path}': '{parent}' is a file: expected a directory")
    _check_writable(parent, what, path)


def check_output_file(path: str | os.PathLike, what: str) -> None:
    """UserError unless `path` can be written as a file (its directory exists, is writable)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{what} '{path}' is a directory: expected a file name")
    if not path.parent.is_dir():
        raise UserError(f"{what} '{path}': directory '{path.parent}' does not exist")
    _check_writable(path.parent, what, path)


# What marks a directory as one of the project's outputs (the first file found names it).
OUTPUT_KINDS = {"dataset": ("meta/info.json",),
                "checkpoint": ("model.safetensors", "train_state.safetensors"),
                "evaluation": ("eval.json", "trials.jsonl")}


def refuse_foreign_output(path: str | os.PathLike, what: str, *, kind: str = "evaluation") -> None:
    """UserError when `path` holds another kind of output than `kind` (a dataset or a
    checkpoint given as an evaluation's --out, say): writing there would mix the two."""
    path = Path(path)
    for other, markers in OUTPUT_KINDS.items():
        if other != kind and any((path / m).exists() for m in markers):
            article = "an" if kind[0] in "aeiou" else "a"
            raise UserError(f"{what} '{path}' holds a {other}: expected a new directory or "
                            f"{article} {kind} (nothing was written)")


LOCK_FILE = ".writer.lock"


@contextmanager
def sole_writer(directory: str | os.PathLike, what: str):
    """Holds an exclusive lock on `directory` while the block writes there: a second process
    given the same directory (two `train --resume` on one run, a study and a hand-started
    run) is refused at once instead of interleaving its saves with the first's. The lock is
    the kernel's (flock), so a process that dies releases it; its file is removed when the
    block ends, so the directory holds only what was written."""
    import fcntl

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / LOCK_FILE
    while True:
        f = open(path, "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "?"
            f.close()
            raise UserError(f"{what} '{directory}': another process (pid {holder}) is writing there; "
                            "wait for it to end or choose another directory (nothing was written)") from None
        try:   # the file locked is still the one at `path` (not one its holder removed meanwhile)
            if os.stat(path).st_ino == os.fstat(f.fileno()).st_ino:
                break
        except FileNotFoundError:
            pass
        f.close()
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    try:
        yield
    finally:
        path.unlink(missing_ok=True)
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()

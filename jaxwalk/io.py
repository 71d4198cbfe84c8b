"""Atomic result files, and reading them back with errors that name the file.

Every writer writes to a temporary file in the target's folder, flushes and fsyncs it, then
``os.replace``-s it over the target (atomic on POSIX and Windows within one file system) and
fsyncs the folder. A reader therefore sees either the old file or the whole new one, never a
half-written file, even if the process is killed mid-write. On failure the temporary file is
removed and the old target, if any, is left as it was.

Reading a case folder back (run.json, checked against its schema) is `jaxwalk.records`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import os
import secrets
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = [
    "BEST_KEYS",
    "CASE_FILES",
    "InputError",
    "MissingInput",
    "out_folder",
    "atomic_open",
    "read_json",
    "read_npz",
    "save_figure",
    "to_jsonable",
    "write_bytes",
    "write_json",
    "write_npz",
    "write_text",
]

CASE_FILES = ("run.json", "solutions.npz", "best.npz")
"""The files of a complete case folder (results.md)."""

BEST_KEYS = ("t", "qpos", "qvel", "qacc", "tau", "wrench", "zmp", "com", "cost")
"""The arrays of best.npz that results.md promises (jaxwalk also saves ``ctrl`` and more)."""


class InputError(ValueError):
    """Input the user gave that cannot be used: a file that is missing, corrupt or lacks a key,
    a bad value or option. The message names the file (or option) and what is wrong, in one
    line; the command line prints it and exits with status 2, without a traceback."""


class MissingInput(InputError, FileNotFoundError):
    """An input file or folder that does not exist (also a FileNotFoundError)."""


PathLike = str | os.PathLike[str]


def _fsync_dir(folder: Path) -> None:
    # Makes the rename itself durable; not every platform or file system allows it.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_open(path: PathLike) -> Iterator[IO[bytes]]:
    """Open ``path`` for binary writing, atomically.

    Yields a file object on a temporary file ``.<name>.<random>.tmp`` next to ``path``; when the
    block ends normally the file is fsynced and renamed over ``path``. If the block raises (or
    the rename fails) the temporary file is removed and ``path`` is untouched. Missing parent
    folders are created. The new file gets the usual permissions (0o666 less the umask).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically. Returns the path."""
    with atomic_open(path) as f:
        f.write(data)
    return Path(path)


def write_text(path: PathLike, s: str) -> Path:
    """Write the string ``s`` to ``path`` atomically, UTF-8. Returns the path."""
    return write_bytes(path, s.encode("utf-8"))


def to_jsonable(obj: Any) -> Any:
    """Convert ``obj`` to plain JSON data.

    numpy arrays become (nested) lists, numpy scalars Python scalars, tuples lists, paths
    strings, dataclasses dicts (or their ``to_dict()``). Non-finite floats (NaN, +-inf) become
    ``None``, i.e. JSON ``null``: strict JSON has no NaN, so a reader gets ``None`` back for a
    NaN that was written.

    Raises:
        TypeError: for anything else, naming its type.
    """
    if obj is None or isinstance(obj, (bool, str, int)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if hasattr(obj, "to_dict"):
        return to_jsonable(obj.to_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj))
    if hasattr(obj, "__array__"):  # e.g. a jax array
        return to_jsonable(np.asarray(obj))
    raise TypeError(f"cannot write a {type(obj).__name__} to JSON: {obj!r}")


def write_json(path: PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically (see ``to_jsonable``: NaN -> null).

    Returns the path.
    """
    text = json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"
    return write_text(path, text)


def _npz_array(key: str, value: Any) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind == "f" and a.dtype != np.float64:
        a = a.astype(np.float64)  # results.md: arrays are float64 in the files
    elif a.dtype == object:
        if not all(isinstance(v, str) for v in a.flat):
            raise TypeError(f"write_npz: array {key!r} holds Python objects; only str is allowed")
        a = a.astype(str)  # fixed-width unicode: loads without pickle
    return a


def write_npz(path: PathLike, **arrays: Any) -> Path:
    """Write ``arrays`` to a compressed .npz at ``path`` atomically (multipliers are mostly 0).

    Floating arrays are stored as float64 (the results contract); object arrays of strings as
    fixed-width unicode, so that readers can load with ``allow_pickle=False``.

    Returns the path.
    """
    converted = {k: _npz_array(k, v) for k, v in arrays.items()}
    with atomic_open(path) as f:
        np.savez_compressed(f, **converted)
    return Path(path)


def save_figure(fig: Any, path: PathLike, *, dpi: float = 120) -> Path:
    """Save a matplotlib figure atomically; the format follows the suffix (``.png``, ``.pdf``).

    Returns the path.
    """
    path = Path(path)
    buf = io.BytesIO()  # savefig may seek; a finished image is then written in one go
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", dpi=dpi, bbox_inches="tight")
    return write_bytes(path, buf.getvalue())


def read_json(path: PathLike, keys: tuple[str, ...] = ()) -> Any:
    """Read a JSON file (an object with ``keys`` at its top, if given); errors name the file."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MissingInput(f"{path}: missing") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a JSON file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not valid JSON (truncated or corrupt?): {e}") from None
    if keys and not isinstance(doc, dict):
        raise InputError(f"{path}: expected a JSON object, found {type(doc).__name__}")
    _require(path, keys, doc)
    return doc


def read_npz(path: PathLike, keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read a whole .npz into a dict of arrays (without pickle), which must hold ``keys``;
    errors name the file."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
        if isinstance(z, np.lib.npyio.NpzFile):
            with z:
                arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise MissingInput(f"{path}: missing") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not an .npz file") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        # np.load takes anything that is not a zip or .npy for a pickle, and says so: that is
        # never what a jaxwalk file holds, so say what it is.
        why = "empty" if path.stat().st_size == 0 else "not a readable .npz (truncated or corrupt)"
        raise InputError(f"{path}: {why}") from None
    if not isinstance(z, np.lib.npyio.NpzFile):  # a bare .npy: np.load gives one array
        raise InputError(f"{path}: a single .npy array, not an .npz archive")
    _require(path, keys, arrays)
    return arrays


def _require(path: Path, keys: tuple[str, ...], doc: Mapping) -> None:
    missing = [k for k in keys if k not in doc]
    if missing:
        raise InputError(
            f"{path}: lacks key{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))}"
            " (written by another version, or not a jaxwalk file?)"
        )


def out_folder(path: PathLike, create: bool = True) -> Path:
    """An output folder, created if missing (unless ``create`` is false: only checked);
    InputError if it is a file or cannot be made."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: is a file, not an output folder")
    if not create:
        return path
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{path}: cannot create the output folder: {e.strerror}") from None
    return path

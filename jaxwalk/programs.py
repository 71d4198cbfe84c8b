"""The search's compiled programs kept on disk as traced programs (`jax.export`), so that a run
whose shapes an earlier run had neither traces the solver in Python nor compiles it.

The persistent compilation cache (`runtime.setup_jax`) skips XLA's compile, but not tracing:
with the cache alone, a second run of a sweep still spent most of its 19.6 s "compile"
tracing the solver through the dynamics. Here a program is traced once per key, serialised
(StableHLO), written beside the cache, and from then on every run, the first included, calls
the deserialised program: the same module in every run, so XLA's compile comes from the
persistent cache and the arithmetic is the same whichever run traced it.

A program's key is everything its trace depends on: the function, its static arguments, the
shapes and dtypes of its array arguments and their pytree structure (a Problem's robot by the
digest of its model and spec numbers, its layout by value), the source of every jaxwalk module,
the versions of Python, jax, jaxlib and mujoco, the backend and device kind, and float64 on or
off. Not $XLA_FLAGS: they act on XLA's compile of the program, which the persistent cache keys
by them, not on the traced program. A changed source file makes new keys; stale files are never
read again (delete the folder to reclaim the space). A file that cannot be read is traced again
and written anew.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import pickle
import sys
import threading
import warnings
import weakref
from pathlib import Path

import jax
import numpy as np

from jaxwalk import io

# what this process did: {"traced": n, "loaded": n}, for the tests and the progress log
counts = {"traced": 0, "loaded": 0}
_calls: dict[str, tuple] = {}  # key -> (jitted call of the deserialised program, out treedef)
_robots: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_lock = threading.RLock()  # one trace per key, also when threads share the process


def forget() -> None:
    """Drop this process's loaded programs (and jax's in-memory caches with them): the memory
    their executables hold goes back, and a later call loads them again from the disk (a
    long-running process, such as a test worker, between unrelated jobs)."""
    with _lock:
        _calls.clear()
    jax.clear_caches()


def folder() -> Path | None:
    """Where the traced programs are kept: `programs/` in the persistent compilation cache's
    folder (`runtime.setup_jax`); None without a cache (then each process traces its own)."""
    cache = jax.config.jax_compilation_cache_dir
    return Path(cache) / "programs" if cache else None


def call(name: str, fun, args: tuple, static=()):
    """fun(*args, *static) through the stored program of its key (traced and written the
    first time). fun must be a jax.jit of (*args, *static) with static as static arguments; the
    args' pytrees may hold `problem.Problem`s."""
    leaves, tree = jax.tree.flatten(args)
    key = _key(name, static, args)
    entry = _calls.get(key)
    if entry is None:
        with _lock:
            entry = _calls.get(key)
            if entry is None:
                entry = _calls[key] = _load_or_trace(key, fun, tree, leaves, static)
    run, out_tree = entry
    return jax.tree.unflatten(out_tree, run(*leaves))


def _load_or_trace(key, fun, tree, leaves, static):
    where = folder()
    path = where / f"{key}.jaxexport" if where is not None else None
    if path is not None and path.exists():
        try:
            blob = pickle.loads(path.read_bytes())
            exported = jax.export.deserialize(blob["program"])
            counts["loaded"] += 1
            return jax.jit(exported.call), blob["out_tree"]
        except Exception as e:  # a truncated or foreign file: trace again, write it anew
            warnings.warn(
                f"{path}: unreadable stored program ({e}); tracing it again", stacklevel=3
            )
    out_tree = []

    def flat(*xs):
        out = fun(*jax.tree.unflatten(tree, xs), *static)
        out_leaves, t = jax.tree.flatten(out)
        out_tree.append(t)
        return out_leaves

    specs = [jax.ShapeDtypeStruct(np.shape(x), _dtype(x)) for x in leaves]
    program = jax.export.export(jax.jit(flat))(*specs).serialize()
    counts["traced"] += 1
    blob = {"program": bytes(program), "out_tree": out_tree[0]}
    if path is not None:
        _write(path, pickle.dumps(blob))
    # the deserialised program, not the traced function: the one every later run calls
    return jax.jit(jax.export.deserialize(blob["program"]).call), out_tree[0]


def _dtype(x):
    """The dtype jit gives an argument (numpy float64 is float32 with float64 off)."""
    if isinstance(x, jax.Array):
        return x.dtype
    return jax.dtypes.canonicalize_dtype(np.asarray(x).dtype)


def _write(path: Path, data: bytes) -> None:
    try:
        io.write_bytes(path, data)
    except OSError as e:  # a read-only cache only costs the next run its trace
        warnings.warn(f"could not store the traced program {path} ({e})", stacklevel=4)


def _key(name, static, args) -> str:
    from jaxwalk import problem as P

    def described(x):
        if isinstance(x, P.Problem):
            return ("Problem", robot_digest(x.robot), repr(x.layout), x.gait)
        return x

    shown = jax.tree.map(described, args, is_leaf=lambda x: isinstance(x, P.Problem))
    parts, tree = jax.tree.flatten(shown)
    h = hashlib.sha256()
    x64 = repr(bool(jax.config.jax_enable_x64))
    for part in (name, repr(static), str(tree), _CODE_DIGEST, _environment(), x64):
        h.update(part.encode() + b"\0")
    for x in parts:
        if isinstance(x, (jax.Array, np.ndarray, np.generic, float, int, bool)):
            h.update(f"{np.shape(x)}:{_dtype(x)};".encode())
        else:
            h.update(repr(x).encode() + b";")
    return f"{name}-{h.hexdigest()[:32]}"


def robot_digest(robot) -> str:
    """A digest of everything of a robot that a traced program can read: its MuJoCo model
    (the compiled model's bytes) and every number and name of its spec (not its file paths)."""
    d = _robots.get(robot)
    if d is None:
        import mujoco

        m = robot.mj_model
        buf = np.zeros(mujoco.mj_sizeModel(m), np.uint8)
        mujoco.mj_saveModel(m, None, buf)
        h = hashlib.sha256(buf.tobytes())
        for f in dataclasses.fields(robot):
            if f.name not in ("mj_model", "mjx_model", "spec_path", "mjcf_path"):
                _digest_into(h, getattr(robot, f.name))
        d = _robots[robot] = h.hexdigest()
    return d


def _digest_into(h, x) -> None:
    if isinstance(x, np.ndarray):
        h.update(f"a{x.dtype.str}{x.shape}".encode() + np.ascontiguousarray(x).tobytes())
    elif isinstance(x, dict):
        h.update(b"d")
        for k in sorted(x):
            h.update(repr(k).encode())
            _digest_into(h, x[k])
    elif isinstance(x, (tuple, list)):
        h.update(f"t{len(x)}".encode())
        for v in x:
            _digest_into(h, v)
    elif isinstance(x, float):
        h.update(x.hex().encode())
    else:
        h.update(repr(x).encode())


def _read_code_digest() -> str:
    h = hashlib.sha256()
    for p in sorted(Path(__file__).parent.glob("*.py")):
        h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


# read when this module is imported, with the rest of jaxwalk at the start of a process, not at
# its first program: a source file edited in between would file programs traced from the code
# the process had loaded under the edited code's keys, for every later run to load
_CODE_DIGEST = _read_code_digest()


@functools.cache
def _environment() -> str:
    import jaxlib
    import mujoco

    dev = jax.devices()[0]
    return repr(
        (
            jax.__version__,
            jaxlib.__version__,
            mujoco.__version__,
            sys.version_info[:2],
            jax.default_backend(),
            dev.device_kind,
        )
    )

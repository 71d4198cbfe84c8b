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
off. Not $XLA_FLAGS: they act on XLA's compile of the program, not on the traced program. A
changed source file makes new keys; stale files are never read again (delete the folder to
reclaim the space). A file that cannot be read is traced again and written anew.

On CPU the compiled program is kept here too, once for every device of a process. jax's
persistent cache keys an executable by its device assignment and by $XLA_FLAGS, the host device
count among them: so each device of a process compiled the same program again (side by side,
each compile's memory on top of the others': 16.7 GB for the Berkeley Humanoid's two), and a
run under another device count compiled everything again. Here one device compiles a program,
its executable is stored (`<key>.<machine>.xla`, the machine being the CPU's features and the
other XLA flags) and every other device and later run loads those bytes onto its own device
(jax.experimental.serialize_executable with the device assignment replaced; jax 0.10.2 is
pinned): the same executable, so the same arithmetic on every device by construction.
Not in a multi-process run (jax.distributed), which keeps jax's own cache: there a process
that loaded an executable another process had compiled crashed in its first step (SIGSEGV), and
with each process keeping its own, XLA's CPU runtime failed to find a fused kernel's function
in the loaded code ("Function broadcast_multiply_fusion not found"). Elsewhere (GPU) jax's
cache serves every device already, and the programs run through jax.jit as before.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io as _bytes_io
import os
import pickle
import sys
import threading
import warnings
import weakref
import zlib
from pathlib import Path

import jax
import numpy as np

from jaxwalk import io

# what this process did: {"traced": n, "loaded": n}, for the tests and the progress log
counts = {"traced": 0, "loaded": 0}
# and with the CPU executables: compiled here, or loaded from the store (once per device)
executables = {"compiled": 0, "loaded": 0}
_calls: dict[str, _Program] = {}  # key -> the deserialised program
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
    return jax.tree.unflatten(entry.out_tree, entry(leaves))


class _Program:
    """A deserialised traced program: called through jax.jit, or on CPU through one executable
    per device, all of them the bytes one device compiled (see the module's docstring)."""

    def __init__(self, key, exported, out_tree):
        self.key, self.exported, self.out_tree = key, exported, out_tree
        self.jitted = jax.jit(exported.call)
        self.on: dict = {}  # device -> its loaded executable (CPU)
        self.blob: bytes | None = None  # the executable, serialised and compressed
        self.lock = threading.Lock()  # one compile per program; the devices load side by side

    def __call__(self, leaves):
        if (
            jax.default_backend() != "cpu"
            or jax.process_count() > 1
            or any(isinstance(x, jax.core.Tracer) for x in leaves)
        ):
            return self.jitted(*leaves)
        device = _device_of(leaves)
        if device is None:  # spread over devices: jax's own placement
            return self.jitted(*leaves)
        run = self.on.get(device) or self._load(device)
        avals = self.exported.in_avals
        return run(*(_on(x, a.dtype, device) for x, a in zip(leaves, avals)))

    def _load(self, device):
        where = folder()
        path = where / f"{self.key}.{_machine()}.xla" if where is not None else None
        with self.lock:
            if device in self.on:
                return self.on[device]
            if self.blob is None and path is not None and path.exists():
                self.blob = path.read_bytes()
            if self.blob is None:  # the first device anywhere: compile
                specs = [
                    jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=_single(device))
                    for a in self.exported.in_avals
                ]
                # not into jax's cache as well: the store below is what every later run reads
                with _jax_cache(False):
                    compiled = self.jitted.lower(*specs).compile()
                executables["compiled"] += 1
                self.blob = zlib.compress(pickle.dumps(serialize(compiled)), 1)
                if path is not None:
                    _write(path, self.blob)
                self.on[device] = compiled
                return compiled
            blob = self.blob
        try:
            compiled = relocated(blob, device)
        except Exception as e:  # a truncated or foreign file: compile it anew
            warnings.warn(f"{path}: unreadable executable ({e}); compiling it again", stacklevel=4)
            with self.lock:
                self.blob = None
                if path is not None:
                    path.unlink(missing_ok=True)
            return self._load(device)
        with self.lock:
            executables["loaded"] += 1
            return self.on.setdefault(device, compiled)


def serialize(compiled) -> tuple:
    """A compiled single-device executable as (payload, in_tree, out_tree), loadable onto any
    device of a CPU client by `relocated`."""
    from jax.experimental import serialize_executable

    return serialize_executable.serialize(compiled)


def relocated(blob: bytes, device):
    """The executable `serialize`d (compressed) on one device, loaded onto `device`: XLA's CPU
    code does not depend on which device runs it, only the device assignment the executable was
    built with names one, so it is replaced by this device's."""
    from jax._src import compiler
    from jax._src.lib import _jax
    from jax.experimental import serialize_executable

    payload, in_tree, out_tree = pickle.loads(zlib.decompress(blob))
    options = compiler.get_compile_options(1, 1, np.array([[device.id]]), backend=device.client)

    class Unpickler(serialize_executable._JaxPjrtUnpickler):
        def persistent_load(self, pid):
            if pid[0] == "device":  # the shardings of the arguments and results
                return device
            if pid[0] == "exec":
                return self.backend.deserialize_executable(
                    pid[1], executable_devices=_jax.DeviceList((device,)), compile_options=options
                )
            return super().persistent_load(pid)

    unloaded, args_info, no_kwargs = Unpickler(
        _bytes_io.BytesIO(payload), device.client, [device]
    ).load()
    return jax.stages.Compiled(
        unloaded.load(), [], in_tree.unflatten(args_info), out_tree, no_kwargs=no_kwargs
    )


def _device_of(leaves):
    """The one device a call on these leaves runs on, as jax.jit places it: that of its
    committed arrays, else the default device; None where they span several."""
    found = {d for x in leaves if isinstance(x, jax.Array) and x.committed for d in x.devices()}
    if len(found) > 1:
        return None
    if found:
        return found.pop()
    default = jax.config.jax_default_device
    if isinstance(default, jax.Device):
        return default
    return jax.local_devices(backend=default)[0]


def _on(x, dtype, device):
    """An argument as the executable takes it: an array of its dtype on its device."""
    if isinstance(x, jax.Array) and x.committed and x.dtype == dtype:
        return x
    if not isinstance(x, jax.Array):
        x = np.asarray(x, dtype)
    return jax.device_put(x, device)


def _single(device):
    return jax.sharding.SingleDeviceSharding(device)


def _jax_cache(on: bool):
    from jax._src import config

    return config.enable_compilation_cache(on)  # thread-local, like every jax State


@functools.cache
def _machine() -> str:
    """What a CPU executable's code depends on beyond its program: XLA's target (the CPU's
    features, jaxlib's platform) and the XLA flags, less the host device count."""
    flags = sorted(
        f
        for f in os.environ.get("XLA_FLAGS", "").split()
        if not f.startswith("--xla_force_host_platform_device_count")
    )
    try:
        cpu = next(
            line
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("flags")
        )
    except (OSError, StopIteration):
        import platform

        cpu = platform.processor() or platform.machine()
    dev = jax.local_devices()[0]
    h = hashlib.sha256(repr((flags, cpu, dev.client.platform_version)).encode())
    return h.hexdigest()[:16]


def _load_or_trace(key, fun, tree, leaves, static):
    where = folder()
    path = where / f"{key}.jaxexport" if where is not None else None
    if path is not None and path.exists():
        try:
            blob = pickle.loads(path.read_bytes())
            exported = jax.export.deserialize(blob["program"])
            counts["loaded"] += 1
            return _Program(key, exported, blob["out_tree"])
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
    return _Program(key, jax.export.deserialize(blob["program"]), out_tree[0])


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

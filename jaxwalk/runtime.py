"""Process-wide JAX settings, in one place: the XLA flags the pipeline needs and the persistent
compilation cache. The command line, the tests and users' scripts all call `setup_jax` (or at
least `set_xla_flags`) before jax is imported; this module itself does not import jax until
`setup_jax` runs.

XLA's newer CPU fusion emitters take minutes to compile the reverse pass of the unrolled
Newton-Euler tree and run it ~50 times slower; the classic emitters handle it well.

On a CPU the search runs a device's lanes one after the other, each lane's program mostly on
one thread, so one device leaves most of a machine's cores idle. `setup_jax` therefore splits
the CPU into one XLA device per core (`--xla_force_host_platform_device_count`), up to
MAX_HOST_DEVICES and to what the memory holds (`host_device_count`), unless $XLA_FLAGS sets
that count already or $JAXWALK_HOST_DEVICES says how many (1: one device, as jax's default).
A start's result does not depend on the device it runs on or on how many there are
(`search.run_pool`), so this changes the time, not the numbers.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

XLA_FLAGS = "--xla_cpu_use_fusion_emitters=false"
_FLAG = "xla_cpu_use_fusion_emitters"
DEVICES_ENV = "JAXWALK_HOST_DEVICES"
_COUNT_FLAG = "xla_force_host_platform_device_count"
# Every device loads its own copy of the search's executables, in seconds and in memory: on the
# paper layout a second device raised a search's peak RSS from 3.7 to 5.6 GB (programs loaded
# from the cache; a first run compiles on top of that). So the default count is at most
# MAX_HOST_DEVICES and as many as the available memory holds at DEVICE_GB each beyond BASE_GB.
MAX_HOST_DEVICES = 8
BASE_GB, DEVICE_GB = 6.0, 2.5


def set_xla_flags() -> None:
    """Add jaxwalk's XLA flags to $XLA_FLAGS, keeping the user's own (read when jax starts)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + XLA_FLAGS).strip()


def usable_cores() -> int:
    """The cores this process may run on (its affinity: a container's or taskset's share)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def available_memory() -> int | None:
    """The host's MemAvailable in bytes (Linux), None where it cannot be read."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def host_device_count(environ=os.environ) -> int | None:
    """How many CPU devices jaxwalk asks XLA for: $JAXWALK_HOST_DEVICES, or the usable cores up
    to MAX_HOST_DEVICES and to what the available memory holds (BASE_GB, then DEVICE_GB per
    device); None where $XLA_FLAGS sets the count itself (the user's is kept)."""
    if _COUNT_FLAG in environ.get("XLA_FLAGS", ""):
        return None
    value = environ.get(DEVICES_ENV, "").strip()
    if not value:
        free = available_memory()
        fit = MAX_HOST_DEVICES if free is None else 1 + int((free / 2**30 - BASE_GB) // DEVICE_GB)
        return max(1, min(usable_cores(), MAX_HOST_DEVICES, fit))
    try:
        count = int(value)
    except ValueError:
        count = 0
    if count < 1:
        from jaxwalk.io import InputError

        raise InputError(f"${DEVICES_ENV}: expected a whole number of devices >= 1, got {value!r}")
    return count


def set_host_devices() -> None:
    """Add the CPU device count (`host_device_count`) to $XLA_FLAGS, read when jax starts."""
    count = host_device_count()
    if count is not None and count > 1:
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --{_COUNT_FLAG}={count}".strip()


def setup_jax(x64: bool = False) -> None:
    """XLA flags (jaxwalk's, and one CPU device per core: `set_host_devices`), float64 switch
    and the persistent compilation cache ($JAXWALK_CACHE, default ~/.cache/jaxwalk/xla). Call
    before using jax."""
    set_xla_flags()
    set_host_devices()
    import jax

    cache = os.environ.get("JAXWALK_CACHE", str(Path.home() / ".cache" / "jaxwalk" / "xla"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    if x64:
        jax.config.update("jax_enable_x64", True)


_warned = False


def check_flags() -> None:
    """Warn once per process when jaxwalk's XLA flags were not set before jax started."""
    global _warned
    if not _warned and _FLAG not in os.environ.get("XLA_FLAGS", ""):
        _warned = True
        warnings.warn(
            f"XLA_FLAGS lacks {XLA_FLAGS}: the dynamics' reverse pass may take minutes to "
            "compile and run ~50x slower; call jaxwalk.runtime.setup_jax() before using jax",
            RuntimeWarning,
            stacklevel=3,
        )


def start_processes(coordinator=None, num_processes=None, process_id=None) -> None:
    """Join a run of several processes on JAX's own runtime (`jax.distributed`), before
    anything else touches jax's devices. With no arguments, `jax.distributed.initialize` reads
    the cluster's environment itself (SLURM, Open MPI, ...); otherwise every process gives the
    same coordinator ``HOST:PORT`` and count and its own id, 0 ... num_processes - 1."""
    import jax

    jax.distributed.initialize(
        coordinator_address=coordinator, num_processes=num_processes, process_id=process_id
    )


class Hosts:
    """The processes of this run as one of them sees them (one, unless `start_processes` joined
    several): which one it is, and the two exchanges the sweep needs between them. Every
    process must make the same exchanges in the same order (they are collectives)."""

    def __init__(self):
        import jax

        self.count, self.index = jax.process_count(), jax.process_index()
        self.main = self.index == 0  # the process that reads and writes the files

    def gather(self, tree):
        """Each leaf stacked over the processes: (count, ...), process i's at [i]."""
        import jax
        import numpy as np

        if self.count == 1:
            return jax.tree.map(lambda a: np.asarray(a)[None], tree)
        from jax.experimental import multihost_utils

        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree))

    def share(self, tree):
        """The main process's tree on every process (the others pass one of the same shapes)."""
        import jax
        import numpy as np

        if self.count == 1:
            return tree
        from jax.experimental import multihost_utils

        return jax.tree.map(np.asarray, multihost_utils.broadcast_one_to_all(tree))

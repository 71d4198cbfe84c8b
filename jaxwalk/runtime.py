"""Process-wide JAX settings, in one place: the XLA flags the pipeline needs and the persistent
compilation cache. The command line, the tests and users' scripts all call `setup_jax` (or at
least `set_xla_flags`) before jax is imported; this module itself does not import jax until
`setup_jax` runs.

XLA's newer CPU fusion emitters take minutes to compile the reverse pass of the unrolled
Newton-Euler tree and run it ~50 times slower; the classic emitters handle it well.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

XLA_FLAGS = "--xla_cpu_use_fusion_emitters=false"
_FLAG = "xla_cpu_use_fusion_emitters"


def set_xla_flags() -> None:
    """Add jaxwalk's XLA flags to $XLA_FLAGS, keeping the user's own (read when jax starts)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + XLA_FLAGS).strip()


def setup_jax(x64: bool = False) -> None:
    """XLA flags, float64 switch and the persistent compilation cache ($JAXWALK_CACHE, default
    ~/.cache/jaxwalk/xla). Call before using jax."""
    set_xla_flags()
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

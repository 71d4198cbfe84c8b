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

"""How phrikit asks XLA:CPU to compile its simulation loops (internal).

Two measured fixes for the same problem: a step of the closed loop is a few
hundred flops, so on a CPU it costs what XLA's code layout costs, not what
the math costs (benchmarks/README.md, "Where the time goes"). Neither changes
a result: the states agree bit for bit, except that ``-0.0`` may come out as
``0.0``.

- :func:`configure_small_loops` (called once, from ``phrikit/__init__``, before JAX is imported)
  raises XLA:CPU's ``xla_cpu_small_while_loop_byte_threshold``. XLA then
  compiles a whole ``lax.scan`` into one native function instead of
  dispatching each fused kernel of each step from its runtime, which is most
  of the cost of a 20,000-step run. The option can only be given through
  ``XLA_FLAGS`` before JAX creates its CPU client, so it is process-wide,
  like ``jax_enable_x64``; it changes how while loops are compiled, never
  what they compute. It is skipped (and phrikit is only slower) when the
  client already exists, when ``XLA_FLAGS`` already sets
  ``xla_backend_extra_options``, or when ``PHRIKIT_XLA_DEFAULTS=1``.
- :func:`materialize` makes XLA compute a value once per evaluation. XLA
  fuses cheap element-wise producers (``sin`` and ``cos`` count as cheap)
  into every consumer element, so a reference used by the 18 weight
  derivatives of ARINNSE had its trigonometry evaluated 18 times per stage.

It also holds :func:`enable_compilation_cache`, the one place that switches JAX's
persistent compilation cache on (for the CLI's commands and for sweep workers).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
# Bytes one loop iteration may touch and still be compiled as one function.
# XLA's default (1 KiB) excludes any closed loop with a recorded trajectory.
# Measured: single runs (200-node networks included) fall below 1 MiB and run
# about 2x faster; a batch chunk of thousands of runs stays above it, where
# XLA's runtime is faster (it splits the wide kernels across threads).
SMALL_LOOP_BYTES = 1 << 20


def _backend_started() -> bool:
    if "jax" not in sys.modules:  # no JAX, no client (and importing JAX here would cost phrikit's start-up)
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # private API moved: assume the worst
        return True


def configure_small_loops() -> bool:
    """Add the small-loop option to ``XLA_FLAGS`` if it can still take effect; True if added."""
    flags = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("PHRIKIT_XLA_DEFAULTS") == "1" or "xla_backend_extra_options" in flags or _backend_started():
        return False
    os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={SMALL_LOOP_OPTION}={SMALL_LOOP_BYTES}".strip()
    return True


def materialize(tree):
    """``tree`` unchanged in value, but computed once by XLA instead of once per consumer element.

    A reduction is never fused into its consumers, so summing the leaves,
    raveled into one vector, with zeros over a new axis of length 2 stores
    them (``x + 0 == x`` exactly). One reduction for the whole tree, not one
    per leaf: leaves that share a computation (the sine and cosine of one
    angle) would otherwise each recompute it in their own kernel.
    """
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    flat, unravel = ravel_pytree(tree)
    if flat.size == 0:
        return tree
    return unravel(jnp.sum(jnp.stack([flat, jnp.zeros_like(flat)]), axis=0))


def enable_compilation_cache(path: str | Path) -> Path | None:
    """Switch JAX's persistent compilation cache on in folder ``path``, small programs included.

    Returns the folder, or None when it cannot be made (an unwritable cache only costs speed).
    """
    import jax

    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache every program: the defaults skip those compiled in under 1 s, which is most of ours.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return path

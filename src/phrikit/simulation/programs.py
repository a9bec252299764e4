"""Compiled programs on flat vectors, made once per structure: phrikit's one compiled-program cache.

Three callers step a compiled program from a Python loop, one period or one
frame a call: the real-time loop beside an arm
(:meth:`phrikit.RealtimeLoop.compile`), the MuJoCo host plant (one period
between two MuJoCo integrations) and the sandbox (one frame of ticks). A call
through ``jax.jit`` on pytrees spends about 0.1-0.5 ms flattening and
dispatching; a call of an ahead-of-time compiled program on a few flat
float64 vectors, tens of microseconds. So each of them ravels its pytrees
into vectors, calls the compiled program on the vectors and unpacks one
packed output vector. :class:`FlatProgram` is that mechanism, and
:func:`program` the one cache of them: a program is compiled once per
*structure* (tree layout, leaf shapes and dtypes, the values of the non-array
leaves, which are constants of the program) and shared by every caller with
the same structure, thread-safely (the sandbox compiles in worker threads).

What a caller may touch: :func:`program` and the :class:`FlatProgram` it
returns. Arguments given as ``dynamic`` enter the compiled program as
vectors (a second run with other gains or another seed reuses it);
``constant`` arguments are baked into it (XLA folds them: the real-time tick
does this, since its latency budget is a few tens of microseconds) and are
part of the key by value.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

__all__ = ["CACHE_SIZE", "FlatProgram", "clear", "program", "structure"]

#: Programs kept (least recently used dropped first): about 30 loop structures a process, each 1-20 MB.
CACHE_SIZE = 32


def structure(tree) -> Any:
    """A hashable key of ``tree``'s structure: layout, leaf shapes and dtypes, non-array leaves by value.

    ``None`` when a non-array leaf cannot be hashed (the caller then compiles
    for itself, uncached).
    """
    leaves, treedef = jax.tree.flatten(tree)
    key = (treedef, tuple((np.shape(a), str(a.dtype)) if eqx.is_array(a) else ("value", a) for a in leaves))
    try:
        hash(key)
    except TypeError:
        return None
    return key


def _values(tree) -> Any:
    """A hashable key of ``tree`` by value: its structure and a digest of its array bytes."""
    key = structure(tree)
    if key is None:
        return None
    digest = hashlib.blake2b(digest_size=16)
    for leaf in jax.tree.leaves(tree):
        if eqx.is_array(leaf):
            digest.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return key, digest.hexdigest()


class FlatProgram:
    """``fn(*dynamic, *constant)`` compiled on the raveled array leaves of ``dynamic``.

    ``program(*vectors) -> out`` calls the compiled program with one float
    vector per dynamic argument (:meth:`vector` makes them) and returns the
    packed output, a NumPy float64 vector of every output leaf raveled in
    order (integers and booleans as floats); :meth:`unpack` turns it back
    into ``fn``'s output tree. ``templates`` are the vectors of the example
    arguments it was made for. The program compiles on first use
    (:meth:`compile`, once even when two threads ask at once).
    """

    def __init__(self, fn: Callable, dynamic: tuple, constant: tuple = ()):
        parts = [eqx.partition(tree, eqx.is_array) for tree in dynamic]
        flats = [ravel_pytree(arrays) for arrays, _ in parts]
        self._unravel = [unravel for _, unravel in flats]
        self._static = [static for _, static in parts]
        self.templates = tuple(np.asarray(flat) for flat, _ in flats)
        self._examples = (fn, dynamic, constant)
        self._layout = None

        def packed(*vectors):
            parts = zip(self._unravel, self._static, vectors, strict=True)
            trees = [eqx.combine(unravel(x), static) for unravel, static, x in parts]
            out = jax.tree.leaves(fn(*trees, *constant))
            return jnp.concatenate([jnp.ravel(leaf).astype(jnp.float64) for leaf in out]) if out else jnp.zeros(0)

        self._packed = packed
        self.compiled = None
        self._lock = threading.Lock()

    def compile(self) -> FlatProgram:
        """Compile now (the first call would); returns ``self``."""
        with self._lock:
            if self.compiled is None:
                self.compiled = jax.jit(self._packed).lower(*self.templates).compile()
        return self

    @staticmethod
    def vector(tree) -> np.ndarray:
        """A dynamic argument ``tree`` as the float vector the program takes."""
        return np.asarray(ravel_pytree(eqx.filter(tree, eqx.is_array))[0])

    def unravel(self, i: int, x):
        """The ``i``-th dynamic argument's tree held in the vector ``x``."""
        return eqx.combine(self._unravel[i](jnp.asarray(x)), self._static[i])

    def __call__(self, *vectors) -> np.ndarray:
        if self.compiled is None:
            self.compile()
        return np.asarray(self.compiled(*vectors))

    @property
    def output(self):
        """``fn``'s output tree as ``jax.ShapeDtypeStruct`` leaves (traced once, on first use)."""
        if self._layout is None:
            fn, dynamic, constant = self._examples
            self._layout = eqx.filter_eval_shape(fn, *dynamic, *constant)
        return self._layout

    def unpack(self, out: np.ndarray):
        """``fn``'s output tree from the packed vector ``out`` (NumPy views, each leaf in its own dtype)."""
        leaves, treedef = jax.tree.flatten(self.output)
        parts, a = [], 0
        for leaf in leaves:
            b = a + int(np.prod(leaf.shape))
            parts.append(out[a:b].reshape(leaf.shape).astype(leaf.dtype, copy=False))
            a = b
        return jax.tree.unflatten(treedef, parts)

    def cost(self) -> dict[str, float]:
        """XLA's cost analysis of the compiled program (``"flops"`` and the rest)."""
        cost = self.compile().compiled.cost_analysis()
        return dict(cost[0] if isinstance(cost, list | tuple) else cost)


_cache: OrderedDict[Any, FlatProgram] = OrderedDict()
_cache_lock = threading.Lock()


def program(name: str, fn: Callable, dynamic: tuple, constant: tuple = ()) -> FlatProgram:
    """The :class:`FlatProgram` of ``fn`` for ``dynamic``'s structure and ``constant``'s values, made once.

    ``name`` names ``fn`` in the key (two callers' functions never share a
    program). A tree with an unhashable static leaf gets a fresh, uncached program.
    """
    key = (name, tuple(structure(t) for t in dynamic), tuple(_values(c) for c in constant))
    if any(k is None for k in key[1] + key[2]):
        return FlatProgram(fn, dynamic, constant)
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return hit
        made = _cache[key] = FlatProgram(fn, dynamic, constant)
        while len(_cache) > CACHE_SIZE:
            _cache.popitem(last=False)
        return made


def clear() -> None:
    """Drop every cached program (their memory is freed when no caller holds them)."""
    with _cache_lock:
        _cache.clear()

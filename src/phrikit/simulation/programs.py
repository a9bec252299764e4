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

**Programs kept across processes** (:func:`stored_call`, used by
:func:`phrikit.simulate`). With JAX's persistent compilation cache on (the
CLI's commands), a new process still traces and lowers every simulator
before the cache can serve its executable: about 0.3 s a program, most of a
warm ``phrikit run`` (benchmarks/README.md, "Fifth stage"). So the traced
program is also kept, as a ``jax.export`` artefact, in the cache folder's
``phrikit-programs`` subfolder, keyed by the structure of its arguments; a
later process deserializes it and JAX compiles (or reads from its cache) that
program without tracing phrikit's code. The key holds everything a trace
depends on: each tree node's module and class with its static fields' repr,
every leaf's shape, dtype and weak type, the static arguments, phrikit's own
source (a digest of every ``.py`` file of the package), the versions of
JAX, jaxlib, equinox and NumPy, and the configuration flags that change a
trace. Only trees made of phrikit's own classes are kept (a user's class may
call code that the digest does not cover), and a static field whose repr is
not its value (an object's address, NumPy's ``...``) keeps a program out of
the store: such a run traces as before. The output's tree structure is
stored beside the program, as a tree of zeros, with :mod:`pickle`: the folder
is the user's own cache, trusted as the compilation cache is. A program
without custom calls is lowered without JAX's LAPACK initialization, which
would import SciPy for nothing (:func:`_lowered`).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

__all__ = ["CACHE_SIZE", "STORE_FOLDER", "FlatProgram", "clear", "program", "stored_call", "structure"]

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
    """Drop every cached program, the stored ones loaded in this process too (their memory is freed when no
    caller holds them; the store's files stay)."""
    with _cache_lock:
        _cache.clear()
        _loaded.clear()


# --- programs kept across processes ---------------------------------------------------

#: The subfolder of JAX's persistent compilation cache that holds the exported programs.
STORE_FOLDER = "phrikit-programs"
# jax.config flags that change what a trace produces (the rest change compilation, which the persistent
# compilation cache keys itself).
_TRACE_FLAGS = ("jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_rank_promotion", "jax_default_prng_impl")

_loaded: OrderedDict[str, tuple[Callable, Any]] = OrderedDict()
_unstorable: set[str] = set()
_environment: list[str] = []


def _store() -> Path | None:
    """The store's folder, when JAX's persistent compilation cache is on (else None: nothing is kept)."""
    if not jax.config.jax_enable_compilation_cache or not jax.config.jax_compilation_cache_dir:
        return None
    return Path(jax.config.jax_compilation_cache_dir) / STORE_FOLDER


def _environment_digest() -> str:
    """phrikit's source (every ``.py`` file of the package), the libraries' versions, the trace flags; once."""
    if not _environment:
        import equinox
        import jaxlib

        digest = hashlib.blake2b(digest_size=20)
        package = Path(__file__).resolve().parents[1]
        for path in sorted(package.rglob("*.py")):
            digest.update(str(path.relative_to(package)).encode())
            digest.update(path.read_bytes())
        versions = (sys.version, jax.__version__, jaxlib.__version__, equinox.__version__, np.__version__)
        digest.update(repr(versions).encode())
        digest.update(repr([getattr(jax.config, flag, None) for flag in _TRACE_FLAGS]).encode())
        _environment.append(digest.hexdigest())
    return _environment[0]


def _node_text(treedef) -> str | None:
    """``treedef`` written out, each node as its module, class and static data; None where that is not its value."""
    data = treedef.node_data()
    if data is None:  # a leaf
        return "*"
    kind, aux = data
    module = getattr(kind, "__module__", "")
    if not (module.startswith("phrikit.") or kind in (tuple, list, dict, type(None))):
        return None  # a user's class: its code is outside the source digest
    aux_text = repr(aux)
    if " at 0x" in aux_text or "..." in aux_text:
        return None
    children = [_node_text(child) for child in treedef.children()]
    if any(c is None for c in children):
        return None
    return f"{module}.{kind.__qualname__}[{aux_text}]({', '.join(children)})"


def _key_impl(leaf) -> str | None:
    """The PRNG implementation of a key-array leaf (a digital loop's ``key``), else None."""
    if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.extended):
        return str(jax.random.key_impl(leaf))
    return None


def _stored_key(name: str, treedef, leaves: list, impls: list, static: dict) -> str | None:
    tree = _node_text(treedef)
    if tree is None:
        return None
    avals = []
    for leaf, impl in zip(leaves, impls, strict=True):
        if not isinstance(leaf, jax.Array | np.ndarray | np.generic) or isinstance(leaf, jax.core.Tracer):
            return None  # a Python scalar (its weak type), or inside a transformation: traced as before
        avals.append((np.shape(leaf), str(leaf.dtype), bool(getattr(leaf, "weak_type", False)), impl))
    digest = hashlib.blake2b(digest_size=20)
    for part in (_environment_digest(), name, tree, repr(avals), repr(sorted(static.items()))):
        digest.update(part.encode())
        digest.update(b"\0")
    return digest.hexdigest()


def _export(fn: Callable, treedef, arrays: list, impls: list, static: dict) -> tuple[bytes, Any, bool]:
    """``fn`` traced on ``arrays`` (PRNG keys as their data), as serialized ``jax.export`` bytes, its
    output's tree structure, and whether it makes any custom call (LAPACK's among them, which XLA:CPU
    resolves through SciPy's LAPACK once JAX has initialized it)."""
    out_tree: list = []

    def flat(*values):
        values = [v if impl is None else jax.random.wrap_key_data(v, impl=impl)
                  for v, impl in zip(values, impls, strict=True)]
        out_leaves, structure = jax.tree.flatten(fn(*jax.tree.unflatten(treedef, values), **static))
        out_tree.append(structure)
        return out_leaves

    exported = jax.export.export(jax.jit(flat))(*arrays)
    return bytes(exported.serialize()), out_tree[0], "custom_call" in exported.mlir_module()


def _template(structure) -> Any:
    """A tree of ``structure`` with 0 as every leaf: what is pickled (a pickled treedef would carry copies
    of equinox's field sentinels, which its unflatten does not recognise); :func:`jax.tree.structure` of it
    unpickled is ``structure`` again."""
    return jax.tree.unflatten(structure, [0] * structure.num_leaves)


_lowering_lock = threading.Lock()


def _lowered(call: Callable, arrays: list, custom_calls: bool):
    """``call`` (an exported program's ``call``, jitted) lowered for ``arrays``, and compiled.

    Lowering ``jax.export``'s call initializes JAX's LAPACK kernels on CPU, whether the program uses
    them or not, and that imports ``scipy.linalg`` (about 0.3 s of a process, and with the runs'
    threads waiting on the import, 0.3-0.5 s of a warm ``phrikit run``: benchmarks/README.md). A
    program without a custom call (every simulator of the two-link arm) needs none of it, so its
    lowering skips that step; one with any (LAPACK's solves of an arm's mass matrix) lowers as JAX has
    it: a LAPACK call left uninitialized would crash the process, not fail. The lock keeps a skipping
    lowering from overlapping a needing one.
    """
    from jax._src.export import _export as export_internals  # the step skipped; absent in another JAX: no skip

    ensure = getattr(export_internals, "_ensure_backends_initialized", None)
    with _lowering_lock:
        if custom_calls or ensure is None:
            lowered = call.lower(*arrays)
        else:
            export_internals._ensure_backends_initialized = lambda platforms: None
            try:
                lowered = call.lower(*arrays)
            finally:
                export_internals._ensure_backends_initialized = ensure
    return lowered.compile()


def _write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.partial")
    partial.write_bytes(data)
    os.replace(partial, path)


def stored_call(name: str, fn: Callable, dynamic: tuple, static: dict) -> Any | None:
    """``fn(*dynamic, **static)`` through the program stored for its structure, or None when none can be kept.

    ``dynamic`` are the traced arguments (pytrees of arrays), ``static`` the
    hashable ones that shape the program. The first call of a structure, in
    any process sharing the cache folder, traces ``fn`` and writes the
    program; every later one deserializes it (once a process) and calls it, so
    ``fn`` is not traced again. The result is the same, bit for bit, as
    ``jax.jit(fn, static_argnames=...)``'s (tests/test_programs.py). None (the
    caller then traces as before) when the persistent compilation cache is
    off, when the trees are not phrikit's own, or when ``jax.export`` cannot
    take the program (its error is the caller's to raise, by tracing).
    """
    folder = _store()
    if folder is None:
        return None
    leaves, treedef = jax.tree.flatten(dynamic)
    try:
        impls = [_key_impl(leaf) for leaf in leaves]
    except TypeError:  # an extended dtype that is not a PRNG key
        return None
    key = _stored_key(name, treedef, leaves, impls, static)
    if key is None or key in _unstorable:
        return None
    arrays = [leaf if impl is None else jax.random.key_data(leaf) for leaf, impl in zip(leaves, impls, strict=True)]
    with _cache_lock:
        hit = _loaded.get(key)
        if hit is not None:
            _loaded.move_to_end(key)
    if hit is None:
        path = folder / f"{key}.exported"
        try:
            data, template, custom_calls = pickle.loads(path.read_bytes())
            exported, out_tree = jax.export.deserialize(bytearray(data)), jax.tree.structure(template)
        except Exception:  # none yet, or unreadable (another version's, cut short): made again
            exported = None
        if exported is None:
            try:
                data, out_tree, custom_calls = _export(fn, treedef, arrays, impls, static)
                exported = jax.export.deserialize(bytearray(data))
            except Exception:  # not exportable (or fn's own error): the caller traces and reports it
                _unstorable.add(key)
                return None
            try:
                _write(path, pickle.dumps((data, _template(out_tree), custom_calls), protocol=pickle.HIGHEST_PROTOCOL))
            except OSError:  # an unwritable cache only costs speed
                pass

        def stored(*values, exported=exported):
            return exported.call(*values)

        stored.__name__ = stored.__qualname__ = f"stored_{name}"  # names its entry in the compilation cache
        hit = (_lowered(jax.jit(stored), arrays, custom_calls), out_tree)
        with _cache_lock:
            _loaded[key] = hit
            while len(_loaded) > CACHE_SIZE:
                _loaded.popitem(last=False)
    call, out_tree = hit
    return jax.tree.unflatten(out_tree, call(*arrays))

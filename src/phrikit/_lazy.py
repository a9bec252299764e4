"""Package attributes imported on first use (PEP 562), for packages whose names must not import JAX early (internal).

``phrikit`` and ``phrikit.experiments`` export names from modules that import
JAX; importing them on first access keeps ``phrikit --help`` and the figure
workers free of it (benchmarks/README.md, start-up). One mechanism, used by both.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable


def lazy_attributes(package: str, exports: dict[str, str], namespace: dict) -> tuple[Callable, Callable]:
    """The ``__getattr__`` and ``__dir__`` of package ``package`` whose globals are ``namespace``.

    A name of ``exports`` (name -> the module defining it) is imported on first access
    and stored in ``namespace``, so later reads do not come back here; any other name
    that is a submodule of ``package`` is imported as such.
    """

    def __getattr__(name: str):
        if name in exports:
            value = getattr(importlib.import_module(exports[name]), name)
            namespace[name] = value
            return value
        if not name.startswith("__") and importlib.util.find_spec(f"{package}.{name}") is not None:
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted({*namespace, *exports})

    return __getattr__, __dir__

"""Reading YAML files and turning pydantic errors into one line: shared by experiment and sweep files.

:class:`Loader` is PyYAML's safe loader with two fixes: YAML 1.1 reads
``1e-3`` (no dot) as a string, this reads the float a person means, and a
key written twice in one mapping raises :class:`DuplicateKeyError` instead
of keeping the last one silently. :func:`explain` turns one pydantic error
into ``(key path, value, what is allowed)``, the parts of a
:class:`~phrikit.errors.ParameterError`, with "did you mean" for a typo;
:func:`field_problem` is how a model's own cross-field check names its key.
"""

from __future__ import annotations

import difflib
import re
import types
import typing
from collections.abc import Mapping
from typing import Annotated, Any

import annotated_types
import yaml
from pydantic import BaseModel, Field
from pydantic_core import PydanticCustomError

__all__ = ["DuplicateKeyError", "Loader", "explain", "field_problem"]

_FLOAT = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.VERBOSE,
)


class DuplicateKeyError(Exception):
    """A mapping names one key twice: ``key`` and the 1-based ``line`` of the second."""

    def __init__(self, key: Any, line: int):
        self.key, self.line = key, line


class Loader(yaml.SafeLoader):
    """Safe loader that reads ``1e-3`` as a float and refuses duplicate keys."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if key in seen:
                raise DuplicateKeyError(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789."))


def field_problem(field: str, value: Any, allowed: str) -> PydanticCustomError:
    """A cross-field check failure that still names one key (see :func:`explain`)."""
    return PydanticCustomError(
        "phrikit_field", "{field} = {value} is invalid: {allowed}",
        {"field": field, "value": value if isinstance(value, str) and value.startswith("<") else repr(value),
         "allowed": allowed},
    )


# --- error messages ----------------------------------------------------------------


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


_MISSING = _Missing()


class _Verbatim:
    """Shows a prepared repr as is (model-validator errors carry the repr already)."""

    def __init__(self, text: str):
        self.text = text

    def __repr__(self) -> str:
        return self.text


def _closest(given: Any, allowed: list[str]) -> str | None:
    """The allowed word closest to ``given``, case ignored (a typo's likely intent), or None."""
    lowered = {str(a).lower(): str(a) for a in allowed}
    close = difflib.get_close_matches(str(given).lower(), list(lowered), n=1)
    return lowered[close[0]] if close else None


def explain(err: Mapping[str, Any], root: type[BaseModel]) -> tuple[str, Any, str]:
    """``(key path, value, what is allowed)`` for one pydantic error."""
    kind, ctx = err["type"], err.get("ctx") or {}
    path, model, field, tail = _walk(root, err["loc"])
    value = err.get("input", _MISSING)
    desc = f" ({field.description})" if field is not None and field.description else ""

    def join(*parts: str) -> str:
        return ".".join(p for p in (path, *parts) if p).replace(".[", "[")

    if kind == "phrikit_field":
        return join(ctx["field"]), _Verbatim(ctx["value"]), ctx["allowed"]
    if kind == "extra_forbidden":
        allowed = list(model.model_fields) if model is not None else []
        close = _closest(err["loc"][-1], allowed)
        hint = f"; did you mean {close!r}?" if close else ""
        return path, value, f"unknown key{hint} (allowed here: {', '.join(allowed)})"
    if kind == "missing":
        return path, _MISSING, f"this key is required{desc}"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        tags = ", ".join(repr(t) for t in _tags(tail))
        if kind == "union_tag_not_found":
            return join("type"), _MISSING, f"a 'type' key is required, one of {tags}"
        close = _closest(ctx.get("tag"), _tags(tail))
        return join("type"), ctx.get("tag"), f"one of {tags}" + (f" (did you mean {close!r}?)" if close else "")
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        keys = ", ".join(tail.model_fields) if isinstance(tail, type) and issubclass(tail, BaseModel) else ""
        return path, value, f"a mapping with the keys {keys}" if keys else "a mapping"
    if kind in ("too_short", "too_long"):
        lo, hi = _lengths(field)
        if lo is not None and lo == hi:
            n = f"exactly {lo}"
        else:
            n = f"at least {lo}" if kind == "too_short" else f"at most {hi}"
        return path, value, f"a list of {n} items{desc}"
    bounds = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}
    if kind in bounds:
        limit = next(iter(ctx.values()))
        return path, value, f"a number {bounds[kind]} {limit:g}{desc}"
    plain = {
        "float_type": "a number",
        "float_parsing": "a number",
        "finite_number": "a finite number (no inf or nan)",
        "int_type": "an integer",
        "int_parsing": "an integer",
        "int_from_float": "an integer (no fractional part)",
        "string_type": "a string",
        "list_type": "a list",
        "bool_type": "true or false",
    }
    if kind in plain:
        return path, value, plain[kind] + desc
    if kind == "literal_error":
        return path, value, f"one of {ctx.get('expected')}"
    if kind == "string_pattern_mismatch":
        return path, value, f"a string matching {ctx.get('pattern')}{desc}"
    if kind == "value_error":
        return path, value, str(ctx.get("error", err["msg"]))
    return path, value, str(err["msg"]) + desc


def _walk(root: type[BaseModel], loc: tuple) -> tuple[str, type[BaseModel] | None, Any, Any]:
    """Follow a pydantic error location through the models.

    Returns the user-facing key path (discriminator tags dropped, list
    indices as ``[i]``), the model that holds the last key, that key's
    ``FieldInfo`` and the annotation the location ends at.
    """
    parts: list[str] = []
    ann: Any = root
    model: type[BaseModel] | None = None
    field = None
    for item in loc:
        ann = _strip(ann)
        if isinstance(item, int):
            parts.append(f"[{item}]")
            ann = typing.get_args(ann)[0] if typing.get_origin(ann) is list else None
            continue
        members = _union_members(ann)
        if members is not None:
            match = [m for m in members if item in _tags(m)]
            if match:  # a discriminator tag: not a key the user wrote
                ann = match[0]
                continue
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            model = ann
            field = ann.model_fields.get(item)
            ann = field.annotation if field is not None else None
        else:
            ann = None
        parts.append(str(item))
    path = ".".join(parts).replace(".[", "[")
    return path, model, field, _strip(ann)


def _strip(ann: Any) -> Any:
    """Drop ``Annotated`` and ``None`` from an annotation."""
    while typing.get_origin(ann) is Annotated:
        ann = typing.get_args(ann)[0]
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        if len(args) == 1:
            return _strip(args[0])
    return ann


def _union_members(ann: Any) -> list | None:
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        return [_strip(a) for a in typing.get_args(ann) if a is not type(None)]
    return None


def _tags(ann: Any) -> list[str]:
    """The ``type`` literals of a model, or of every model in a union."""
    members = _union_members(ann)
    if members is not None:
        return [t for m in members for t in _tags(m)]
    if isinstance(ann, type) and issubclass(ann, BaseModel) and "type" in ann.model_fields:
        return list(typing.get_args(ann.model_fields["type"].annotation))
    return []


def _lengths(field) -> tuple[int | None, int | None]:
    lo = hi = None
    for meta in getattr(field, "metadata", ()):
        if isinstance(meta, annotated_types.MinLen):
            lo = meta.min_length
        if isinstance(meta, annotated_types.MaxLen):
            hi = meta.max_length
    return lo, hi


def tagged_union(names, made: dict, make, tag: str) -> Any:
    """A pydantic union of one model per name, told apart by the field ``tag``.

    ``made`` caches the models by name; ``make(name)`` builds a missing one.
    The experiment schema (tag ``type``) and the sandbox's messages (tag
    ``name``) make their controller unions with it from the controller registry.
    """
    for name in names:
        if name not in made:
            made[name] = make(name)
    members = tuple(made[name] for name in names)
    return Annotated[typing.Union[members], Field(discriminator=tag)]  # noqa: UP007 (a tuple of models)


"""Sweep files: a base experiment, the controllers to compare, factors, a design.

A sweep file (YAML) states a robustness study::

    name: robustness
    base: paper_hri                 # a shipped experiment, or a path (relative to this file)
    controllers: [ARINNSE, {type: RISE, name: RISE, ks: 100.0, beta: 5.8, xi: 100.0, eta: [1.5, 1.5]}]
    set:                            # fixed changes to the base experiment: key path -> value
      simulation.t_final: 10.0
    factors:                        # key path -> exactly one of values / uniform / normal / log_uniform / relative
      robot.b1: {relative: 20}      # +/-20 % around the base value, uniform
      interaction.disturbance.amplitude: {uniform: [0.0, 20.0]}
      controllers[*].ks: {relative: 50}
    design: sobol                   # grid, random, sobol or lhs
    samples: 16384
    seed: 0

A key path names a value of the experiment file (``docs/sweeps.md``):
dotted keys, list items as ``[i]``, a controller by its label
(``controllers[RISE].ks``) or every controller that has the key
(``controllers[*].ks``). A factor sets one number; on a list-valued key it
sets every item to that number, or, for ``relative``, scales every item by
the same factor (the value stored is then the scale).

Every controller sees the same samples (common random numbers): sample
``i`` is a function of the file and ``seed`` only, so comparisons between
controllers are paired. The sweep hash (:attr:`Sweep.hash`) is the SHA-256 of
the canonical JSON of the file and of the resolved base experiment; a store
remembers it and refuses a sweep with another.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import json
import math
import re
import warnings
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from phrikit.errors import ParameterError
from phrikit.experiments.schema import Experiment, ExperimentFileError, read_file, section_component
from phrikit.yamlfile import Loader, explain

__all__ = ["Factor", "Sweep", "SweepFile", "load_sweep", "parse_sweep", "set_path", "split_path", "validate_yaml"]

#: Designs that draw from the unit cube; ``grid`` is the product of listed values.
DESIGNS = ("grid", "random", "sobol", "lhs")
DISTRIBUTIONS = ("values", "uniform", "normal", "log_uniform", "relative")
#: Client memory per sample (tracemalloc, 200,000 samples of 5 factors and 2 controllers): the design's
#: draw peaks at about 31 bytes per factor and sample (the unit-cube points and the factor values, 8 bytes
#: each, and the Sobol or Latin-hypercube engine's work arrays); per controller and sample, the chunks' run
#: indices take about 8 bytes (52 at chunks of 4) and, resuming, the set of finished runs read from the
#: store 184 bytes.
BYTES_PER_FACTOR = 32
BYTES_PER_RUN = 192
#: Sections a factor may not change: the run's length and step shape the compiled program (use ``set:``).
FIXED_SECTIONS = ("name", "title", "description", "simulation")

_Num = Annotated[float, Field(strict=False, allow_inf_nan=False)]


class _SweepModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Factor(_SweepModel):
    """How one key path varies: exactly one of the five forms."""

    values: Annotated[list[_Num], Field(min_length=1, description="listed values")] | None = None
    uniform: Annotated[list[_Num], Field(min_length=2, max_length=2, description="[low, high]")] | None = None
    normal: Annotated[list[_Num], Field(min_length=2, max_length=2, description="[mean, std]")] | None = None
    log_uniform: Annotated[
        list[_Num], Field(min_length=2, max_length=2, description="[low, high], 0 < low < high")
    ] | None = None
    relative: Annotated[float, Field(gt=0, lt=100, description="+/- percent around the base value")] | None = None

    @model_validator(mode="after")
    def _one(self):
        given = [k for k in DISTRIBUTIONS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"exactly one of {', '.join(DISTRIBUTIONS)} (given: {', '.join(given) or 'none'})")
        if self.uniform is not None and not self.uniform[1] > self.uniform[0]:
            raise ValueError(f"uniform: [low, high] with high > low (given {self.uniform})")
        if self.normal is not None and not self.normal[1] > 0:
            raise ValueError(f"normal: [mean, std] with std > 0 (given {self.normal})")
        if self.log_uniform is not None and not 0 < self.log_uniform[0] < self.log_uniform[1]:
            raise ValueError(f"log_uniform: [low, high] with 0 < low < high (given {self.log_uniform})")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in DISTRIBUTIONS if getattr(self, k) is not None)

    def from_unit(self, u: np.ndarray, base: float | None) -> np.ndarray:
        """Values of this factor at points ``u`` in [0, 1) (inverse CDF); ``base`` for ``relative``."""
        from scipy import stats

        u = np.asarray(u, dtype=float)
        if self.values is not None:
            return np.asarray(self.values, dtype=float)[np.minimum((u * len(self.values)).astype(int),
                                                                   len(self.values) - 1)]
        if self.uniform is not None:
            lo, hi = self.uniform
            return lo + (hi - lo) * u
        if self.normal is not None:
            mean, std = self.normal
            return mean + std * stats.norm.ppf(np.clip(u, 1e-12, 1 - 1e-12))
        if self.log_uniform is not None:
            lo, hi = self.log_uniform
            return np.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * u)
        scale = 1 + (self.relative / 100) * (2 * u - 1)
        return scale if base is None else base * scale


class SweepFile(_SweepModel):
    """One sweep file, as written."""

    name: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]*$", description="identifier: lowercase, digits, _")]
    title: str = ""
    description: str = ""
    base: Annotated[str, Field(min_length=1, description="a shipped experiment name or a path to one")]
    controllers: Annotated[
        list[str | dict[str, Any]],
        Field(min_length=1, description="labels of the base experiment's controllers, or controller sections"),
    ] | None = None
    set: dict[str, Any] = Field(default_factory=dict, description="fixed changes: key path -> value")
    factors: Annotated[dict[str, Factor], Field(min_length=1, description="key path -> how it varies")]
    design: Literal["grid", "random", "sobol", "lhs"] = "random"
    samples: Annotated[int, Field(strict=True, ge=1, description="samples per controller")] | None = None
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    chunk: Annotated[int, Field(strict=True, ge=1, le=100_000, description="runs per simulate_batch call")] = 256


# --- key paths ---------------------------------------------------------------------

_TOKEN = re.compile(r"([^.\[\]]+)|\[([^\]]*)\]")


def split_path(path: str) -> list[str | int]:
    """``"controllers[RISE].eta[0]"`` -> ``["controllers", "RISE", "eta", 0]`` (integers for list indices)."""
    parts: list[str | int] = []
    pos = 0
    for m in _TOKEN.finditer(path):
        if m.start() != pos and path[pos:m.start()] != ".":
            raise ValueError(path)
        key, index = m.group(1), m.group(2)
        if key is not None:
            parts.append(key)
        else:
            parts.append(int(index) if index.lstrip("-").isdigit() else index)
        pos = m.end()
    if pos != len(path) or not parts:
        raise ValueError(path)
    return parts


def _controller_index(controllers: list, key: str | int) -> list[int]:
    if key == "*":
        return list(range(len(controllers)))
    if isinstance(key, int):
        return [key] if -len(controllers) <= key < len(controllers) else []
    return [i for i, c in enumerate(controllers) if (c.get("name") or c.get("type")) == key]


def _targets(data: dict, parts: list) -> list[tuple[Any, Any]]:
    """Every ``(container, key)`` the path ``parts`` names in ``data`` (several for ``controllers[*]``)."""
    found = [(None, None, data)]
    for k, part in enumerate(parts):
        nxt = []
        for _, _, node in found:
            if k == 1 and parts[0] == "controllers" and isinstance(node, list):
                for i in _controller_index(node, part):
                    nxt.append((node, i, node[i]))
            elif isinstance(node, dict) and isinstance(part, str) and part in node:
                nxt.append((node, part, node[part]))
            elif isinstance(node, list) and isinstance(part, int) and -len(node) <= part < len(node):
                nxt.append((node, part, node[part]))
        if not nxt:  # (a wildcard keeps the controllers that have the key)
            return []
        found = nxt
    return [(c, key) for c, key, _ in found]


def with_values(base: dict, items) -> dict:
    """A copy of the experiment dict ``base`` with ``items`` (``(path, value, relative)``) set, as :func:`set_path`.

    Only the containers along the paths are copied; the rest is shared with ``base``, which is not changed
    (a run's experiment costs microseconds instead of a deep copy).
    """
    root = dict(base)
    copied = {id(root)}
    for path, value, relative in items:
        _set_cow(root, _split(path), value, relative, copied, 0)
    return root


def _set_cow(node, parts, value, relative: bool, copied: set, depth: int) -> None:
    key, rest = parts[0], parts[1:]
    if depth == 1 and parts and isinstance(node, list) and _controllers_path(node):
        keys = _controller_index(node, key)
    elif isinstance(node, dict):
        keys = [key] if key in node else []
    else:
        keys = [key] if isinstance(key, int) and -len(node) <= key < len(node) else []
    for k in keys:
        child = node[k]
        if not rest:
            node[k] = _combine(child, value, relative)
            continue
        if id(child) not in copied:
            child = dict(child) if isinstance(child, dict) else list(child)
            node[k] = child
            copied.add(id(child))
        _set_cow(child, rest, value, relative, copied, depth + 1)


def _controllers_path(node: list) -> bool:
    return all(isinstance(c, dict) and "type" in c for c in node)


_SPLIT: dict[str, list] = {}


def _split(path: str) -> list:
    if path not in _SPLIT:
        _SPLIT[path] = split_path(path)
    return _SPLIT[path]


def set_path(data: dict, path: str, value: Any, *, relative: bool = False) -> None:
    """Set ``path`` in the experiment dict ``data`` (in place) to ``value``.

    A list-valued target gets ``value`` in every item, or every item times
    ``value`` when ``relative``. An integer target (a node count) gets the
    rounded value.
    """
    for container, key in _targets(data, split_path(path)):
        old = container[key]
        container[key] = _combine(old, value, relative)


def _combine(old, value, relative: bool):
    if isinstance(old, list) and not isinstance(value, list | dict):
        return [_combine(x, value, relative) for x in old]
    if isinstance(value, list | dict) or old is None or isinstance(old, str | bool):
        return copy.deepcopy(value)
    new = old * value if relative else value
    return round(new) if isinstance(old, int) else float(new)


def _all_paths(node, prefix: str = "") -> list[str]:
    out = []
    if isinstance(node, dict):
        for k, val in node.items():
            p = f"{prefix}.{k}" if prefix else str(k)
            out += [p, *_all_paths(val, p)]
    elif isinstance(node, list):
        for i, val in enumerate(node):
            label = val.get("name") or val.get("type") if prefix == "controllers" and isinstance(val, dict) else i
            p = f"{prefix}[{label}]"
            out += [p, *_all_paths(val, p)]
    return out


# --- the sweep ---------------------------------------------------------------------


class Sweep:
    """A validated sweep: the file, its base experiment (one dict per controller) and its samples.

    Attributes
    ----------
    file : SweepFile
    source : str
        The file as the user named it.
    base : dict
        The base experiment (``set:`` applied) as a dict, every controller in it.
    controllers : list of str
        Controller labels, in order.
    paths : list of str
        Factor key paths, in order.
    hash : str
        SHA-256 (hex) of the canonical file and base experiment.
    """

    def __init__(self, file: SweepFile, source: str, base: dict, base_dir: str):
        self.file, self.source, self.base, self.base_dir = file, source, base, base_dir
        self.controllers = [c.get("name") or c.get("type") for c in base["controllers"]]
        self.paths = list(file.factors)
        self.factors = [file.factors[p] for p in self.paths]
        canon = json.dumps({"sweep": file.model_dump(mode="json", exclude={"base", "title", "description"}),
                            "base": base}, sort_keys=True, separators=(",", ":"), default=str)
        self.hash = hashlib.sha256(canon.encode()).hexdigest()
        self._values: np.ndarray | None = None

    @property
    def name(self) -> str:
        return self.file.name

    @property
    def n_samples(self) -> int:
        if self.file.design == "grid":
            return math.prod(len(f.values) for f in self.factors)
        return int(self.file.samples)

    def base_value(self, path: str):
        """The base experiment's value at ``path`` (its first target's)."""
        container, key = _targets(self.base, split_path(path))[0]
        return container[key]

    def is_scaled(self, k: int) -> bool:
        """Whether factor ``k`` stores a scale (``relative`` on a list-valued key) rather than the value."""
        if self.factors[k].relative is None:
            return False
        # Several controllers may have different base values: each is scaled by the same factor.
        return "[*]" in self.paths[k] or not _is_number(self.base_value(self.paths[k]))

    def values(self) -> np.ndarray:
        """``(n_samples, n_factors)`` factor values of every sample (what each run sets)."""
        if self._values is None:
            self._values = design_values(self)
        return self._values

    def experiment(self, controller: str, row) -> dict:
        """The experiment dict of one run: ``controller`` alone, the factor values ``row`` set."""
        data = self.for_controller(controller)
        for k, path in enumerate(self.paths):
            set_path(data, path, float(row[k]), relative=self.is_scaled(k))
        return data

    def for_controller(self, controller: str) -> dict:
        """The base experiment dict with only ``controller`` in it (a fresh copy)."""
        data = copy.deepcopy(self.base)
        data["controllers"] = [c for c in data["controllers"] if (c.get("name") or c.get("type")) == controller]
        return data


def _is_number(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def design_values(sweep: Sweep) -> np.ndarray:
    """The samples of ``sweep`` as factor values: a function of the file and its seed only."""
    f, d = sweep.file, len(sweep.factors)
    n = sweep.n_samples
    if f.design == "grid":
        # The product of the lists in file order, the last factor varying fastest (itertools.product's
        # order), as index arrays: a list of n tuples would take several times the memory _check_size allows.
        index = np.indices([len(fac.values) for fac in sweep.factors]).reshape(d, n)
        return np.stack([np.asarray(fac.values, dtype=float)[index[k]] for k, fac in enumerate(sweep.factors)],
                        axis=1)
    if f.design == "random":
        u = np.random.default_rng(f.seed).random((n, d))
    else:
        from scipy.stats import qmc

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Sobol's balance wants n a power of 2; any n is still a valid design
            engine = qmc.Sobol(d, scramble=True, rng=f.seed) if f.design == "sobol" else qmc.LatinHypercube(
                d, rng=f.seed)
            u = engine.random(n)
    out = np.empty((n, d))
    for k, fac in enumerate(sweep.factors):
        base = None if sweep.is_scaled(k) else sweep.base_value(sweep.paths[k])
        out[:, k] = fac.from_unit(u[:, k], base if fac.relative is not None else None)
    return out


# --- loading -----------------------------------------------------------------------


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file; every problem is one :class:`ExperimentFileError` line.

    Raises
    ------
    ExperimentFileError
        ``"FILE: key = VALUE is invalid: WHAT IS ALLOWED"``, with "did you
        mean" for a key path the base experiment does not have.
    """
    path = Path(path)
    return parse_sweep(read_file(path, "a sweep file"), source=str(path), base_dir=path.resolve().parent)


def validate_yaml(text: str, source: str, model: type[BaseModel]) -> Any:
    """``text`` (YAML) validated as ``model`` (a sweep file, a tuning file); each problem one
    :class:`ExperimentFileError` line, an unknown key first (a typo usually names the missing one)."""
    try:
        data = yaml.load(text, Loader=Loader)  # a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ExperimentFileError(source, "yaml", None, "", message=f"not valid YAML{where}") from None
    except Exception as exc:  # the loader's duplicate-key error
        raise ExperimentFileError(source, "yaml", None, "", message=f"not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        keys = ", ".join(model.model_fields)
        raise ExperimentFileError(source, "(top level)", data, f"a mapping with the keys {keys}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
        field, value, allowed = explain(errors[0], model)
        if errors[0]["type"] == "value_error":
            allowed = str(errors[0]["msg"]).removeprefix("Value error, ")
        raise ExperimentFileError(source, field, value, allowed) from None


def parse_sweep(text: str, source: str = "<string>", *, base_dir: str | Path | None = None) -> Sweep:
    """Validate sweep YAML given as text (see :func:`load_sweep`); ``base_dir``: where ``base:`` paths start."""
    from phrikit.experiments import load_experiment, resolve_experiment

    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    file = validate_yaml(text, source, SweepFile)
    if file.design == "grid":
        lists = [p for p, fac in file.factors.items() if fac.values is None]
        if lists:
            raise ExperimentFileError(source, f"factors.{lists[0]}", file.factors[lists[0]].kind,
                                      "values: [...] (design grid takes the product of listed values)")
        if file.samples is not None:
            n = math.prod(len(fac.values) for fac in file.factors.values())
            if file.samples != n:
                raise ExperimentFileError(source, "samples", file.samples,
                                          f"{n} (the grid's size) or left out, with design grid")
    elif file.samples is None:
        raise ExperimentFileError(source, "samples", None, f"a sample count (>= 1), required with design {file.design}")
    base_path = Path(file.base)
    candidate = base_path if base_path.is_absolute() else base_dir / base_path
    try:
        resolved = resolve_experiment(candidate if candidate.exists() else file.base)
        experiment = load_experiment(resolved)
    except ExperimentFileError as exc:
        raise ExperimentFileError(source, "base", file.base, "", message=f"base = {file.base!r}: {exc}") from None
    base = experiment.model_dump(mode="json")
    base["controllers"] = _controllers(source, file, base["controllers"])
    _check_size(source, file, len(base["controllers"]))
    for key, value in file.set.items():
        _check_path(source, f"set.{key}", key, base)
        set_path(base, key, value)
    for key, fac in file.factors.items():
        _check_path(source, f"factors.{key}", key, base)
        first = key.split(".")[0].split("[")[0]
        if first in FIXED_SECTIONS:
            raise ExperimentFileError(source, f"factors.{key}", fac.kind,
                                      f"a key outside {', '.join(FIXED_SECTIONS)} (they shape the compiled program; "
                                      "change them with set:)")
        for container, k in _targets(base, split_path(key)):
            if not (_is_number(container[k]) or (isinstance(container[k], list)
                                                and all(_is_number(x) for x in container[k]))):
                raise ExperimentFileError(source, f"factors.{key}", container[k],
                                          "a key whose value is a number or a list of numbers")
        _check_bounds(source, key, fac, base)
    sweep = Sweep(file, source, base, str(resolved.resolve().parent))
    _check_base(source, sweep)
    return sweep


def _client_bytes(n_samples: int, n_factors: int, n_controllers: int) -> int:
    """Bytes the client of a sweep holds for its samples: :data:`BYTES_PER_FACTOR` per factor and sample
    (the design's draw) and :data:`BYTES_PER_RUN` per controller and sample (its tasks, or resuming, the
    finished runs read from the store)."""
    return n_samples * (BYTES_PER_FACTOR * n_factors + BYTES_PER_RUN * n_controllers)


def _gib(n: int) -> str:
    return f"{n / 2**40:.3g} TiB" if n >= 2**40 else f"{n / 2**30:.3g} GiB"


def _check_size(source: str, file: SweepFile, n_controllers: int) -> None:
    """Refuse, before anything is drawn, a sweep whose sample tables would not fit in memory."""
    from phrikit.simulation.checks import memory_limit

    d = len(file.factors)
    grid = file.design == "grid"
    n = math.prod(len(fac.values) for fac in file.factors.values()) if grid else int(file.samples)
    need, limit = _client_bytes(n, d, n_controllers), memory_limit()
    if need <= limit:
        return
    fits = limit // _client_bytes(1, d, n_controllers)
    allowed = (
        f"a sweep whose samples fit in memory: {n:,} samples of {d} factors and {n_controllers} controllers "
        f"need {_gib(need)} on the client (about {BYTES_PER_FACTOR} bytes per factor and {BYTES_PER_RUN} per "
        f"controller and sample), above the limit of {_gib(limit)} (a quarter of physical memory); "
    )
    if grid:
        raise ExperimentFileError(source, "factors", f"a grid of {n:,} samples",
                                  allowed + f"list fewer values (at most {fits:,} grid points fit)")
    raise ExperimentFileError(source, "samples", n, allowed + f"use samples <= {fits:,}")


def _controllers(source: str, file: SweepFile, in_base: list[dict]) -> list[dict]:
    if file.controllers is None:
        return in_base
    labels = {c.get("name") or c.get("type"): c for c in in_base}
    out = []
    for i, c in enumerate(file.controllers):
        if isinstance(c, str):
            if c not in labels:
                close = difflib.get_close_matches(c, list(labels), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise ExperimentFileError(
                    source, f"controllers[{i}]", c,
                    f"a controller label of the base experiment ({', '.join(labels)}) or a controller section{hint}",
                )
            out.append(labels[c])
        else:
            out.append(c)
    return out


def _check_path(source: str, field: str, key: str, base: dict) -> None:
    try:
        parts = split_path(key)
    except ValueError:
        raise ExperimentFileError(source, field, key, "a key path like robot.b1, reference.Md[0] or "
                                  "controllers[RISE].ks") from None
    if _targets(base, parts):
        return
    close = difflib.get_close_matches(key, _all_paths(base), n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ExperimentFileError(source, field, key, f"a key path of the base experiment{hint}")


def _declarations(base: dict, parts: list) -> list[tuple[str, Any]]:
    """``(owner, Parameter)`` of each declared key ``parts`` names: a controller's gain
    (``controllers[*].rbf.sigma``), the two-link arm's (``robot.b1``), the admittance's ``Md``, ``Cd``, ``Gd``
    (``reference.Md[0]``), a signal's or force profile's (``interaction.disturbance.omega``), a shaper's
    (``reference.safety.speed_limit``) or the operator's: any section the schema generates from a class
    (:func:`~phrikit.experiments.schema.section_component`).

    Keys whose class declares no numbers (an MJCF file, the digital parts' words) are checked when each
    run's experiment is validated.
    """
    from phrikit.controllers import CONTROLLERS

    if len(parts) >= 3 and parts[0] == "controllers" and isinstance(parts[2], str):
        found = []
        for i in _controller_index(base["controllers"], parts[1]):
            kind = base["controllers"][i].get("type")
            table = CONTROLLERS[kind].PARAMETERS if kind in CONTROLLERS else ()
            for part in parts[2:]:
                p = next((q for q in table if isinstance(part, str) and q.name == part), None)
                if p is None:
                    break
                table = p.section
            else:
                found.append((kind, p))
        return found
    named = list(parts)
    while named and not isinstance(named[-1], str):  # reference.Md[0]: the key is Md
        named.pop()
    section: Any = base
    for part in named[:-1]:
        section = section.get(part) if isinstance(section, dict) and isinstance(part, str) else None
    owner = section_component(named[:-1], section.get("type") if isinstance(section, dict) else None)
    p = next((q for q in getattr(owner, "PARAMETERS", ()) if named and q.name == named[-1]), None)
    return [] if p is None else [(getattr(owner, "__name__", str(owner)), p)]


def _check_bounds(source: str, key: str, fac: Factor, base: dict) -> None:
    """Refuse at load a factor that would draw a value outside its declared bounds (every run of it would
    fail), naming the bound."""
    parts = split_path(key)
    for kind, p in _declarations(base, parts):
        if p.gt is None and p.ge is None and p.lt is None:
            continue
        if fac.normal is not None:
            why = "normal draws any number: use uniform, log_uniform, relative or values"
        else:
            if fac.relative is not None:
                olds = [container[k] for container, k in _targets(base, parts) if _is_number(container[k])
                        or isinstance(container[k], list)]
                olds = [x for old in olds for x in (old if isinstance(old, list) else [old])]
                ends = [x * (1 + s * fac.relative / 100) for x in olds for s in (-1, 1)]
            else:
                ends = fac.values if fac.values is not None else (fac.uniform or fac.log_uniform)
            outside = [x for x in ends if not p.admits(x)]
            if not outside:
                continue
            why = f"this factor reaches {outside[0]:g}"
        raise ExperimentFileError(source, f"factors.{key}", {fac.kind: getattr(fac, fac.kind)},
                                  f"values within what {kind}'s {p.name} allows, {p.what_is_allowed} ({why})")


def _check_base(source: str, sweep: Sweep) -> None:
    """The base experiment with ``set:`` and new controllers applied must itself be a valid experiment."""
    from phrikit.experiments.runner import build

    try:
        experiment = Experiment.model_validate(sweep.base, context={"base_dir": sweep.base_dir})
        build(experiment)
    except ValidationError as exc:
        field, value, allowed = explain(exc.errors()[0], Experiment)
        raise ExperimentFileError(source, f"base.{field}", value, allowed) from None
    except ParameterError as exc:
        raise ExperimentFileError(source, f"base.{exc.field}", exc.value, exc.allowed) from None

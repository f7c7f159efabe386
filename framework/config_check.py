"""Every configuration value checked against its declared type before anything is built.

A plugin parameter's type is the annotation of its factory's keyword argument (the same
signature the registry reads for names and defaults); a nested sub-config (a dataclass
default such as ``blobs.fusion``) is checked field by field against the dataclass's
annotations. The top-level keys (``seed``, ``frames.*``, ``output.*``) are declared in
``TOP_LEVEL``; a key of ``conf/config.yaml`` that is not declared there takes the type of
its default (a bool default wants a bool, and so on), so new keys are checked too.

What an annotation accepts (values as Hydra / OmegaConf give them):

    bool                  true / false only (not 'no', 'yes', 0, 1)
    int                   an integer (not 1.5, not 1e9, which YAML and Hydra read as a
                          decimal number, not 'abc', not true)
    float                 an integer or a decimal number
    str                   a string (a bare number given for text must be quoted)
    Path                  a string or a Path
    None                  null (``X | None`` = X or null)
    Literal[a, b]         one of the values, of the same type
    Enum subclass         one of its members, their values or their names
    list[T], Sequence[T]  a list (not a string) whose elements are T
    tuple[T, U]           a list of exactly that length; tuple[T, ...]: any length
    dict[K, V], Mapping   a mapping with K keys and V values
    dataclass, TypedDict  a mapping whose keys are fields and whose values fit them
    Annotated[T, Range]   T within the Range's bounds (``NonNegativeInt``, ...)
    Any, no annotation    anything; so is a class this module does not know (the
                          factory converts it)

A mismatch is one ``ConfigError`` line: ``parameter pose.calibrate: expected true or
false, got 'no'`` (the CLI prints it and exits with status 2).
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import inspect
import math
import os
import types
import typing
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import PurePath
from typing import Annotated, Any, Literal

import numpy as np

from framework.errors import ConfigError


@dataclass(frozen=True)
class Range:
    """Inclusive bounds of a number: ``Annotated[int, Range(min=1)]``; None = unbounded."""

    min: float | None = None
    max: float | None = None

    def describe(self) -> str:
        if self.min is not None and self.max is not None:
            return f"in {self.min}..{self.max}"
        if self.min is not None:
            return f">= {self.min}"
        return f"<= {self.max}" if self.max is not None else ""

    def holds(self, value: float) -> bool:
        return ((self.min is None or value >= self.min)
                and (self.max is None or value <= self.max))


NonNegativeInt = Annotated[int, Range(min=0)]
PositiveInt = Annotated[int, Range(min=1)]


@dataclass(frozen=True)
class FramesConfig:
    """``frames``: the frames of the take to process, as a Python slice."""

    start: NonNegativeInt | None = 0
    stop: NonNegativeInt | None = None
    step: PositiveInt | None = 1


@dataclass(frozen=True)
class OutputConfig:
    """``output``: what a run writes (see conf/config.yaml)."""

    progress: bool = True
    artefacts: bool = True
    overwrite: bool = False


@dataclass(frozen=True)
class RunnerConfig:
    """``runner``: the frame loop (``framework.pipeline.overlap_mode``)."""

    overlap: bool | Literal["thread", "process"] = False
    overlap_split: str | None = None


TOP_LEVEL: dict[str, Any] = {"seed": NonNegativeInt, "frames": FramesConfig,
                             "output": OutputConfig, "runner": RunnerConfig}
"""Declared types of the top-level keys of the run config (not the stage groups)."""

_EMPTY = inspect.Parameter.empty


# --------------------------------------------------------------------------- checking


def check_value(where: str, annotation: Any, value: Any) -> None:
    """Raise ``ConfigError`` (one line naming ``where``, or the element of it that is
    wrong) unless ``value`` fits ``annotation``."""
    found = mismatch(annotation, value, where)
    if found is not None:
        at, expected = found
        if expected.startswith(_UNKNOWN):  # a key the record does not have
            raise ConfigError(f"parameter {at}: {expected[len(_UNKNOWN):]}")
        raise ConfigError(f"parameter {at}: expected {expected}, got {_shown(value, at, where)}"
                          f"{_hint(annotation, value, at, where)}")


def did_you_mean(key: str, known: Iterable[str]) -> str:
    """`` (did you mean 'k'?)`` for a misspelt ``key`` close to one of ``known``, else ''."""
    close = difflib.get_close_matches(str(key), [str(k) for k in known], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


_UNKNOWN = "\0"  # marks ``mismatch``'s answer for an unknown key (not a type mismatch)


def mismatch(tp: Any, value: Any, where: str) -> tuple[str, str] | None:
    """(where the mismatch is, what was expected there), or None if ``value`` fits
    ``tp``. ``where`` grows into ``where[i]`` / ``where.key`` for elements."""
    if tp is _EMPTY or tp is Any or tp is object or isinstance(tp, typing.TypeVar):
        return None
    if isinstance(tp, str):  # an annotation that could not be resolved: cannot tell
        return None
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Annotated:
        inner, ranges = args[0], [a for a in args[1:] if isinstance(a, Range)]
        found = mismatch(inner, value, where)
        if found is None and _is_number(value) and not all(r.holds(value) for r in ranges):
            return where, describe(tp)
        return found
    if tp is None or tp is type(None):
        return None if value is None else (where, "null")
    if origin in (typing.Union, types.UnionType):
        return _union(tp, args, value, where)
    if origin is Literal:
        return None if any(_same(value, a) for a in args) else (where, describe(tp))
    if tp is bool:
        return None if isinstance(value, bool | np.bool_) else (where, describe(tp))
    if tp is int:
        return None if _is_int(value) else (where, describe(tp))
    if tp is float:
        return None if _is_number(value) else (where, describe(tp))
    if tp is str:
        return None if isinstance(value, str) else (where, describe(tp))
    if _plain_class(tp) and issubclass(tp, PurePath | os.PathLike):
        return None if isinstance(value, str | PurePath) else (where, describe(tp))
    if _plain_class(tp) and issubclass(tp, enum.Enum):
        ok = isinstance(value, tp) or any(_same(value, m.value) or value == m.name
                                          for m in tp)
        return None if ok else (where, describe(tp))
    if _is_record(tp):
        return _record(tp, value, where)
    if _is_mapping_type(tp):
        return _mapping(tp, args, value, where)
    if _is_sequence_type(tp):
        return _sequence(tp, args, value, where)
    return None  # a class we do not know (np.ndarray, a callable, ...): the factory decides


def _plain_class(tp: Any) -> bool:
    """A class that ``issubclass`` accepts: on Python 3.10 ``inspect.isclass`` is also
    true of ``list[int]`` (a ``GenericAlias``), which ``issubclass`` refuses."""
    return inspect.isclass(tp) and not isinstance(tp, types.GenericAlias)


def _union(tp: Any, args: tuple, value: Any, where: str) -> tuple[str, str] | None:
    members = [a for a in args if a is not type(None)]
    if value is None:
        return None if len(members) < len(args) else (where, describe(tp))
    if isinstance(value, Mapping):  # a nested sub-config: its dataclass decides
        records = [a for a in members if _is_record(a)]
        if records:
            return mismatch(records[0], value, where)
    found = [mismatch(a, value, where) for a in members]
    if any(f is None for f in found):
        return None
    # the one member the value's kind matches (a list for list | str): the element of
    # it that is wrong; a wrong value itself is told with every alternative
    kind = [f for a, f in zip(members, found, strict=True)
            if len(members) == 1 or _same_kind(a, value)]
    if len(kind) == 1 and kind[0] is not None and kind[0][0] != where:
        return kind[0]
    return where, describe(tp)


def _record(tp: Any, value: Any, where: str) -> tuple[str, str] | None:
    """A dataclass or TypedDict given as a mapping (or as an instance)."""
    if isinstance(tp, type) and isinstance(value, tp):
        return None
    if not isinstance(value, Mapping):
        return where, describe(tp)
    fields = record_fields(tp)
    for key, sub in value.items():
        if key not in fields:
            return f"{where}.{key}", (f"{_UNKNOWN}{where} has no key {key!r}; it accepts: "
                                      f"{', '.join(fields)}{did_you_mean(key, fields)}")
        found = mismatch(fields[key], sub, f"{where}.{key}")
        if found is not None:
            return found
    return None


def _mapping(tp: Any, args: tuple, value: Any, where: str) -> tuple[str, str] | None:
    if not isinstance(value, Mapping):
        return where, describe(tp)
    key_tp, value_tp = (args + (Any, Any))[:2] if args else (Any, Any)
    for key, sub in value.items():
        if mismatch(key_tp, key, where) is not None:
            return f"{where}.{key}", f"a key of {describe(key_tp)}"
        found = mismatch(value_tp, sub, f"{where}.{key}")
        if found is not None:
            return found
    return None


def _sequence(tp: Any, args: tuple, value: Any, where: str) -> tuple[str, str] | None:
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence | np.ndarray):
        return where, describe(tp)
    origin = typing.get_origin(tp) or tp
    if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
        if len(value) != len(args):
            return where, describe(tp)
        items = list(zip(args, value, strict=True))
    else:
        item_tp = args[0] if args else Any
        items = [(item_tp, v) for v in value]
    for i, (item_tp, v) in enumerate(items):
        found = mismatch(item_tp, v, f"{where}[{i}]")
        if found is not None:
            return found
    return None


# --------------------------------------------------------------------------- describing


def describe(tp: Any, plural: bool = False) -> str:
    """What ``tp`` accepts, in words: ``an integer``, ``a list of 3 numbers``, ..."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Annotated:
        ranges = " ".join(a.describe() for a in args[1:] if isinstance(a, Range))
        return f"{describe(args[0], plural)} {ranges}".strip()
    if tp is None or tp is type(None):
        return "nulls" if plural else "null"
    if origin in (typing.Union, types.UnionType):
        words: list[str] = []
        members = [a for a in args if a is not type(None)]
        if any(_is_record(a) for a in members):  # FusionConfig | Mapping: the record says
            members = [a for a in members if not _is_mapping_type(a) or _is_record(a)]
        for a in members + [None] * (type(None) in args):
            w = describe(a, plural)
            if w not in words:
                words.append(w)
        return ", ".join(words[:-1]) + f" or {words[-1]}" if len(words) > 1 else words[0]
    if origin is Literal:
        values = ", ".join(str(a) if isinstance(a, str) else repr(a) for a in args)
        if len(args) == 1:
            return values
        return f"values among {values}" if plural else f"one of {values}"
    if _plain_class(tp) and issubclass(tp, enum.Enum):
        values = ", ".join(str(m.value) for m in tp)
        return f"values among {values}" if plural else f"one of {values}"
    simple = {bool: ("true or false", "true/false values"), int: ("an integer", "integers"),
              float: ("a number", "numbers"), str: ("a string", "strings")}
    if tp in simple:
        return simple[tp][plural]
    if _plain_class(tp) and issubclass(tp, PurePath | os.PathLike):
        return "paths" if plural else "a path"
    if _is_record(tp):
        keys = ", ".join(record_fields(tp))
        return f"mappings with keys {keys}" if plural else f"a mapping with keys {keys}"
    if _is_mapping_type(tp):
        value_tp = args[1] if len(args) == 2 else Any
        if value_tp is Any:
            return "mappings" if plural else "a mapping"
        return (f"mappings of {describe(value_tp, True)}" if plural
                else f"a mapping of {describe(value_tp, True)}")
    if _is_sequence_type(tp):
        head = "lists" if plural else "a list"
        if (origin or tp) is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            if all(a == args[0] for a in args):
                return f"{head} of {len(args)} {describe(args[0], True)}"
            return f"{head} [{', '.join(describe(a) for a in args)}]"
        item = args[0] if args else Any
        return head if item is Any else f"{head} of {describe(item, True)}"
    if tp is Any or tp is _EMPTY:
        return "values" if plural else "any value"
    name = getattr(tp, "__name__", str(tp))
    return f"{name} values" if plural else f"a {name}"


def _shown(value: Any, at: str, where: str) -> str:
    """The offending value (the element at ``at`` inside ``value``), short."""
    for part in _path_parts(at[len(where):]):
        try:
            value = value[part]
        except (KeyError, IndexError, TypeError):
            break
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return text if len(text) <= 60 else text[:57] + "..."


def _path_parts(rest: str) -> Iterator[int | str]:
    """``[1].x[0]`` -> 1, 'x', 0 (the element path ``mismatch`` appends to ``where``)."""
    for chunk in rest.replace("[", ".[").split("."):
        if chunk.startswith("[") and chunk.endswith("]"):
            yield int(chunk[1:-1])
        elif chunk:
            yield chunk


def _hint(tp: Any, value: Any, at: str, where: str) -> str:
    """A fix for the common slips: 1e9 / 4.0 for an integer, a number for text."""
    for part in _path_parts(at[len(where):]):
        try:
            value = value[part]
        except (KeyError, IndexError, TypeError):
            return ""
    if isinstance(value, float) and math.isfinite(value) and value.is_integer() \
            and "integer" in describe(tp, False) + describe(tp, True):
        return (f" (a number with a decimal point or an exponent is not an integer; "
                f"write {int(value)})")
    if isinstance(value, bool | int | float) and "a string" in describe(tp) \
            and "number" not in describe(tp) and "integer" not in describe(tp):
        return f" (quote a number meant as text: {at}=\"'{value}'\")"
    return ""


# --------------------------------------------------------------------------- annotations


def record_fields(tp: Any) -> dict[str, Any]:
    """{field: annotation} of a dataclass or TypedDict type."""
    hints = _hints(tp)
    if dataclasses.is_dataclass(tp):
        return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(tp)}
    return dict(hints)


def factory_annotations(factory: Callable[..., Any]) -> dict[str, Any]:
    """{parameter: annotation} of a plugin factory (``Any`` where none is given).

    Follows the same chain as the registry: a class whose ``__init__`` forwards
    ``**kwargs`` to its base classes also takes the bases' parameters."""
    try:
        return dict(_factory_annotations(factory))
    except TypeError:  # an unhashable factory (a callable object)
        return dict(_factory_annotations.__wrapped__(factory))


@lru_cache(maxsize=256)
def _factory_annotations(factory: Callable[..., Any]) -> dict[str, Any]:
    chain = [factory]
    if inspect.isclass(factory):
        chain = [c.__dict__["__init__"] for c in factory.__mro__
                 if "__init__" in c.__dict__ and c is not object]
    out: dict[str, Any] = {}
    for fn in chain:
        open_kwargs = False
        for p in inspect.signature(fn).parameters.values():
            if p.kind is p.VAR_KEYWORD:
                open_kwargs = True
            elif p.kind is not p.VAR_POSITIONAL and p.name != "self":
                out.setdefault(p.name, _resolve(fn, p))
        if not open_kwargs:
            break
    return out


def _resolve(fn: Callable[..., Any], p: inspect.Parameter) -> Any:
    """The annotation of parameter ``p`` of ``fn`` as a type (``from __future__ import
    annotations`` makes it a string; a ``__signature__`` may borrow another function's
    parameters, so the string is evaluated in ``fn``'s module). ``Any`` if unresolvable."""
    ann = p.annotation
    if ann is _EMPTY:
        return Any
    if not isinstance(ann, str):
        return ann
    env = getattr(inspect.unwrap(fn), "__globals__", None)
    if env is None:
        module = inspect.getmodule(fn)
        env = vars(module) if module is not None else {}
    try:
        return eval(ann, dict(env))  # noqa: S307 - the plugin's own annotation
    except Exception:  # noqa: BLE001 - a name only imported for type checkers, ...
        return _hints(fn).get(p.name, Any)


@lru_cache(maxsize=512)
def _hints_cached(obj: Any) -> dict[str, Any]:
    try:
        return typing.get_type_hints(obj, include_extras=True)
    except Exception:  # noqa: BLE001 - a name only imported for type checkers, ...
        pass
    raw = getattr(obj, "__annotations__", {}) or {}
    module = inspect.getmodule(obj)
    env = dict(vars(module)) if module is not None else {}
    out = {}
    for name, ann in raw.items():  # resolve what can be resolved, one by one
        try:
            out[name] = eval(ann, env) if isinstance(ann, str) else ann  # noqa: S307
        except Exception:  # noqa: BLE001
            out[name] = Any
    return out


def _hints(obj: Any) -> dict[str, Any]:
    try:
        return _hints_cached(obj)
    except TypeError:  # unhashable
        return _hints_cached.__wrapped__(obj)


# --------------------------------------------------------------------------- config


def check_stage_values(stage: str, factory: Callable[..., Any], cfg: Mapping[str, Any],
                       nested: Mapping[str, Any] | None = None) -> None:
    """Check every given parameter of a stage config (``name`` + parameters) against
    the factory's annotations; ``nested``: {parameter: its dataclass default}, which
    decides for a mapping given to it whatever the annotation says."""
    annotations = factory_annotations(factory)
    for key, value in cfg.items():
        if key == "name" or key not in annotations:
            continue
        tp = annotations[key]
        default = (nested or {}).get(key)
        if default is not None and isinstance(value, Mapping):
            tp = type(default)
        check_value(f"{stage}.{key}", tp, value)


def check_top_level(cfg: Mapping[str, Any]) -> None:
    """Check ``seed``, ``frames.*``, ``output.*`` (and any other non-stage key of
    conf/config.yaml, by the type of its default) of a composed run config."""
    from framework.stages import POST_STAGES, STAGES

    defaults = _primary_defaults()
    for key, value in cfg.items():
        if key in STAGES or key in POST_STAGES or key in ("hydra", "defaults"):
            continue
        declared = TOP_LEVEL.get(key)
        if declared is not None:
            if isinstance(value, Mapping) and _is_record(declared):
                # a key conf/config.yaml has but TOP_LEVEL does not declare: its default's
                # type; one neither has: refused for frames (a slice), left for output
                fields = record_fields(declared)
                given_defaults = defaults.get(key) or {}
                for sub, v in value.items():
                    if sub in fields or sub in given_defaults or key != "frames":
                        tp = fields.get(sub, _type_of_default(given_defaults.get(sub)))
                        check_value(f"{key}.{sub}", tp, v)
                    else:
                        check_value(key, declared, {sub: v})  # the unknown-key line
            else:
                check_value(key, declared, value)
        elif key in defaults:
            default = defaults[key]
            if isinstance(default, Mapping) and isinstance(value, Mapping):
                for sub, v in value.items():
                    check_value(f"{key}.{sub}", _type_of_default(default.get(sub)), v)
            elif not isinstance(default, Mapping):
                check_value(key, _type_of_default(default), value)


def _type_of_default(default: Any) -> Any:
    """The type a YAML default stands for (None / a list / a mapping: anything)."""
    for tp in (bool, int, float, str):
        if type(default) is tp:
            return tp
    return Any


@lru_cache(maxsize=1)
def _primary_defaults() -> dict[str, Any]:
    """The plain values of conf/config.yaml (without its defaults list and hydra)."""
    from omegaconf import OmegaConf

    from framework.cli import conf_dir

    try:
        raw = OmegaConf.to_container(OmegaConf.load(conf_dir() / "config.yaml"), resolve=False)
    except Exception:  # noqa: BLE001 - no primary config (an installed copy without it)
        return {}
    return {k: v for k, v in raw.items() if k not in ("defaults", "hydra")}  # type: ignore[union-attr]


# --------------------------------------------------------------------------- helpers


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) \
        and not isinstance(value, bool | np.bool_)


def _same(value: Any, allowed: Any) -> bool:
    """``value == allowed`` of the same kind (True is not 1, 6.0 is not 6)."""
    if isinstance(allowed, bool) or isinstance(value, bool):
        return type(value) is type(allowed) and value == allowed
    if isinstance(allowed, int):
        return _is_int(value) and value == allowed
    return type(value) is type(allowed) and value == allowed


def _same_kind(tp: Any, value: Any) -> bool:
    """``value`` is the kind of thing ``tp`` is (a list for a list type, ...)."""
    if typing.get_origin(tp) is Annotated:
        tp = typing.get_args(tp)[0]
    if _is_sequence_type(tp):
        return isinstance(value, Sequence) and not isinstance(value, str)
    if _is_mapping_type(tp) or _is_record(tp):
        return isinstance(value, Mapping)
    if typing.get_origin(tp) is Literal:
        return any(type(a) is type(value) for a in typing.get_args(tp))
    if tp in (int, float):
        return _is_number(value)
    return tp in (bool, str) and isinstance(value, tp)


def _is_record(tp: Any) -> bool:
    return inspect.isclass(tp) and (dataclasses.is_dataclass(tp) or typing.is_typeddict(tp))


def _is_mapping_type(tp: Any) -> bool:
    origin = typing.get_origin(tp) or tp
    return inspect.isclass(origin) and issubclass(origin, Mapping)


def _is_sequence_type(tp: Any) -> bool:
    origin = typing.get_origin(tp) or tp
    return (inspect.isclass(origin) and issubclass(origin, Sequence | set | frozenset)
            and not issubclass(origin, str | bytes))


def check_run_config(cfg: Mapping[str, Any], registry: Any = None) -> None:
    """Check a whole run config before anything is built: the top-level keys, then every
    configured stage's plugin name, parameter names and values (``Registry.check``).

    Raises ``ConfigError`` (one line) on the first problem."""
    from framework.registry import NONE, _plain, default_registry
    from framework.stages import POST_STAGES, STAGES

    cfg = _plain(cfg)
    check_top_level(cfg)
    registry = registry or default_registry()
    for stage in STAGES + POST_STAGES:
        scfg = cfg.get(stage)
        if scfg is None or scfg.get("name", NONE) == NONE:
            if stage == "dataset":
                raise ConfigError("no dataset configured; choose one, e.g. "
                                  "dataset=synthetic_handshake")
            continue
        registry.check(stage, scfg)

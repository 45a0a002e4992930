"""Command-line flags built from a request model's fields.

Each field becomes one ``--flag`` with the field's type, choices and help, and its default shown in
the help but not set: a flag left out leaves the field out of the request, so the model's default
applies, the same as a JSON body without that key. Flag names are the field names (or aliases) with
dashes, except where a model's ``cli_names`` / ``cli_prefix`` say otherwise.
"""

from __future__ import annotations

import argparse
import enum
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

M = TypeVar("M", bound=BaseModel)

#: argparse ``dest`` of a generated flag: this prefix + the field's path in the request, dotted
DEST = "request:"


def pair(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected lo,hi, got {text!r}") from None
    return lo, hi


def ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


@dataclass(frozen=True)
class FieldFlag:
    """One generated flag: where its value goes in the request (``("sample", "count")``)."""

    path: tuple[str, ...]
    flag: str

    @property
    def dest(self) -> str:
        return DEST + ".".join(self.path)


def _plain(annotation: Any) -> Any:
    """The field's type without ``None`` and ``Annotated`` wrappers."""
    t = annotation
    while True:
        if get_origin(t) in (Union, types.UnionType):
            t = next(a for a in get_args(t) if a is not type(None))
        elif get_origin(t) is Annotated:
            t = get_args(t)[0]
        else:
            return t


def _help(info: FieldInfo) -> str:
    text = info.description or ""
    default = info.default
    if default is PydanticUndefined or default is None or info.default_factory is not None:
        return text
    if isinstance(default, bool):
        shown = "on" if default else "off"
    elif isinstance(default, tuple):
        shown = ",".join(f"{v:g}" for v in default)
    else:
        shown = str(default.value if isinstance(default, enum.Enum) else default)
    return f"{text} (default {shown})" if text else f"default {shown}"


def _argparse_kwargs(info: FieldInfo) -> dict[str, Any]:
    t = _plain(info.annotation)
    kw: dict[str, Any] = {"default": None, "help": _help(info)}
    if t is bool:
        return kw | {"action": argparse.BooleanOptionalAction, "metavar": None}
    if get_origin(t) is Literal:
        return kw | {"choices": [str(a) for a in get_args(t)], "metavar": None}
    if isinstance(t, type) and issubclass(t, enum.Enum):
        return kw | {"choices": [m.value for m in t], "metavar": None}
    if get_origin(t) is tuple:
        return kw | {"type": pair, "metavar": "LO,HI"}
    if get_origin(t) is list:
        return kw | {"type": ints, "metavar": "I,J,..."}
    if t in (int, float):
        return kw | {"type": t}
    raise TypeError(f"no command-line form for field type {t!r}")


def add_model_flags(
    group: argparse._ActionsContainer,
    model: type[BaseModel],
    path: tuple[str, ...] = (),
    *,
    only: Iterable[str] | None = None,
    exclude: Iterable[str] = (),
) -> list[FieldFlag]:
    """Add one flag per field of ``model`` (``only`` those, minus ``exclude``) whose values go under
    ``path`` in the request."""
    names: Mapping[str, str] = getattr(model, "cli_names", {})
    prefix: str = getattr(model, "cli_prefix", "")
    wanted = set(model.model_fields if only is None else only) - set(exclude)
    flags = []
    for name, info in model.model_fields.items():
        if name not in wanted:
            continue
        key = info.alias or name
        flag = FieldFlag((*path, key), "--" + names.get(name, prefix + key).replace("_", "-"))
        kwargs: dict[str, Any] = {"metavar": key.upper()} | _argparse_kwargs(info)
        group.add_argument(flag.flag, dest=flag.dest, **kwargs)
        flags.append(flag)
    return flags


def validated(model: type[M], body: Mapping[str, Any], flags: Iterable[FieldFlag]) -> M:
    """``model`` of the request ``body`` built from ``flags``; a refusal is a ValueError in one line naming
    the flag that set the bad value (``--threshold: Input should be less than 2``), else the field's path."""
    from .fields import one_line

    try:
        return model.model_validate(body)
    except ValidationError as e:
        by_path = {f.path: f.flag for f in flags}
        loc = tuple(str(p) for p in e.errors()[0]["loc"])
        flag = next((by_path[loc[:n]] for n in range(len(loc), 0, -1) if loc[:n] in by_path), None)
        line = one_line(e)
        raise ValueError(f"{flag}: {line.partition(': ')[2]}" if flag and ": " in line else line) from None


def values_from_args(args: argparse.Namespace, flags: Iterable[FieldFlag]) -> dict[str, Any]:
    """The nested request dict of the flags that were given (left-out flags are left out)."""
    out: dict[str, Any] = {}
    for f in flags:
        value = getattr(args, f.dest, None)
        if value is None:
            continue
        node = out
        for key in f.path[:-1]:
            node = node.setdefault(key, {})
        node[f.path[-1]] = list(value) if isinstance(value, tuple) else value
    return out

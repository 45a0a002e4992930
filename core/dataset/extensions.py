"""Extensions of the ``dockanywhere`` attribute: keys the contract does not list.

The contract: keys of the attribute that it does not list (a crop box,
recording notes, a camera convention) are extensions; readers keep them and
carry them to outputs unchanged. Only the known keys are validated. An unknown
key that is a near miss of a known one at the same level (``rotaion``) is taken
for a typo and refused with the right name suggested, since silently carrying
it would drop the setting the user meant to give.

Some keys the contract lists without interpreting them (the top-level ``task``,
which the project's importers write): the schema marks them :data:`CARRIED`. Their
values travel in the extension tree like unknown keys, so they are carried to
outputs by the same path, but they are never named in a warning.

An extension tree mirrors the attribute but holds only the unknown and carried
keys: a mapping level keeps them and the sub-trees of known keys that hold any;
a list level (``objects``) is a list of per-element trees, one per element.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .errors import near_miss, unknown_key_error

# A schema level: a mapping {known key: sub-schema, None (a leaf) or CARRIED}, or a one-element
# list [element schema] for a list of mappings.
Schema = Mapping[str, Any] | list


class _Carried:
    """Schema marker of a listed key whose value the contract keeps as it is (see the module docstring)."""

    def __repr__(self) -> str:
        return "CARRIED"


CARRIED: Any = _Carried()


def split_extensions(raw: Any, schema: Schema, path: str = "") -> tuple[Any, Any]:
    """``(known part, extension tree)`` of a raw attribute value under ``schema``.

    Values whose type does not fit the schema (a string where a mapping is
    expected) stay in the known part untouched, for the validators to judge.
    Raises DatasetError for an unknown key that is a near miss of a known one.
    """
    if isinstance(schema, list):
        if not isinstance(raw, list | tuple):
            return raw, None
        pairs = [split_extensions(v, schema[0], f"{path}[{i}]") for i, v in enumerate(raw)]
        items = [e or {} for _, e in pairs]
        return [k for k, _ in pairs], (items if any(items) else None)
    if not isinstance(raw, Mapping):
        return raw, None
    known_keys = tuple(schema)
    known: dict[str, Any] = {}
    ext: dict[str, Any] = {}
    for k, v in raw.items():
        if k in schema:
            sub = schema[k]
            if sub is None:
                known[k] = v
            elif sub is CARRIED:
                ext[k] = v
            else:
                known[k], sub_ext = split_extensions(v, sub, f"{path}.{k}" if path else str(k))
                if sub_ext:
                    ext[k] = sub_ext
        elif near_miss(k, known_keys) is not None:
            raise unknown_key_error(path, k, known_keys)
        else:
            ext[k] = v
    return known, (ext or None)


def merge_extensions(base: Any, ext: Any) -> Any:
    """``base`` (a JSON-able attribute value) with the extension tree ``ext`` put back in."""
    if not ext:
        return base
    if isinstance(ext, list):
        if not isinstance(base, list) or len(base) != len(ext):
            return base  # the list was rebuilt with other elements: its extensions no longer apply
        return [merge_extensions(b, e) for b, e in zip(base, ext, strict=True)]
    if not isinstance(base, Mapping):
        return base
    out = dict(base)
    for k, v in ext.items():
        out[k] = merge_extensions(out[k], v) if k in out else v
    return out


def extension_paths(ext: Any, schema: Schema, path: str = "") -> list[str]:
    """Dotted paths of the unknown keys in an extension tree, e.g. ``["camera.convention"]`` (carried keys left out)."""
    if not ext:
        return []
    if isinstance(schema, list):
        return [p for i, e in enumerate(ext) for p in extension_paths(e, schema[0], f"{path}[{i}]")]
    out: list[str] = []
    for k, v in ext.items():
        sub = f"{path}.{k}" if path else str(k)
        if schema.get(k) is CARRIED:
            continue
        out += extension_paths(v, schema[k], sub) if schema.get(k) is not None else [sub]
    return out

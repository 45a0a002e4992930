"""Field types shared by the request models: numbers that refuse text, seeds, task names, and
the one-line message of a refused request.

Only pydantic and the standard library are imported: the service publishes these models as its
schema without the method's dependencies.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import BeforeValidator, Field, ValidationError

from ..tasks import TASKS

# Strict: "0.1" (a string) is refused rather than coerced; NaN and inf are refused.
Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]


def _no_text(v):
    # JSON Schema counts 2.0 as an integer, so 2.0 passes; "2" and true are refused, never coerced
    if isinstance(v, str | bool):
        raise ValueError("must be a number, not a string or boolean")
    return v


# Integers refuse strings and booleans: Annotated[int, Field(ge=0), NO_TEXT]. The bounds come before the
# validator: after a BeforeValidator pydantic publishes them as unknown `ge`/`le` keys of the JSON Schema
# instead of `minimum`/`maximum`, and clients never see them.
NO_TEXT = BeforeValidator(_no_text)

Seed = Annotated[int, Field(ge=0, le=2**31 - 1), NO_TEXT]

#: a world base pose: x m, y m, yaw rad
Dock = tuple[Number, Number, Number]

# a task of the registry (core.tasks): a Literal of its names, so the schema lists them; the type checker
# cannot read a Literal built at run time and sees the names as strings
if TYPE_CHECKING:
    SimTask = str
else:
    SimTask = Literal[tuple(TASKS)]


def check_range(v: tuple[float, float], name: str) -> tuple[float, float]:
    if v[0] > v[1]:
        raise ValueError(f"{name}: lo {v[0]} is above hi {v[1]}")
    return v


def one_line(e: ValidationError) -> str:
    """The first problem of a refused request as ``where: what`` (``options.threshold: Input should be
    greater than 0``), the way the CLI reports a user error."""
    err = e.errors()[0]
    where = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-"))
    msg = err["msg"].removeprefix("Value error, ")
    return f"{where}: {msg}" if where else msg

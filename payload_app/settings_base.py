"""Base class for every settings model (frozen pydantic v2, unknown keys rejected, no silent
coercion) and the shared reading of TOML files into validated settings with one error line per
problem.

No silent coercion: a bool is never taken as a number (``baud = true`` is not 1), a number or a
string never as a bool, a string never as a number, and infinities and NaN are refused for
every float unless a field opts in with ``Field(..., allow_inf_nan=True)`` (NaN meaning
"unknown"). Pydantic's model-wide ``strict`` mode would also refuse ``"/dev/x"`` for a ``Path``
and a TOML array for a tuple, so the rule is checked here, per field, before pydantic's own.
"""

from __future__ import annotations

import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator
from pydantic_core import PydanticCustomError

from payload_app.tomlcompat import tomllib


class Settings(BaseModel):
    """Frozen settings with ``extra="forbid"``; each stage's settings derive from this."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_silent_coercion(cls, value: Any, info: ValidationInfo) -> Any:
        field = cls.model_fields.get(info.field_name) if info.field_name else None
        if field is not None:
            problem = coercion_problem(field.annotation, value)
            if problem is not None:
                raise ValueError(problem)
        return value


def coercion_problem(annotation: Any, value: Any) -> str | None:
    """Why ``value`` would only fit ``annotation`` by a silent coercion (bool <-> number, str ->
    number), or None. Looks through ``X | None``, ``Annotated``, ``tuple[X, ...]``, ``list[X]`` and
    ``dict[K, X]``; other annotations are left to pydantic."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        return coercion_problem(args[0], value)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        problems = [coercion_problem(arg, value) for arg in args if arg is not type(None)]
        return None if any(p is None for p in problems) else problems[0]
    if origin in (tuple, list) and isinstance(value, (list, tuple)):
        items = args[:1] if len(args) == 2 and args[1] is Ellipsis else args
        if origin is list or len(items) == 1:
            items = items * len(value)
        for item_type, item in zip(items, value, strict=False):
            problem = coercion_problem(item_type, item)
            if problem is not None:
                return problem
        return None
    if origin is dict and isinstance(value, Mapping) and len(args) == 2:
        for item in value.values():
            problem = coercion_problem(args[1], item)
            if problem is not None:
                return problem
        return None
    if annotation is bool and not isinstance(value, bool):
        return "must be true or false"
    if annotation in (int, float) and isinstance(value, (bool, str)):
        what = "a whole number" if annotation is int else "a number"
        return f"must be {what}, not {'true/false' if isinstance(value, bool) else 'a string'}"
    return None


class SettingsError(ValueError):
    """Invalid settings file; ``problems`` holds one ``file: key.path = value: reason`` line each."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("\n".join(problems))
        self.problems = problems


M = TypeVar("M", bound=BaseModel)
E = TypeVar("E", bound=SettingsError)


def describe_error(error: Mapping[str, Any], source: str) -> str:
    """One pydantic error as ``source: key.path = value: what is allowed``.

    A model-level (cross-section) check has no location: its message names the keys itself."""
    msg = str(error["msg"]).removeprefix("Value error, ")
    if not error["loc"]:
        return f"{source}: {msg}"
    loc = ".".join(str(p) for p in error["loc"])
    if error["type"] == "extra_forbidden":
        return f"{source}: {loc}: unknown key (value {error['input']!r}); check the spelling"
    if error["type"] == "missing":
        return f"{source}: {loc}: required key is missing"
    return f"{source}: {loc} = {error['input']!r}: {msg}"


CROSS_CHECK = "cross_section"
"""Error type of :func:`cross_check_error`: its ``ctx["problems"]`` are ready-made lines."""


def cross_check_error(problems: list[str]) -> PydanticCustomError:
    """The error a model validator raises for contradictions between sections; each problem is
    ``key.path = value: reason`` and becomes its own line (see :func:`validate_mapping`)."""
    return PydanticCustomError(CROSS_CHECK, "; ".join(p.replace("{", "(").replace("}", ")") for p in problems),
                               {"problems": problems})


def validate_mapping(model: type[M], data: Mapping[str, Any], source: str, error: type[E]) -> M:
    """``model`` validated from ``data``; raises ``error`` with one line per problem."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        lines: list[str] = []
        for e in exc.errors():
            if e["type"] == CROSS_CHECK:
                lines += [f"{source}: {p}" for p in e["ctx"]["problems"]]
            else:
                lines.append(describe_error(e, source))
        raise error(lines) from None


def read_toml(path: str | Path, error: type[E], what: str = "file") -> dict[str, Any]:
    """A TOML file as a dict; a missing, unreadable or malformed file raises ``error``."""
    source = str(path)
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error([f"{source}: {what} not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error([f"{source}: cannot read: {exc}"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise error([f"{source}: not valid TOML: {exc}"]) from None

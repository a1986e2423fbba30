"""Base class for every settings model (frozen pydantic v2, unknown keys rejected) and the
shared reading of TOML files into validated settings with one error line per problem."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError
from pydantic_core import PydanticCustomError

from payload_app.tomlcompat import tomllib


class Settings(BaseModel):
    """Frozen settings with ``extra="forbid"``; each stage's settings derive from this."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)


class SettingsError(ValueError):
    """Invalid settings file; ``problems`` holds one ``file: key.path = value: reason`` line each."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("\n".join(problems))
        self.problems = problems


M = TypeVar("M", bound=BaseModel)
E = TypeVar("E", bound=SettingsError)


def describe_error(error: Mapping[str, Any], source: str) -> str:
    """One pydantic error as ``source: key.path = value: what is allowed``."""
    loc = ".".join(str(p) for p in error["loc"]) or "(top level)"
    if error["type"] == "extra_forbidden":
        return f"{source}: {loc}: unknown key (value {error['input']!r}); check the spelling"
    if error["type"] == "missing":
        return f"{source}: {loc}: required key is missing"
    return f"{source}: {loc} = {error['input']!r}: {error['msg']}"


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

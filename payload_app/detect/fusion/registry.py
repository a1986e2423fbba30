"""The fusion-operator registry: name -> factory building a :class:`FusionBlock`.

A factory is called as ``factory(channels, num_heads=..., form=..., **options)`` and returns a
module that preserves stride and width (see :class:`payload_app.detect.fusion.base.FusionBlock`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from payload_app.detect.fusion.base import FORMS, FusionBlock

FusionFactory = Callable[..., FusionBlock]
F = TypeVar("F", bound=FusionFactory)

FUSIONS: dict[str, FusionFactory] = {}
"""Registered fusion operators by name (``mage_bite``, ``mage``, ``bite``, ``cssa``, ``gaff``)."""


def register_fusion(name: str) -> Callable[[F], F]:
    """Class/function decorator adding a fusion factory to :data:`FUSIONS` under ``name``."""

    def deco(factory: F) -> F:
        if name in FUSIONS:
            raise ValueError(f"fusion {name!r} is already registered")
        FUSIONS[name] = factory
        return factory

    return deco


def build_fusion(name: str, channels: int, *, num_heads: int, form: str, **options: Any) -> FusionBlock:
    """Instantiate fusion ``name`` for a stage with ``channels`` channels and ``num_heads`` heads."""
    if name not in FUSIONS:
        raise ValueError(f"unknown fusion {name!r}; allowed: {', '.join(sorted(FUSIONS))}")
    if form not in FORMS:
        raise ValueError(f"unknown form {form!r}; allowed: {', '.join(FORMS)}")
    try:
        return FUSIONS[name](channels, num_heads=num_heads, form=form, **options)
    except TypeError as exc:
        raise ValueError(f"bad options {options!r} for fusion {name!r}: {exc}") from None

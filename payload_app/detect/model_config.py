"""``ModelConfig``: everything :func:`payload_app.detect.model.build_detector` needs.

A frozen pydantic model (unknown keys rejected), so a checkpoint can store it as a plain dict
(:meth:`ModelConfig.to_dict`) and validate it again on load (:meth:`ModelConfig.from_dict`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import ConfigDict, Field, ValidationError, field_validator

from payload_app.settings_base import Settings

MODALITY_NAMES: tuple[str, ...] = ("rgb", "thermal", "event")
MODALITY_SUBSETS: tuple[tuple[str, ...], ...] = (
    ("rgb", "thermal", "event"),
    ("rgb", "thermal"),
    ("thermal", "event"),
    ("rgb", "event"),
    ("rgb",),
    ("thermal",),
    ("event",),
)
"""The modality subsets a detector can be built for (order normalized to rgb, thermal, event)."""


class ModelConfigError(ValueError):
    """A detector configuration that does not validate; the message names every bad key."""


class ModelConfig(Settings):
    """Architecture and inference settings of one detector (defaults: the paper's MiT-B1 model).

    ``stages`` are 1-based fusion hooks (s1..s4). ``form`` is ``reference`` (the authors' code
    structure, default: it is what the published numbers and parameter counts come from) or
    ``paper`` (the equations as written). ``resize`` is ``native`` (no resize; 301x391 padded
    to 320x416) or ``torchvision800`` (the published code's min_size=800 resize).
    ``streams`` is ``dual`` (RGB | thermal+event) or ``triple`` (RGB | thermal | event).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True, protected_namespaces=())

    backbone: str = "mit_b1"
    fusion: str = "mage_bite"
    stages: tuple[int, ...] = (1, 2, 3, 4)
    form: Literal["reference", "paper"] = "reference"
    modalities: tuple[str, ...] = MODALITY_NAMES
    streams: Literal["dual", "triple"] = "dual"
    fusion_options: dict[str, Any] = Field(default_factory=dict)
    num_classes: int = Field(2, ge=2)
    fpn_channels: int = Field(256, ge=8)
    box_head_dim: int = Field(1024, ge=8)
    drop_path_rate: float = Field(0.1, ge=0.0, lt=1.0)
    resize: Literal["native", "torchvision800"] = "native"
    rpn_pre_nms_top_n_test: int = Field(1000, ge=1)
    rpn_post_nms_top_n_test: int = Field(1000, ge=1)
    rpn_pre_nms_top_n_train: int = Field(2000, ge=1)
    rpn_post_nms_top_n_train: int = Field(2000, ge=1)
    box_batch_size_per_image: int = Field(512, ge=1)
    box_detections_per_img: int = Field(100, ge=1)
    box_nms_thresh: float = Field(0.5, gt=0.0, le=1.0)
    min_score: float = Field(0.05, ge=0.0, le=1.0)

    @field_validator("backbone")
    @classmethod
    def _known_backbone(cls, value: str) -> str:
        from payload_app.detect.mit import mit_spec

        mit_spec(value)
        return value

    @field_validator("fusion")
    @classmethod
    def _known_fusion(cls, value: str) -> str:
        from payload_app.detect.fusion import FUSIONS

        if value not in FUSIONS:
            raise ValueError(f"unknown fusion {value!r}; allowed: {', '.join(sorted(FUSIONS))}")
        return value

    @field_validator("stages")
    @classmethod
    def _valid_stages(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        from payload_app.detect.backbone import check_stages

        if not value:
            raise ValueError("at least one fusion stage is required (a subset of 1, 2, 3, 4)")
        return check_stages(value)

    @field_validator("modalities", mode="before")
    @classmethod
    def _valid_modalities(cls, value: Any) -> tuple[str, ...]:
        names = value.replace("+", ",").split(",") if isinstance(value, str) else list(value)
        names = [str(n).strip().lower() for n in names if str(n).strip()]
        ordered = tuple(m for m in MODALITY_NAMES if m in names)
        if set(names) - set(MODALITY_NAMES) or ordered not in MODALITY_SUBSETS:
            allowed = "; ".join("+".join(s) for s in MODALITY_SUBSETS)
            raise ValueError(f"unsupported modalities {value!r}; allowed subsets: {allowed}")
        return ordered

    @property
    def layout(self) -> str:
        """Stream layout of the backbone: one stream for a single modality (``single`` for RGB,
        ``single_thermal``, ``single_event``), else ``streams``."""
        if len(self.modalities) == 1:
            return {"rgb": "single", "thermal": "single_thermal", "event": "single_event"}[self.modalities[0]]
        return self.streams

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of primitives and lists (safe for ``torch.load(weights_only=True)``)."""
        data = self.model_dump()
        data["stages"] = list(self.stages)
        data["modalities"] = list(self.modalities)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """Validate a stored dict; :class:`ModelConfigError` lists each bad key."""
        try:
            return cls.model_validate(dict(data))
        except ValidationError as exc:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in e['loc']) or '(top level)'}: {e['msg']}" for e in exc.errors()
            )
            raise ModelConfigError(f"invalid detector config: {problems}") from None

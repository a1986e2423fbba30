"""The tri-modal fused detector: multi-stream MiT + fusion -> torchvision FPN -> Faster R-CNN.

Input contract (torchvision semantics): ``model(images, targets=None, modality_mask=None)``
with ``images`` a list of float tensors (5, H, W) in [0, 1] (RGB 0-2, thermal 3, event 4; the
common plane is 301 x 391). In training mode ``targets`` (list of dicts with ``boxes``
(N, 4) xyxy pixels and ``labels`` (N,) int64) is required and a dict of losses is returned; in
eval mode a list of dicts ``boxes``/``labels``/``scores`` in input pixels is returned.
``modality_mask`` masks failed sensors for this call on top of the configured modalities.

Neck and head: torchvision ``FeaturePyramidNetwork`` (``fpn_channels``, ``LastLevelMaxPool``
'pool' level: 5 levels), anchors (32,)..(512,) x ratios (0.5, 1, 2), ``MultiScaleRoIAlign``
over '0'..'3' + 'pool' (7 x 7, sampling ratio 2), ``TwoMLPHead`` (``box_head_dim``).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn
from torchvision.models.detection import FasterRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.transform import GeneralizedRCNNTransform
from torchvision.ops import FeaturePyramidNetwork, MultiScaleRoIAlign
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

from payload_app.detect.backbone import MultiStreamBackbone
from payload_app.detect.model_config import ModelConfig
from payload_app.detect.normalize import DEFAULT_MEAN5, DEFAULT_STD5, channel_keep, check_mean_std, mask_absent
from payload_app.types import Modality

ANCHOR_SIZES: tuple[tuple[int], ...] = ((32,), (64,), (128,), (256,), (512,))
ANCHOR_RATIOS: tuple[float, ...] = (0.5, 1.0, 2.0)
ROI_LEVELS: list[str] = ["0", "1", "2", "3", "pool"]
SIZE_DIVISIBLE = 32


class FusedTransform(GeneralizedRCNNTransform):
    """Normalize with 5-channel mean/std buffers, pad to multiples of 32; resize only if asked.

    ``resize="native"``: no resizing (301 x 391 -> padded 320 x 416). ``"torchvision800"``:
    torchvision's default (shorter side 800, longer at most 1333), as in the published code.
    """

    def __init__(self, *, resize: str = "native") -> None:
        super().__init__(800, 1333, list(DEFAULT_MEAN5), list(DEFAULT_STD5), size_divisible=SIZE_DIVISIBLE)
        self.resize_mode = resize
        self.register_buffer("channel_mean", torch.tensor(DEFAULT_MEAN5))
        self.register_buffer("channel_std", torch.tensor(DEFAULT_STD5))

    def normalize(self, image: Tensor) -> Tensor:
        mean: Tensor = self.channel_mean
        std: Tensor = self.channel_std
        return (image - mean.to(image.dtype)[:, None, None]) / std.to(image.dtype)[:, None, None]

    def resize(
        self, image: Tensor, target: dict[str, Tensor] | None = None
    ) -> tuple[Tensor, dict[str, Tensor] | None]:
        if self.resize_mode == "native":
            return image, target
        return super().resize(image, target)


class FeaturePyramidBackbone(nn.Module):
    """Multi-stream body then FPN: (B, 5, H, W) -> ``{'0','1','2','3','pool'}`` maps."""

    def __init__(self, body: MultiStreamBackbone, out_channels: int) -> None:
        super().__init__()
        self.body = body
        self.fpn = FeaturePyramidNetwork(body.out_channels_list, out_channels, extra_blocks=LastLevelMaxPool())
        self.out_channels = out_channels

    def forward(self, x: Tensor) -> OrderedDict[str, Tensor]:
        out: OrderedDict[str, Tensor] = self.fpn(self.body(x))
        return out


def check_images(images: Sequence[Tensor]) -> None:
    """Raise ``ValueError``/``TypeError`` unless ``images`` is a non-empty list of (5, H, W) floats."""
    if isinstance(images, Tensor) or not isinstance(images, (list, tuple)) or not images:
        raise TypeError("images must be a non-empty list of (5, H, W) float tensors in [0, 1]")
    for i, img in enumerate(images):
        if not isinstance(img, Tensor) or img.dim() != 3 or img.shape[0] != 5:
            shape = tuple(img.shape) if isinstance(img, Tensor) else type(img).__name__
            raise ValueError(f"images[{i}] must be (5, H, W) (RGB, thermal, event), got {shape}")
        if not img.is_floating_point():
            raise ValueError(f"images[{i}] must be float in [0, 1], got dtype {img.dtype}; divide uint8 by 255")
        if min(img.shape[-2:]) < SIZE_DIVISIBLE:
            raise ValueError(f"images[{i}] is {tuple(img.shape[-2:])}; H and W must be >= {SIZE_DIVISIBLE}")


def check_targets(targets: Sequence[dict[str, Tensor]] | None, count: int) -> None:
    """Raise ``ValueError`` unless there is one target dict with boxes (N, 4) and labels (N,) per image."""
    if targets is None or len(targets) != count:
        got = "None" if targets is None else len(targets)
        raise ValueError(f"training needs one target dict per image ({count}), got {got}")
    for i, t in enumerate(targets):
        boxes, labels = t.get("boxes"), t.get("labels")
        if not isinstance(boxes, Tensor) or boxes.dim() != 2 or boxes.shape[-1] != 4:
            raise ValueError(f"targets[{i}]['boxes'] must be a (N, 4) float tensor (xyxy pixels)")
        if not isinstance(labels, Tensor) or labels.shape != boxes.shape[:1]:
            raise ValueError(f"targets[{i}]['labels'] must be a (N,) int64 tensor matching boxes")
        if boxes.numel() and bool((boxes[:, 2:] <= boxes[:, :2]).any()):
            raise ValueError(f"targets[{i}] has a degenerate box (x_max <= x_min or y_max <= y_min)")


class TriModalFasterRCNN(FasterRCNN):
    """torchvision Faster R-CNN on the fused multi-stream backbone (see the module docstring)."""

    transform: FusedTransform

    def __init__(self, config: ModelConfig) -> None:
        body = MultiStreamBackbone(
            backbone=config.backbone,
            fusion=config.fusion,
            stages=config.stages,
            form=config.form,
            layout=config.layout,
            drop_path_rate=config.drop_path_rate,
            fusion_options=dict(config.fusion_options),
        )
        backbone = FeaturePyramidBackbone(body, config.fpn_channels)
        resolution = 7
        super().__init__(
            backbone,
            num_classes=None,
            rpn_anchor_generator=AnchorGenerator(ANCHOR_SIZES, (ANCHOR_RATIOS,) * len(ANCHOR_SIZES)),
            box_roi_pool=MultiScaleRoIAlign(ROI_LEVELS, output_size=resolution, sampling_ratio=2),
            box_head=TwoMLPHead(config.fpn_channels * resolution**2, config.box_head_dim),
            box_predictor=FastRCNNPredictor(config.box_head_dim, config.num_classes),
            rpn_pre_nms_top_n_train=config.rpn_pre_nms_top_n_train,
            rpn_post_nms_top_n_train=config.rpn_post_nms_top_n_train,
            rpn_pre_nms_top_n_test=config.rpn_pre_nms_top_n_test,
            rpn_post_nms_top_n_test=config.rpn_post_nms_top_n_test,
            box_batch_size_per_image=config.box_batch_size_per_image,
            box_detections_per_img=config.box_detections_per_img,
            box_score_thresh=config.min_score,
            box_nms_thresh=config.box_nms_thresh,
        )
        self.transform = FusedTransform(resize=config.resize)
        self.config = config
        self.modalities = Modality.parse(list(config.modalities))

    def set_normalization(self, mean5: Sequence[float], std5: Sequence[float]) -> None:
        """Set per-channel mean/std (R, G, B, T, E; on [0, 1] values); stored in the state dict."""
        mean, std = check_mean_std(mean5, std5)
        with torch.no_grad():
            self.transform.channel_mean.copy_(torch.tensor(mean))
            self.transform.channel_std.copy_(torch.tensor(std))
        self.transform.image_mean, self.transform.image_std = mean, std

    @property
    def normalization(self) -> tuple[list[float], list[float]]:
        """Current (mean5, std5) as float lists."""
        return self.transform.channel_mean.tolist(), self.transform.channel_std.tolist()

    def set_proposals(self, *, pre_nms_top_n: int, post_nms_top_n: int) -> None:
        """Change the test-time RPN proposal counts (before / after NMS) in place."""
        if pre_nms_top_n < 1 or post_nms_top_n < 1:
            raise ValueError(f"proposal counts must be >= 1, got {pre_nms_top_n}, {post_nms_top_n}")
        self.rpn._pre_nms_top_n["testing"] = pre_nms_top_n
        self.rpn._post_nms_top_n["testing"] = post_nms_top_n

    def effective_modalities(self, modality_mask: Modality | None = None) -> Modality:
        """Configured modalities, restricted by a per-call mask when one is given."""
        return self.modalities if modality_mask is None else self.modalities & Modality(modality_mask)

    def forward(  # type: ignore[override]
        self,
        images: list[Tensor],
        targets: list[dict[str, Tensor]] | None = None,
        modality_mask: Modality | None = None,
    ) -> Any:
        check_images(images)
        if self.training:
            check_targets(targets, len(images))
        keep = channel_keep(self.effective_modalities(modality_mask))
        images = [mask_absent(img, keep, self.transform.channel_mean) for img in images]
        original_sizes = [(int(img.shape[-2]), int(img.shape[-1])) for img in images]
        image_list, targets = self.transform(images, targets)
        features = self.backbone(image_list.tensors)
        proposals, proposal_losses = self.rpn(image_list, features, targets)
        detections, detector_losses = self.roi_heads(features, proposals, image_list.image_sizes, targets)
        if self.training:
            return {**detector_losses, **proposal_losses}
        return self.transform.postprocess(detections, image_list.image_sizes, original_sizes)


def build_from_config(config: ModelConfig) -> TriModalFasterRCNN:
    """Build the detector described by ``config`` (randomly initialized)."""
    return TriModalFasterRCNN(config)


def build_detector(
    *,
    backbone: str = "mit_b1",
    fusion: str = "mage_bite",
    stages: Sequence[int] = (1, 2, 3, 4),
    form: str = "reference",
    modalities: Sequence[str] = ("rgb", "thermal", "event"),
    streams: str = "dual",
    fusion_options: dict[str, Any] | None = None,
    num_classes: int = 2,
    fpn_channels: int = 256,
    box_head_dim: int = 1024,
    drop_path_rate: float = 0.1,
    resize: str = "native",
    rpn_pre_nms_top_n_test: int = 1000,
    rpn_post_nms_top_n_test: int = 1000,
    rpn_pre_nms_top_n_train: int = 2000,
    rpn_post_nms_top_n_train: int = 2000,
    box_batch_size_per_image: int = 512,
    box_detections_per_img: int = 100,
    box_nms_thresh: float = 0.5,
    min_score: float = 0.05,
) -> TriModalFasterRCNN:
    """Tri-modal fused Faster R-CNN (torchvision-style builder; untrained weights).

    Args:
        backbone: ``mit_b0`` .. ``mit_b5`` or a small CPU variant (``mit_tiny``, ``mit_small``).
        fusion: registered fusion operator (``mage_bite``, ``mage``, ``bite``, ``cssa``, ``gaff``).
        stages: 1-based fusion hooks, a subset of (1, 2, 3, 4).
        form: ``reference`` (authors' code, default) or ``paper`` (equations as written).
        modalities: one of the subsets in :data:`payload_app.detect.model_config.MODALITY_SUBSETS`.
        streams: ``dual`` (RGB | thermal+event) or ``triple`` (RGB | thermal | event).
        fusion_options: operator options (CSSA ``tau``; GAFF ``se_ratio``, ``guidance``, ``merge``).
        num_classes: including background (2 = background + vehicle).
        resize: ``native`` (no resize, pad to 32) or ``torchvision800`` (published code's path).
        min_score: box score threshold of the RoI head.

    Raises:
        ModelConfigError: a bad value (the message names it and what is allowed).
    """
    config = ModelConfig.from_dict(
        dict(
            backbone=backbone,
            fusion=fusion,
            stages=tuple(stages),
            form=form,
            modalities=tuple(modalities),
            streams=streams,
            fusion_options=dict(fusion_options or {}),
            num_classes=num_classes,
            fpn_channels=fpn_channels,
            box_head_dim=box_head_dim,
            drop_path_rate=drop_path_rate,
            resize=resize,
            rpn_pre_nms_top_n_test=rpn_pre_nms_top_n_test,
            rpn_post_nms_top_n_test=rpn_post_nms_top_n_test,
            rpn_pre_nms_top_n_train=rpn_pre_nms_top_n_train,
            rpn_post_nms_top_n_train=rpn_post_nms_top_n_train,
            box_batch_size_per_image=box_batch_size_per_image,
            box_detections_per_img=box_detections_per_img,
            box_nms_thresh=box_nms_thresh,
            min_score=min_score,
        )
    )
    return build_from_config(config)

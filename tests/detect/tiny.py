"""A tiny detector configuration for the training and evaluation tests (test-only; moved out of
``payload_app.detect.train``)."""

from __future__ import annotations

from typing import Any

from payload_app.detect.model_config import ModelConfig


def tiny_cpu_config(**overrides: Any) -> ModelConfig:
    """A ~1.8 M-parameter model at well under 0.1 s a step on small inputs, for tests.

    The ``test_tiny`` preset with a 16-channel FPN and 50 training proposals (it learns the
    toy data in a dozen steps; the preset's 20 proposals learn more slowly).
    """
    from payload_app.detect.presets import preset

    tuned: dict[str, Any] = dict(
        fpn_channels=16,
        box_head_dim=32,
        drop_path_rate=0.0,
        rpn_pre_nms_top_n_train=100,
        rpn_post_nms_top_n_train=50,
        rpn_pre_nms_top_n_test=100,
        rpn_post_nms_top_n_test=50,
        box_detections_per_img=100,
        min_score=0.05,
    )
    return ModelConfig.from_dict(preset("test_tiny", **{**tuned, **overrides}))

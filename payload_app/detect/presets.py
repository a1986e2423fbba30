"""Named detector configurations (keyword arguments of :func:`build_detector`).

* ``paper_b1`` / ``paper_b0``: the paper's models (MAGE+BiTE at s1-s4, reference form).
* ``cpu_small``: a ~3 M-parameter tri-modal variant that trains on a 2-core CPU in minutes
  (MiT-small dims, FPN 64, box head 256, 200 proposals); train it at reduced resolution.
* ``test_tiny``: a ~0.3 M-parameter model with few proposals for unit tests.
"""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    "paper_b1": {"backbone": "mit_b1"},
    "paper_b0": {"backbone": "mit_b0"},
    "cpu_small": {
        "backbone": "mit_small",
        "fpn_channels": 64,
        "box_head_dim": 256,
        "rpn_pre_nms_top_n_test": 200,
        "rpn_post_nms_top_n_test": 200,
        "rpn_pre_nms_top_n_train": 400,
        "rpn_post_nms_top_n_train": 200,
        "box_batch_size_per_image": 128,
        "drop_path_rate": 0.0,
    },
    "test_tiny": {
        "backbone": "mit_tiny",
        "fpn_channels": 32,
        "box_head_dim": 64,
        "rpn_pre_nms_top_n_test": 50,
        "rpn_post_nms_top_n_test": 20,
        "rpn_pre_nms_top_n_train": 50,
        "rpn_post_nms_top_n_train": 20,
        "box_batch_size_per_image": 32,
        "box_detections_per_img": 20,
        "min_score": 0.0,
    },
}


def preset(name: str, **overrides: Any) -> dict[str, Any]:
    """Keyword arguments of preset ``name`` with ``overrides`` applied."""
    if name not in PRESETS:
        raise ValueError(f"unknown detector preset {name!r}; allowed: {', '.join(PRESETS)}")
    return {**PRESETS[name], **overrides}

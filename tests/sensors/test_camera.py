"""RawFrame validation: each bad image names what is allowed."""

from __future__ import annotations

import numpy as np
import pytest

from payload_app.sensors.camera import RawFrame
from payload_app.types import Modality


def test_valid_frames_of_each_modality() -> None:
    RawFrame(Modality.RGB, 1, np.zeros((4, 5, 3), np.uint8), 0)
    RawFrame(Modality.THERMAL, 1, np.zeros((4, 5), np.uint16), 0)
    RawFrame(Modality.THERMAL, 1, np.zeros((4, 5), np.uint8), 0)
    RawFrame(Modality.EVENT, 1, np.zeros((4, 5), np.uint8), 0)


@pytest.mark.parametrize(
    ("modality", "image", "needle"),
    [
        (Modality.RGB, np.zeros((4, 5), np.uint8), "(H, W, 3) uint8"),
        (Modality.RGB, np.zeros((4, 5, 3), np.float32), "(H, W, 3) uint8"),
        (Modality.THERMAL, np.zeros((4, 5), np.int32), "uint8 or uint16"),
        (Modality.EVENT, np.zeros((0, 5), np.uint8), "(H, W) uint8"),
        (Modality.ALL, np.zeros((4, 5), np.uint8), "one of RGB, THERMAL, EVENT"),
    ],
)
def test_bad_frames_are_rejected(modality: Modality, image: np.ndarray, needle: str) -> None:
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        RawFrame(modality, 1, image, 0)

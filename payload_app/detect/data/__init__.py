"""The paper's dataset layout: reading, validation, splits, normalization statistics.

Layout (one directory ``DIR``)::

    DIR/images/frame_NNNNN.npy   (H, W, 5) uint8: RGB 0-2, thermal 3, event 4
    DIR/labels/frame_NNNNN.txt   YOLO lines "class xc yc w h", normalized to [0, 1]
    DIR/train.txt, val.txt, test.txt   optional: one frame per line (stem or path)
    DIR/manifest.json            optional: per-frame tags (day/night, sequence)

Scanning validates every frame once (image header via a memory map, labels fully) and
collects every problem in a :class:`DatasetReport` naming the file; bad frames are skipped,
bad boxes clipped or dropped, so an epoch never crashes on bad data. Boxes are held in
pixels of the image plane (u right, v down, xyxy, pixel edges: a box covering the whole image
is ``[0, 0, W, H]``). YOLO class ``k`` becomes torchvision label ``k + 1`` (0 is background).

Modules: :mod:`.layout` (constants), :mod:`.frames` (YOLO labels, images), :mod:`.report`
(issues found), :mod:`.index` (:class:`DatasetIndex`), :mod:`.splits`, :mod:`.stats` (channel
statistics), :mod:`.dataset` (the torch ``Dataset``). The names below are re-exported.
"""

from __future__ import annotations

from payload_app.detect.data.dataset import DetectionDataset, Target, collate_detection
from payload_app.detect.data.frames import (
    FrameRecord,
    frame_condition,
    frame_number,
    frame_sort_key,
    load_image,
    parse_yolo_labels,
    read_image_header,
)
from payload_app.detect.data.index import DatasetIndex
from payload_app.detect.data.layout import (
    CLIP_REPORT_PX,
    IMAGENET_MEAN_RGB,
    IMAGENET_STD_RGB,
    MIN_BOX_SIDE_PX,
    NUM_CHANNELS,
    SPLIT_NAMES,
    Condition,
)
from payload_app.detect.data.report import ISSUE_KINDS, DataIssue, DatasetReport
from payload_app.detect.data.splits import SplitMode, SplitSpec, resolve_splits, split_frames
from payload_app.detect.data.stats import ChannelStats, NormalizationMode, compute_channel_stats

__all__ = [
    "CLIP_REPORT_PX",
    "IMAGENET_MEAN_RGB",
    "IMAGENET_STD_RGB",
    "ISSUE_KINDS",
    "MIN_BOX_SIDE_PX",
    "NUM_CHANNELS",
    "SPLIT_NAMES",
    "ChannelStats",
    "Condition",
    "DataIssue",
    "DatasetIndex",
    "DatasetReport",
    "DetectionDataset",
    "FrameRecord",
    "NormalizationMode",
    "SplitMode",
    "SplitSpec",
    "Target",
    "collate_detection",
    "compute_channel_stats",
    "frame_condition",
    "frame_number",
    "frame_sort_key",
    "load_image",
    "parse_yolo_labels",
    "read_image_header",
    "resolve_splits",
    "split_frames",
]

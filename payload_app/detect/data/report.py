"""What scanning a dataset found: one :class:`DataIssue` per problem, in a :class:`DatasetReport`."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass


@dataclass(frozen=True)
class DataIssue:
    """One problem found in the dataset: which file, what kind, and details."""

    path: str
    kind: str
    detail: str

    def __str__(self) -> str:
        return f"{self.path}: {self.kind}: {self.detail}"


ISSUE_KINDS: tuple[str, ...] = (
    "missing_label_file",  # image without label file (frame skipped or kept empty)
    "orphan_label_file",  # label file without image (ignored)
    "corrupt_image",  # np.load failed / truncated file (frame skipped)
    "bad_image_shape",  # not (H, W, 5) (frame skipped)
    "bad_image_dtype",  # not uint8 (frame skipped)
    "unreadable_label_file",  # I/O or decoding error (frame skipped)
    "bad_label_line",  # wrong field count, non-numeric, non-finite (line skipped)
    "unknown_class",  # class id outside 0..num_classes-1 (line skipped)
    "box_clipped",  # box partly outside the image (clipped)
    "box_dropped",  # box outside the image or degenerate (dropped)
    "empty_labels",  # label file with no boxes (frame kept as a negative)
    "unknown_split_entry",  # a split file names a frame that is not usable
    "bad_manifest",  # manifest unreadable or of an unknown shape (tags ignored)
)


@dataclass(frozen=True)
class DatasetReport:
    """Summary of a dataset scan: what was found, what is usable, and every issue."""

    root: str
    frames_found: int
    frames_usable: int
    boxes_usable: int
    issues: tuple[DataIssue, ...] = ()

    def counts(self) -> dict[str, int]:
        """Number of issues per kind (only kinds that occurred)."""
        return dict(Counter(issue.kind for issue in self.issues))

    def summary(self, max_lines: int = 20) -> str:
        lines = [
            f"dataset {self.root}: {self.frames_usable}/{self.frames_found} frames usable, {self.boxes_usable} boxes"
        ]
        for kind, n in sorted(self.counts().items()):
            lines.append(f"  {kind}: {n}")
        for issue in self.issues[:max_lines]:
            lines.append(f"  - {issue}")
        if len(self.issues) > max_lines:
            lines.append(f"  ... {len(self.issues) - max_lines} more issues")
        return "\n".join(lines)

"""Train/val/test splits: from files, random, or by sequence blocks with guard frames."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from payload_app.detect.data.frames import frame_sort_key
from payload_app.detect.data.index import DatasetIndex
from payload_app.detect.data.layout import SPLIT_NAMES

SplitMode = Literal["auto", "files", "random", "sequence"]


@dataclass(frozen=True)
class SplitSpec:
    """How to split frames.

    ``mode``: ``"files"`` uses the split files; ``"random"`` is the published code's per-frame
    shuffle (adjacent, nearly identical frames leak across splits); ``"sequence"`` assigns
    contiguous blocks (a manifest ``sequence`` tag, else ``block_len`` consecutive frames) and
    drops ``guard_frames`` at every block edge that borders another split; ``"auto"`` uses the
    split files when present, else ``"sequence"``.
    """

    mode: SplitMode = "auto"
    fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    block_len: int = 50
    guard_frames: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "files", "random", "sequence"):
            raise ValueError(f"split mode {self.mode!r}; allowed auto, files, random, sequence")
        if len(self.fractions) != 3 or any(f < 0 for f in self.fractions) or sum(self.fractions) <= 0:
            raise ValueError(f"split fractions {self.fractions}; need three non-negative numbers, sum > 0")
        if self.block_len < 1:
            raise ValueError(f"block_len={self.block_len}; must be >= 1")
        if self.guard_frames < 0:
            raise ValueError(f"guard_frames={self.guard_frames}; must be >= 0")


def _allocate(n_units: int, sizes: Sequence[int], fractions: Sequence[float]) -> list[int]:
    """Split index per unit (units already shuffled), filling splits by frame fraction."""
    total = sum(sizes)
    shares = np.asarray(fractions, dtype=float) / float(sum(fractions))
    targets = shares * total
    filled = np.zeros(3)
    out: list[int] = []
    for i in range(n_units):
        deficit = targets - filled
        k = int(np.argmax(deficit))
        out.append(k)
        filled[k] += sizes[i]
    return out


def split_frames(
    stems: Sequence[str],
    spec: SplitSpec,
    *,
    sequence_of: Mapping[str, Any] | None = None,
) -> dict[str, list[str]]:
    """Split ``stems`` (in sequence order) into train/val/test per ``spec`` (random/sequence).

    ``sequence_of`` maps a stem to its recording sequence id (from the manifest); when given
    for every stem, whole sequences are the units of the sequence split.
    """
    rng = np.random.default_rng(spec.seed)
    ordered = sorted(stems, key=frame_sort_key)
    if spec.mode == "random":
        perm = rng.permutation(len(ordered))
        which = _allocate(len(ordered), [1] * len(ordered), spec.fractions)
        assign = {ordered[int(p)]: which[i] for i, p in enumerate(perm)}
        return {name: [s for s in ordered if assign[s] == k] for k, name in enumerate(SPLIT_NAMES)}
    if spec.mode != "sequence":
        raise ValueError(f"split_frames handles modes 'random' and 'sequence', not {spec.mode!r}")
    if sequence_of is not None and all(s in sequence_of for s in ordered):
        unit_ids: list[Any] = []
        units: list[list[str]] = []
        for s in ordered:
            if not unit_ids or sequence_of[s] != unit_ids[-1]:
                unit_ids.append(sequence_of[s])
                units.append([])
            units[-1].append(s)
    else:
        units = [ordered[i : i + spec.block_len] for i in range(0, len(ordered), spec.block_len)]
    perm = rng.permutation(len(units))
    which = _allocate(len(units), [len(units[int(p)]) for p in perm], spec.fractions)
    unit_split = [0] * len(units)
    for i, p in enumerate(perm):
        unit_split[int(p)] = which[i]
    out: dict[str, list[str]] = {name: [] for name in SPLIT_NAMES}
    g = spec.guard_frames
    for u, frames in enumerate(units):
        lo, hi = 0, len(frames)
        if g and u > 0 and unit_split[u - 1] != unit_split[u]:
            lo = g
        if g and u + 1 < len(units) and unit_split[u + 1] != unit_split[u]:
            hi = len(frames) - g
        out[SPLIT_NAMES[unit_split[u]]].extend(frames[lo:hi])
    return out


def resolve_splits(index: DatasetIndex, spec: SplitSpec) -> dict[str, list[str]]:
    """Train/val/test stems for ``index``: split files (mode files/auto) or computed splits."""
    if spec.mode in ("files", "auto"):
        from_files = index.split_file_stems()
        if from_files is not None:
            return from_files
        if spec.mode == "files":
            raise FileNotFoundError(f"{index.root}: split mode 'files' but no train.txt/val.txt/test.txt")
        spec = SplitSpec("sequence", spec.fractions, spec.block_len, spec.guard_frames, spec.seed)
    sequence_of = {s: r.tags.get("sequence", r.tags.get("sequence_id")) for s, r in index.records.items()}
    has_sequences = all(v is not None for v in sequence_of.values())
    return split_frames(index.stems, spec, sequence_of=sequence_of if has_sequences else None)

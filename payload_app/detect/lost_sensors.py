"""A detector's lost-sensor table: the same frames evaluated with each camera blanked in turn.

A failed sensor reaches the model as a blanked modality (the normalization mean, the tensor
``eval --without`` and the trainer's modality dropout both feed). The table evaluates one
checkpoint on one split under every input condition that leaves it something to see:

* ``all modalities`` (every modality of the model),
* ``without rgb`` / ``without thermal`` / ``without event`` (one lost),
* ``rgb only`` (thermal and event lost; a tri-modal model only).

For each: COCO mAP and mAP50 over all frames and by day and night, the share of the full
model's mAP50 each loss keeps, and for one lost modality what losing it costs at night (mAP50
points; negative: the model does better without it). Metrics are fractions in [0, 1] as in
:mod:`payload_app.detect.evaluate`; the Markdown table prints percent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from payload_app.detect.evaluate import CocoMetrics, EvalResult, FrameMask, evaluate_checkpoint_without

FULL = "all modalities"
CONDITIONS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (FULL, ()),
    ("without rgb", ("rgb",)),
    ("without thermal", ("thermal",)),
    ("without event", ("event",)),
    ("rgb only", ("thermal", "event")),
)
"""(name, modalities blanked) in table order."""


def conditions_for(modalities: Sequence[str]) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """The conditions a model with ``modalities`` can be asked: each blanks only modalities it has
    and leaves it at least one."""
    have = set(modalities)
    tri_modal = have == {"rgb", "thermal", "event"}
    return tuple((name, lost) for name, lost in CONDITIONS
                 if set(lost) <= have and have - set(lost) and (name != "rgb only" or tri_modal))


def _map50(m: CocoMetrics | None) -> float | None:
    return None if m is None else m.map50


@dataclass(frozen=True)
class LostSensorTable:
    """Per condition (:data:`CONDITIONS` order) its evaluation; ``split`` and ``frames`` are shared."""

    results: dict[str, EvalResult]
    split: str
    frames: int
    gated_frames: int = 0
    """Frames evaluated without a modality their own sensor could not deliver (``frame_mask``)."""

    def kept_share(self, name: str) -> float | None:
        """mAP50 of ``name`` over the full model's (all frames); None where either is undefined."""
        full, this = _map50(self.results[FULL].overall), _map50(self.results[name].overall)
        return None if full is None or this is None or full == 0 else this / full

    def night_cost(self, name: str) -> float | None:
        """Night mAP50 of the full model less that of ``name`` (a fraction; > 0: the loss hurts)."""
        full = _map50(self.results[FULL].by_condition.get("night"))
        this = _map50(self.results[name].by_condition.get("night"))
        return None if full is None or this is None else full - this

    def to_dict(self) -> dict[str, Any]:
        def cell(m: CocoMetrics | None) -> dict[str, float | None]:
            return {"map50": None if m is None else m.map50, "map": None if m is None else m.map}

        rows: dict[str, dict[str, Any]] = {}
        for name, result in self.results.items():
            rows[name] = {"all": cell(result.overall), "day": cell(result.by_condition.get("day")),
                          "night": cell(result.by_condition.get("night"))}
            if name != FULL:
                rows[name] |= {"kept_share": self.kept_share(name), "night_cost": self.night_cost(name)}
        return {"split": self.split, "frames": self.frames, "gated_frames": self.gated_frames, "conditions": rows}

    def to_markdown(self, title: str) -> str:
        def pct(v: float | None) -> str:
            return "n/a" if v is None else f"{100.0 * v:.1f}"

        lines = [f"### {title}", "",
                 "| input | mAP50 all | day | night | mAP all | kept of full mAP50 | night cost (points) |",
                 "|---|---|---|---|---|---|---|"]
        for name, r in self.results.items():
            day, night = r.by_condition.get("day"), r.by_condition.get("night")
            kept = "" if name == FULL else pct(self.kept_share(name)) + " %"
            cost = self.night_cost(name) if name != FULL else None
            lines.append(f"| {name} | {pct(r.overall.map50)} | {pct(_map50(day))} | {pct(_map50(night))} | "
                         f"{pct(r.overall.map)} | {kept} | {'' if cost is None else f'{100.0 * cost:+.1f}'} |")
        lines += ["", "Kept: the condition's mAP50 over the full model's (all frames). Night cost: the full "
                  "model's night mAP50 less the condition's (negative: better without that sensor)."]
        return "\n".join(lines) + "\n"


def lost_sensor_table(checkpoint: str | Path, data_dir: str | Path, *, split: str = "test",
                      device: Any = "cpu", batch_size: int = 2,
                      input_size_hw: tuple[int, int] | None = None,
                      frame_mask: FrameMask | None = None) -> LostSensorTable:
    """Evaluate ``checkpoint`` on ``data_dir``'s ``split`` under every condition its modalities
    allow (:func:`conditions_for`): the split indexed and the model built once for every condition
    (its checkpoint read once more first, for its modalities). ``frame_mask`` applies under every
    condition (a frame's own unusable sensor). Raises what
    :func:`~payload_app.detect.evaluate.evaluate_checkpoint` raises."""
    from payload_app.detect.checkpoint import load_checkpoint

    conditions = conditions_for(load_checkpoint(checkpoint).config.modalities)
    evals = evaluate_checkpoint_without(checkpoint, data_dir, [lost for _, lost in conditions], split=split,
                                        device=device, batch_size=batch_size, input_size_hw=input_size_hw,
                                        frame_mask=frame_mask)
    return LostSensorTable({name: ev.result for (name, _), ev in zip(conditions, evals, strict=True)},
                           evals[0].split, evals[0].frames, evals[0].gated_frames)

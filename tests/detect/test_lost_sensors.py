"""The lost-sensor table's arithmetic and the conditions each model can be asked (the evaluation
itself runs through the CLI in test_eval_cli)."""

from __future__ import annotations

import pytest

from payload_app.detect.evaluate import CocoMetrics, EvalResult
from payload_app.detect.lost_sensors import FULL, LostSensorTable, conditions_for


def _result(all_map50: float, day_map50: float, night_map50: float | None) -> EvalResult:
    def m(map50: float | None) -> CocoMetrics:
        return CocoMetrics(None if map50 is None else map50 / 2, map50, None, None, None, None, 10, 20, 30)

    by = {"day": m(day_map50)} | ({} if night_map50 is None else {"night": m(night_map50)})
    return EvalResult(m(all_map50), by)


def test_kept_share_and_night_cost() -> None:
    table = LostSensorTable({FULL: _result(0.80, 0.90, 0.70), "without thermal": _result(0.40, 0.70, 0.20),
                             "without event": _result(0.81, 0.90, 0.72)}, "all", 10)
    assert table.kept_share("without thermal") == pytest.approx(0.5)
    assert table.night_cost("without thermal") == pytest.approx(0.5)
    assert table.night_cost("without event") == pytest.approx(-0.02)  # better without it
    doc = table.to_dict()
    assert doc["conditions"]["without thermal"]["night"] == {"map50": 0.20, "map": 0.10}
    assert "kept_share" not in doc["conditions"][FULL]
    md = table.to_markdown("t")
    assert "| without thermal | 40.0 | 70.0 | 20.0 | 20.0 | 50.0 % | +50.0 |" in md
    assert "| without event | 81.0 | 90.0 | 72.0 | 40.5 | 101.2 % | -2.0 |" in md


def test_undefined_metrics_stay_undefined() -> None:
    table = LostSensorTable({FULL: _result(0.0, 0.0, None), "without rgb": _result(0.1, 0.1, None)}, "all", 10)
    assert table.kept_share("without rgb") is None  # nothing to keep a share of
    assert table.night_cost("without rgb") is None  # no night frames
    assert "| without rgb | 10.0 | 10.0 | n/a |" in table.to_markdown("t")


def test_conditions_leave_the_model_something_it_has() -> None:
    names = [n for n, _ in conditions_for(("rgb", "thermal", "event"))]
    assert names == [FULL, "without rgb", "without thermal", "without event", "rgb only"]
    assert [n for n, _ in conditions_for(("rgb", "thermal"))] == [FULL, "without rgb", "without thermal"]
    assert [n for n, _ in conditions_for(("thermal",))] == [FULL]

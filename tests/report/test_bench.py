"""The report benchmark runs and its budget numbers hold."""

from __future__ import annotations

from payload_app.report.bench import run


def test_quick_bench_numbers() -> None:
    out = run(quick=True)
    assert out["store_rows_per_s"] > 1000
    assert 50 <= out["payload_track_report_wire_bytes_max"] <= 80
    many = out["budget"][1]
    assert many["tracks"] == many["tracks_reached"] == 200
    assert many["bytes_per_s"] <= out["budget_bytes_s"]

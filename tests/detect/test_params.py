"""Parameter table and the ``payload-app detector params`` command."""

from __future__ import annotations

import json

import pytest

from payload_app.cli import main
from payload_app.detect.params import format_table, parameter_breakdown, params_table


def test_breakdown_parts_add_up_to_paper_b0() -> None:
    row = parameter_breakdown(backbone="mit_b0")
    assert row.total == 27_786_433
    assert row.encoders == 6_637_216 and row.fusion == 4_156_936
    assert row.diff_percent is not None and abs(row.diff_percent) < 0.1


def test_table_lists_paper_rows_with_sic_labels() -> None:
    text = format_table(params_table(("mit_b1", "mit_b4")))
    assert "60,014,945" in text and "MiT-B1" in text
    assert "MiT-B3 (sic)" in text and "155.40 M" in text


def test_non_paper_configuration_has_no_paper_column() -> None:
    rows = params_table(("mit_b0",), fusion="cssa")
    assert rows[0].total < 27_786_433
    assert "MiT-B0" not in format_table(rows, paper=False)


def test_cli_params_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["detector", "params", "--backbone", "mit_b0", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["backbone"] == "mit_b0" and rows[0]["total"] == 27_786_433

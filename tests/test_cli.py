"""The command line as a whole: light to start, clean stdout, plugins found, product free of ``sitl``."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from payload_app import bench
from payload_app.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "torchvision", "timm", "matplotlib", "trackeval", "faster_coco_eval", "onnx", "onnxruntime",
         "cv2", "scipy", "pymavlink", "sitl.mission", "sitl.world.world")
"""Modules a light command must not import (torch alone costs seconds on a small CPU)."""

PROBE = """
import json, sys
from payload_app.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as exc:
    rc = exc.code
heavy = [m for m in {heavy!r} if m in sys.modules]
sys.stderr.write("\\nPROBE " + json.dumps({{"rc": rc, "heavy": heavy}}) + "\\n")
"""


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), *argv], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)


def _probe(proc: subprocess.CompletedProcess[str]) -> dict[str, object]:
    line = [ln for ln in proc.stderr.splitlines() if ln.startswith("PROBE ")][-1]
    return dict(json.loads(line[len("PROBE "):]))


@pytest.mark.parametrize("argv", [("--help",), ("check-config", "config/sitl.toml"), ("sitl", "--help"),
                                  ("dataset", "synth", "--help"), ("bench", "--help")])
def test_light_commands_import_no_heavy_module(argv: tuple[str, ...]) -> None:
    proc = _run(*argv)
    probe = _probe(proc)
    assert probe["rc"] == 0, proc.stderr
    assert probe["heavy"] == [], f"{' '.join(argv)} imported {probe['heavy']}"


def test_check_config_prints_only_its_verdict_on_stdout() -> None:
    proc = _run("check-config", "config/sitl.toml")
    assert proc.stdout == "config/sitl.toml: ok (profile 'sitl')\n"


def test_json_command_prints_nothing_but_json_on_stdout() -> None:
    """``payload-app geo locate ... | jq`` works: stdout parses as one JSON document, logs go to stderr."""
    proc = _run("-v", "geo", "locate", "--lat", "47.3977", "--lon", "8.5456", "--alt-amsl", "588",
                "--ground-amsl", "488", "--pixel", "195,150", "--config", "config/sitl.toml")
    assert _probe(proc)["rc"] == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert set(doc) >= {"lat_deg", "lon_deg", "h_acc_m"}


def test_tracking_evaluator_import_keeps_stdout_clean(capfd: pytest.CaptureFixture[str]) -> None:
    from payload_app.track.mot import _trackeval_metrics

    sys.modules.pop("trackeval", None)  # the package's import-time notices are what this checks
    for name in [m for m in sys.modules if m.startswith("trackeval.")]:
        sys.modules.pop(name)
    assert _trackeval_metrics().HOTA is not None
    assert capfd.readouterr().out == ""


def test_simulator_commands_and_benches_come_from_entry_points() -> None:
    """``sitl`` and ``dataset`` are not in the product's table; the installed simulator adds them."""
    from payload_app.cli import COMMAND_MODULES, plugin_commands

    assert not [m for m in COMMAND_MODULES if m.startswith("sitl")]
    assert {name for name, _ in plugin_commands()} >= {"sitl", "dataset"}
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {"sitl", "dataset", "run", "check-config", "bench"} <= set(sub.choices)  # type: ignore[arg-type]
    targets = bench.all_targets()
    assert not [v for v in bench.TARGETS.values() if v.startswith("sitl")]
    assert targets["pipeline"] == "sitl.bench:pipeline" and targets["world"] == "sitl.world.bench:run"
    assert targets["sensors"] == "sitl.bench:sensors" and targets["mavlink"] == "sitl.bench:mavlink"


def _imported_modules(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


def test_the_product_never_imports_the_simulator() -> None:
    offenders = [f"{p.relative_to(ROOT)}: {m}" for p in sorted((ROOT / "payload_app").rglob("*.py"))
                 for m in _imported_modules(p) if m == "sitl" or m.startswith("sitl.")]
    assert offenders == []


def test_control_and_report_do_not_import_each_other_both_ways() -> None:
    def imports(pkg: str, other: str) -> list[str]:
        return [f"{p.name}: {m}" for p in sorted((ROOT / "payload_app" / pkg).glob("*.py"))
                for m in _imported_modules(p) if m.startswith(f"payload_app.{other}")]

    assert imports("report", "control") == []  # control may use report's encoders, not the reverse


def _noisy_bench(quick: bool) -> dict[str, object]:
    print("progress: flying the mission ...")  # a bench's own chatter
    return {"quick": quick, "value": 1.5}


def test_bench_prints_only_its_json_on_stdout(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from payload_app.cli import main

    monkeypatch.setitem(bench.TARGETS, "noisy", "tests.test_cli:_noisy_bench")
    assert main(["bench", "noisy", "--quick", "--out", str(tmp_path / "n.json")]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out) == {"quick": True, "value": 1.5}
    assert "progress: flying" in out.err and "wrote" in out.err
    assert json.loads((tmp_path / "n.json").read_text())["results"]["value"] == 1.5

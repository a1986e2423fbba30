"""The private dialect: generation, free message ids, field names, cache safety."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from payload_app.mavlink.dialect import load_dialect
from payload_app.types import Modality

TRACK_FIELDS = [
    "time_boot_ms", "time_utc_us", "track_id", "class_id", "state", "lat", "lon", "alt", "h_acc", "v_acc",
    "vn", "ve", "vd", "confidence", "modalities", "hits",
]  # fmt: skip


def test_our_message_ids_are_unused_by_every_bundled_xml() -> None:
    import pymavlink

    root = Path(pymavlink.__file__).parent / "dialects"
    used: set[int] = set()
    for xml in root.glob("v*/*.xml"):
        used |= {int(i) for i in re.findall(r'<message id="(\d+)"', xml.read_text(errors="replace"))}
    ours = Path(__file__).parents[2] / "payload_app" / "mavlink" / "dialects" / "payload_app.xml"
    our_ids = {int(i) for i in re.findall(r'<message id="(\d+)"', ours.read_text())}
    assert our_ids == {53100, 53101}
    assert not our_ids & used


def test_track_report_round_trip_with_exact_field_names() -> None:
    d = load_dialect()
    assert d.MAVLINK_MSG_ID_PAYLOAD_TRACK_REPORT == 53100
    assert d.MAVLink_payload_track_report_message.fieldnames == TRACK_FIELDS
    assert [d.PAYLOAD_TRACK_STATE_NEW, d.PAYLOAD_TRACK_STATE_UPDATED, d.PAYLOAD_TRACK_STATE_COASTING] == [0, 1, 2]
    assert d.PAYLOAD_TRACK_STATE_LOST == 3
    assert (d.PAYLOAD_MODALITY_RGB, d.PAYLOAD_MODALITY_THERMAL, d.PAYLOAD_MODALITY_EVENT) == (
        Modality.RGB, Modality.THERMAL, Modality.EVENT,
    )  # fmt: skip
    mav = d.MAVLink(None, 1, 191)
    msg = d.MAVLink_payload_track_report_message(
        123456, 1_700_000_000_123_456, 7, 1, 2, 473977123, 85456789, 488.5, 2.5, 4.0, 1.0, -2.0, 0.1, 0.9, 5, 42
    )
    back = mav.decode(bytearray(msg.pack(mav)))
    assert back.get_type() == "PAYLOAD_TRACK_REPORT"
    assert back.time_utc_us == 1_700_000_000_123_456 and back.lat == 473977123 and back.hits == 42
    assert back.modalities == 5 and back.confidence == pytest.approx(0.9)
    assert d.MAVLINK_MSG_ID_PAYLOAD_HEALTH == 53101
    assert d.MAVLINK_MSG_ID_HEARTBEAT == 0  # common.xml is included


def test_bundled_dialect_and_bad_names() -> None:
    assert load_dialect("common").MAVLINK_MSG_ID_TIMESYNC == 111
    with pytest.raises(ValueError, match=r"unknown MAVLink dialect 'nope'.*payload_app"):
        load_dialect("nope")
    with pytest.raises(ValueError, match="invalid dialect name"):
        load_dialect("../etc")


def test_concurrent_generation_into_a_fresh_cache(tmp_path: Path) -> None:
    code = (
        "from payload_app.mavlink.dialect import load_dialect;"
        "d = load_dialect(); print(d.MAVLINK_MSG_ID_PAYLOAD_TRACK_REPORT)"
    )
    env = {"PAYLOAD_APP_DIALECT_CACHE": str(tmp_path), "PATH": "/usr/bin:/bin"}
    procs = [
        subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=60) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert all(o[0].strip() == b"53100" for o in outs)
    files = list(tmp_path.glob("*.py"))
    assert len(files) == 1 and not list(tmp_path.glob("*.partial"))

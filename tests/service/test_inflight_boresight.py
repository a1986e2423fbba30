"""In-flight boresight refit (``geo.inflight_refit_s``): the live record refitted in a real background
process, the estimate applied to a real geolocator, refusals and failures changing nothing."""

from __future__ import annotations

import asyncio
import concurrent.futures
import multiprocessing
from pathlib import Path

import numpy as np
import pytest

from payload_app.geo.geolocate import Geolocator
from payload_app.service.inflight_boresight import InFlightBoresight
from tests.geo.boresight_record import sitl_like_geo, write_record
from tests.geo.helpers import state_at

TRUE = (0.6, -0.8, 0.7, 30.0)  # roll, pitch, yaw deg; latency ms


@pytest.fixture(scope="module")
def pool() -> concurrent.futures.ProcessPoolExecutor:
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as p:
        yield p


def _refitter(session: Path, geo: Geolocator, told: list[str], min_objects: int = 15) -> InFlightBoresight:
    settings = sitl_like_geo().model_copy(update={"inflight_refit_s": 10.0, "inflight_refit_min_objects": min_objects})
    return InFlightBoresight(settings, lambda: session, detecting=lambda: True, apply=geo.recalibrate,
                             tell=told.append)


def test_a_refit_moves_the_geolocator_to_the_flights_own_boresight(tmp_path: Path, pool) -> None:  # type: ignore[no-untyped-def]
    session = tmp_path / "session"
    write_record(session, sitl_like_geo(), TRUE[:3], TRUE[3])
    geo = Geolocator(sitl_like_geo())
    state = state_at(0.0, 0.0, 100.0)
    before = geo.locate_pixel((195.0, 150.0), state).pos_ned_m
    told: list[str] = []
    outcome = asyncio.run(_refitter(session, geo, told).refit_once(pool))
    assert outcome.applied is not None, outcome
    for name, true in zip(("boresight_roll_deg", "boresight_pitch_deg", "boresight_yaw_deg"), TRUE, strict=False):
        assert abs(getattr(geo.settings, name) - true) < max(3 * outcome.sigma[name], 0.05), (name, outcome)
    assert geo.settings.exposure_latency_ms == pytest.approx(outcome.applied["exposure_latency_ms"])
    after = geo.locate_pixel((195.0, 150.0), state).pos_ned_m
    assert np.hypot(after[0] - before[0], after[1] - before[1]) > 0.5  # about a degree at 100 m
    assert len(told) == 1 and told[0].startswith("boresight refit: roll +0.")
    assert "objects, held-out gain" in outcome.reason


def test_too_few_vehicles_change_nothing(tmp_path: Path, pool) -> None:  # type: ignore[no-untyped-def]
    session = tmp_path / "session"
    write_record(session, sitl_like_geo(), TRUE[:3], TRUE[3], legs=(((0.0, -200.0), 90.0, 8.0),), n_parked=6)
    geo = Geolocator(sitl_like_geo())
    told: list[str] = []
    refit = _refitter(session, geo, told, min_objects=50)
    outcome = asyncio.run(refit.refit_once(pool))
    assert outcome.applied is None and "need 50" in outcome.reason, outcome
    assert geo.settings.boresight_pitch_deg == 0.0 and told == []
    assert refit.summary()[0]["applied"] is None


def test_a_missing_record_is_retried_not_fatal(tmp_path: Path, pool) -> None:  # type: ignore[no-untyped-def]
    geo = Geolocator(sitl_like_geo())
    outcome = asyncio.run(_refitter(tmp_path / "nowhere", geo, []).refit_once(pool))
    assert outcome.applied is None and "no such session directory" in outcome.reason


def test_the_loop_refits_only_while_detection_is_on(tmp_path: Path) -> None:
    session = tmp_path / "session"
    write_record(session, sitl_like_geo(), TRUE[:3], TRUE[3])
    geo = Geolocator(sitl_like_geo())
    detecting = [False]
    settings = sitl_like_geo().model_copy(update={"inflight_refit_s": 0.2})
    refit = InFlightBoresight(settings, lambda: session, detecting=lambda: detecting[0], apply=geo.recalibrate,
                              tell=lambda _: None)

    async def fly() -> None:
        async with refit:
            await asyncio.sleep(0.7)
            assert refit.history == []  # detection off: nothing refitted
            detecting[0] = True
            for _ in range(300):  # the first refit spawns its worker process (imports numpy, scipy)
                await asyncio.sleep(0.1)
                if refit.history:
                    break

    asyncio.run(fly())
    assert refit.history and refit.history[0].applied is not None, refit.history


def test_recalibrate_refuses_unknown_or_out_of_range_values() -> None:
    geo = Geolocator(sitl_like_geo())
    with pytest.raises(ValueError, match="not calibrated values: mount_pitch_deg"):
        geo.recalibrate({"mount_pitch_deg": -60.0})
    with pytest.raises(ValueError, match="boresight_roll_deg"):
        geo.recalibrate({"boresight_roll_deg": 45.0})
    assert geo.settings.boresight_roll_deg == 0.0

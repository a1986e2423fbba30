"""In-flight boresight refit: ``calibrate boresight`` on this flight's own record while it flies.

A mount calibration from another flight cannot carry this flight's autopilot attitude and heading
biases (they differ from flight to flight by about the profile's sigmas); an estimate from this
flight's own sightings absorbs them (``payload-app calibrate boresight``, README "Post-flight
calibration"). With ``geo.inflight_refit_s > 0`` the service does that in the air:

* every ``inflight_refit_s`` while detection is on, :func:`payload_app.geo.boresight.calibrate_boresight`
  runs on the live flight record (read-only; the writer keeps writing) with the flown ``[geo]``
  settings, in one background process at the lowest CPU priority (the estimator is Python and
  numpy, which would hold this process's GIL for seconds), after ``inflight_refit_min_objects``
  vehicles were seen 3 times or more;
* an accepted estimate (cross-validated against the flown values, see the estimator) is applied
  to the geolocator with :meth:`payload_app.geo.geolocate.Geolocator.recalibrate`: detections
  from the next frame set on are located with it. Each refit starts again from all the data so
  far and the flown values (the estimates are absolute, not increments);
* a refused or failed refit changes nothing and is retried at the next period. Every outcome is
  logged, and an applied estimate is told to the ground station (STATUSTEXT) and kept for the
  session manifest (:attr:`InFlightBoresight.history`).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import multiprocessing
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from payload_app.aio import cancel_and_wait
from payload_app.geo.settings import GeoSettings

log = logging.getLogger(__name__)


def _lowest_priority() -> None:  # runs in the worker process
    with contextlib.suppress(OSError):  # not permitted: run at the inherited priority
        os.nice(19)


def _refit(session_dir: str, geo_json: str, min_objects: int) -> dict[str, Any]:
    """In the worker: the estimate's JSON, or ``{"refused": reason}``."""
    from payload_app.geo.boresight import BoresightRefused, CalibrationSettings, calibrate_boresight
    from payload_app.geo.boresight_data import BoresightError

    geo = GeoSettings.model_validate_json(geo_json)
    try:
        return calibrate_boresight(Path(session_dir), geo, CalibrationSettings(min_objects=min_objects)).to_json()
    except (BoresightRefused, BoresightError) as exc:
        return {"refused": str(exc)}


@dataclass(frozen=True)
class RefitOutcome:
    """One refit: when (s since the service started), what was applied (None: nothing) and why not."""

    t_s: float
    applied: dict[str, float] | None
    sigma: dict[str, float] | None
    reason: str
    cpu_wall_s: float


class InFlightBoresight:
    """Refits on ``session_dir`` every ``settings.inflight_refit_s`` while ``detecting()``; ``apply``
    receives the four calibrated values, ``tell`` one line for the ground station."""

    def __init__(self, settings: GeoSettings, session_dir: Callable[[], Path], *, detecting: Callable[[], bool],
                 apply: Callable[[dict[str, float]], None], tell: Callable[[str], None],
                 flush: Callable[[], object] = lambda: None) -> None:
        if settings.inflight_refit_s <= 0:
            raise ValueError("InFlightBoresight needs geo.inflight_refit_s > 0")
        self.settings = settings
        self._flown_json = settings.model_copy(update={"boresight_file": None}).model_dump_json()
        self._session_dir = session_dir
        self._detecting = detecting
        self._apply = apply
        self._tell = tell
        self._flush = flush
        self.history: list[RefitOutcome] = []
        self._t0 = time.monotonic()
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> InFlightBoresight:
        self._task = asyncio.get_running_loop().create_task(self.run(), name="inflight-boresight")
        return self

    async def __aexit__(self, *exc: object) -> None:
        await cancel_and_wait(self._task)
        self._task = None

    async def run(self) -> None:
        """Refit until cancelled (the service's lifetime); the worker process goes with it. Nothing
        here may stop the service: an unexpected error is logged and the next period tries again."""
        ctx = multiprocessing.get_context("spawn")  # no fork of a threaded process
        pool = concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_lowest_priority)
        try:
            while True:
                await asyncio.sleep(self.settings.inflight_refit_s)
                if not self._detecting():
                    continue
                try:
                    await self.refit_once(pool)
                except Exception:
                    log.exception("in-flight boresight refit failed; trying again in %.0f s",
                                  self.settings.inflight_refit_s)
        finally:
            pool.shutdown(wait=False, cancel_futures=True)

    async def refit_once(self, pool: concurrent.futures.Executor) -> RefitOutcome:
        """One refit in ``pool``, applied when accepted."""
        loop = asyncio.get_running_loop()
        await asyncio.to_thread(self._flush)  # the rows of the frames so far are in the record
        started = time.monotonic()
        try:
            doc = await loop.run_in_executor(pool, _refit, str(self._session_dir()), self._flown_json,
                                             self.settings.inflight_refit_min_objects)
        except Exception as exc:  # a crashed worker (e.g. out of memory): the next period tries again
            doc = {"refused": f"refit failed: {type(exc).__name__}: {exc}"}
        took = time.monotonic() - started
        t_s = round(started - self._t0, 1)
        if "refused" in doc:
            outcome = RefitOutcome(t_s, None, None, str(doc["refused"]), round(took, 2))
            log.info("in-flight boresight refit: nothing applied: %s", outcome.reason)
        else:
            values = {name: float(p["value"]) for name, p in doc["parameters"].items()}
            sigma = {name: float(p["sigma"]) for name, p in doc["parameters"].items()}
            try:
                self._apply(values)
            except ValueError as exc:
                outcome = RefitOutcome(t_s, None, None, f"estimate not applicable: {exc}", round(took, 2))
                log.warning("in-flight boresight refit: %s", outcome.reason)
            else:
                reason = (f"{doc['n_objects']} objects, held-out gain {doc['cross_validation']['gain']:+.2f}")
                outcome = RefitOutcome(t_s, values, sigma, reason, round(took, 2))
                line = ("boresight refit: roll {boresight_roll_deg:+.2f} pitch {boresight_pitch_deg:+.2f} "
                        "yaw {boresight_yaw_deg:+.2f} deg, latency {exposure_latency_ms:+.0f} ms").format(**values)
                log.info("in-flight %s (%s, %.1f s)", line, reason, took)
                self._tell(line)
        self.history.append(outcome)
        return outcome

    def summary(self) -> list[dict[str, Any]]:
        """The refits so far, for the session manifest."""
        return [{"t_s": o.t_s, "applied": o.applied, "sigma": o.sigma, "reason": o.reason, "took_s": o.cpu_wall_s}
                for o in self.history]

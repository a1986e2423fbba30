"""A software trigger for the control tests: a :class:`~payload_app.control.protocols.CaptureController`
that needs no cameras (moved out of the product: nothing there used it).

Each shot calls ``on_trigger(shot_index, t_mono_ns)`` on the event loop; ``shot_index`` counts
from 0 for the whole session. Repeated starts replace the running schedule.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable

from payload_app.aio import cancel_and_wait

TriggerCallback = Callable[[int, int], None]


class TimedCapture:
    """Fires ``on_trigger`` once, ``count`` times or until stopped, every ``interval_s``."""

    def __init__(self, on_trigger: TriggerCallback, *, min_interval_s: float = 0.05) -> None:
        self._on_trigger = on_trigger
        self._min_interval_s = min_interval_s
        self._task: asyncio.Task[None] | None = None
        self.shots = 0

    @property
    def capturing(self) -> bool:
        return self._task is not None and not self._task.done()

    def start_capture(self, interval_s: float, count: int) -> None:
        if not isinstance(count, int) or count < 0:
            raise ValueError(f"count {count!r}: allowed 0 (until stopped) or a positive number of shots")
        if count != 1 and (not math.isfinite(interval_s) or interval_s < self._min_interval_s):
            raise ValueError(f"interval_s {interval_s!r}: at least {self._min_interval_s} s for repeated shots")
        self.stop_capture()
        self._task = asyncio.get_running_loop().create_task(self._run(interval_s, count), name="timed-capture")

    def stop_capture(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None

    async def aclose(self) -> None:
        task, self._task = self._task, None
        await cancel_and_wait(task)

    async def _run(self, interval_s: float, count: int) -> None:
        next_s = time.monotonic()
        fired = 0
        while count == 0 or fired < count:
            self._on_trigger(self.shots, time.monotonic_ns())
            self.shots += 1
            fired += 1
            if count != 0 and fired >= count:
                break
            next_s += interval_s
            await asyncio.sleep(max(0.0, next_s - time.monotonic()))

"""Event-camera simulation from rendered log intensity (the ESIM / v2e model, vectorised).

Each pixel keeps a reference log intensity *for the whole mission*: the simulator is stateful,
and every call continues from where the previous one stopped. Inside a window the intensity is
rendered at a few sub-times; between two sub-times the log intensity is taken to change
linearly, so a pixel whose change spans ``n`` thresholds emits ``n`` events at the interpolated
crossing times (ON for brighter, OFF for darker; per-pixel ON and OFF thresholds with
mismatch). After an event the pixel is blind for the refractory period (crossings inside it are
lost and the reference moves on, as a real pixel resets). Between windows (the sensor kept
running while nothing was rendered) the reference is carried to the new window's first
sub-frame with the same threshold rule, its events being outside the window; so each pixel
keeps its sub-threshold memory across frames. Noise: background activity (Poisson, more in the
dark) and hot pixels. The output is real :class:`~payload_app.sensors.events.EventArrays`
``(x, y, polarity, t_us)``, for the payload's binning or an EVT 3.0 encoder.

A fresh simulator (or one whose time goes backwards, e.g. a new dataset sequence) starts from
the first sub-frame plus a random fraction of a threshold (within the middle half between the
OFF and ON levels): a sensor whose earlier history is unknown. Then a static scene under a
static camera gives nothing but noise.
"""

from __future__ import annotations

import numpy as np

from payload_app.sensors.events import EventArrays
from sitl.world.settings import EventSettings

HOT_PIXEL_RATE_HZ = 150.0


class EventSimulator:
    """Turns successive bursts of intensity frames into events, for a sensor of ``shape_hw`` pixels."""

    def __init__(self, settings: EventSettings, shape_hw: tuple[int, int], seed: int) -> None:
        self.settings = settings
        self.shape_hw = shape_hw
        rng = np.random.default_rng([seed, 11])
        c, sd = settings.contrast_threshold, settings.threshold_sigma
        self.threshold_on = np.maximum(c + sd * rng.standard_normal(shape_hw), 0.03).astype(np.float32)
        self.threshold_off = np.maximum(c + sd * rng.standard_normal(shape_hw), 0.03).astype(np.float32)
        self._n_px = shape_hw[0] * shape_hw[1]
        self._thresholds_off_on = np.concatenate([self.threshold_off.ravel(), self.threshold_on.ravel()])
        # a hair under the smallest threshold: no pixel below it can cross one (float margin)
        self._min_threshold = np.float32(min(self.threshold_on.min(), self.threshold_off.min()) * (1 - 1e-4))
        n_hot = round(settings.hot_pixel_fraction * shape_hw[0] * shape_hw[1])
        self.hot_pixels = rng.choice(shape_hw[0] * shape_hw[1], size=n_hot, replace=False)
        self._ref: np.ndarray | None = None
        self._last_event_us = np.full(shape_hw, np.iinfo(np.int64).min // 2, np.int64)
        self._t_us: int | None = None

    @property
    def threshold(self) -> np.ndarray:
        """Mean of the ON and OFF thresholds per pixel (H, W)."""
        return 0.5 * (self.threshold_on + self.threshold_off)

    @property
    def state_t_us(self) -> int | None:
        """Time of the per-pixel state (end of the last window simulated), None when fresh."""
        return self._t_us

    def reset(self) -> None:
        """Forget the per-pixel state (the sensor was switched off)."""
        self._ref = None
        self._t_us = None
        self._last_event_us[:] = np.iinfo(np.int64).min // 2

    def log_intensity(self, luminance: np.ndarray) -> np.ndarray:
        """``log(I + eps)`` of a linear luminance image (0..1, daylight white = 1)."""
        return np.log(np.maximum(luminance, 0.0) + self.settings.log_eps).astype(np.float32)

    def _step_crossings(self, log_frame: np.ndarray, ref: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Move ``ref`` (H, W) float32 in place towards ``log_frame`` by the thresholds crossed.

        Returns, for the pixels that crossed at least one threshold: flat indices, number of
        crossings (int64), signed threshold (float32) and log change from the old reference.
        Only pixels whose change reaches the smallest threshold are examined (the same result
        as examining all: the others cross nothing).
        """
        diff = log_frame - ref
        cand = np.flatnonzero(np.abs(diff) >= self._min_threshold)
        d = diff.ravel()[cand]
        thr = self._thresholds_off_on[np.where(d > 0, cand + self._n_px, cand)]  # ON where brighter
        n = np.floor(np.abs(d) / thr)
        sel = np.flatnonzero(n)
        idx, n, d = cand[sel], n[sel], d[sel]
        step = np.copysign(thr[sel], d)
        ref.ravel()[idx] += n * step  # crossings in the refractory period are consumed too
        return idx, n.astype(np.int64), step, d

    def _carry(self, log_frame: np.ndarray) -> None:
        """Move the references to ``log_frame`` across an unrendered gap (events not returned)."""
        assert self._ref is not None
        self._step_crossings(log_frame, self._ref)

    def simulate(self, log_frames: list[np.ndarray], times_us: np.ndarray, rng: np.random.Generator,
                 darkness: float = 0.0) -> EventArrays:
        """Events between the first and last of ``log_frames`` ((H, W) each, at increasing ``times_us``).

        Continues the per-pixel state of the previous call when ``times_us[0]`` is not before
        its end. ``darkness`` in 0..1 scales the background activity up (x6 at full darkness).
        """
        s = self.settings
        if len(log_frames) < 2 or len(log_frames) != len(times_us):
            raise ValueError(f"need >= 2 log frames with one time each, got {len(log_frames)} and {len(times_us)}")
        h, w = self.shape_hw
        t_first, t_last = int(times_us[0]), int(times_us[-1])
        if self._ref is None or self._t_us is None or t_first < self._t_us:
            self.reset()
            # between one OFF and one ON threshold from the first sub-frame (the middle half: a
            # just-started sensor does not sit on a threshold, so a static scene stays quiet)
            u = rng.random((h, w), dtype=np.float32) * np.float32(0.5) + np.float32(0.25)
            self._ref = log_frames[0] - self.threshold_on + u * (self.threshold_on + self.threshold_off)
        else:
            self._carry(log_frames[0])
        ref = self._ref
        refr_us = round(s.refractory_s * 1e6)
        xs, ys, ps, ts = [], [], [], []
        for k in range(1, len(log_frames)):
            t0, t1 = int(times_us[k - 1]), int(times_us[k])
            idx, counts, step, d = self._step_crossings(log_frames[k], ref)
            if idx.size == 0:
                continue
            idx = idx.astype(np.int32)  # pixel indices and crossing numbers fit 32 bits (faster)
            flat = np.repeat(idx, counts)
            starts = (np.cumsum(counts) - counts).astype(np.int32)
            j = np.arange(flat.size, dtype=np.int32) - np.repeat(starts, counts)  # 0.. n-1 per pixel
            # crossings are evenly spaced in time (linear log change over the step): spacing per pixel
            spacing = (t1 - t0) * np.abs(step / d)
            t = t0 + np.round(np.minimum((j + 1) * np.repeat(spacing, counts), t1 - t0)).astype(np.int64)
            if refr_us > 0:
                # refractory: the first event >= refr_us after the pixel's previous one, then every
                # m-th crossing (m = ceil(refractory / spacing)); the others are lost
                last = self._last_event_us.ravel()[idx]
                j0 = np.maximum(np.ceil((last + refr_us - t0) / np.maximum(spacing, 1e-9)) - 1, 0)
                m = np.maximum(np.ceil(refr_us / np.maximum(spacing, 1e-9)), 1)
                jj = j - np.repeat(np.minimum(j0, np.iinfo(np.int32).max).astype(np.int32), counts)
                keep = jj >= 0
                multi = np.flatnonzero(m > 1)  # pixels crossing faster than the refractory period (few)
                if multi.size:
                    ev = np.flatnonzero(np.repeat(m > 1, counts))
                    keep[ev] &= jj[ev] % np.repeat(m[multi], counts[multi]).astype(np.int64) == 0
                flat, t = flat[keep], t[keep]
            else:
                keep = np.ones(flat.size, bool)
            if flat.size == 0:
                continue
            self._last_event_us.ravel()[flat] = t  # per pixel, later crossings come later: the last one wins
            pol = np.repeat(d > 0, counts)[keep].astype(np.uint8)
            xs.append(flat % w)
            ys.append(flat // w)
            ps.append(pol)
            ts.append(t)
        self._t_us = t_last
        duration_s = (t_last - t_first) * 1e-6
        rate = s.noise_rate_hz * (1.0 + 5.0 * float(np.clip(darkness, 0.0, 1.0)))
        n_noise = int(rng.poisson(rate * duration_s * h * w))
        if n_noise:
            flat = rng.integers(0, h * w, size=n_noise)
            xs.append(flat % w)
            ys.append(flat // w)
            ps.append(rng.integers(0, 2, size=n_noise).astype(np.uint8))
            ts.append(rng.integers(t_first, max(t_last, t_first + 1), size=n_noise))
        if self.hot_pixels.size:
            per_pixel = rng.poisson(HOT_PIXEL_RATE_HZ * duration_s, size=self.hot_pixels.size)
            flat = np.repeat(self.hot_pixels, per_pixel)
            xs.append(flat % w)
            ys.append(flat // w)
            ps.append((rng.random(flat.size) < 0.8).astype(np.uint8))
            ts.append(rng.integers(t_first, max(t_last, t_first + 1), size=flat.size))
        if not xs:
            return EventArrays.empty()
        t_rel = np.concatenate(ts) - t_first
        # time order; ties (same microsecond) have no order on a real sensor either. A window
        # under 65.5 ms fits 16 bits, where numpy's stable sort is a radix sort (linear time).
        order = np.argsort(t_rel.astype(np.uint16 if t_last - t_first < 1 << 16 else np.int32), kind="stable")
        return EventArrays(
            np.concatenate(xs)[order].astype(np.uint16),
            np.concatenate(ys)[order].astype(np.uint16),
            np.concatenate(ps)[order].astype(np.uint8),
            t_rel[order] + t_first,
        )

"""Dataset camera passes: within the requested altitudes and off-nadir angles, over the world."""

from __future__ import annotations

import numpy as np
import pytest

from payload_app.geo.frames import quat_from_euler_deg, rotation_from_quat
from sitl.world.camera_paths import times_of_day
from sitl.world.poses import quat_zyx_deg, random_pass


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (10.0, -60.0, 170.0), (-3.0, -89.0, -120.0), (5.0, 20.0, 359.0)])
def test_closed_form_quaternion_matches_geo_frames(angles: tuple[float, float, float]) -> None:
    np.testing.assert_allclose(quat_zyx_deg(*angles), quat_from_euler_deg(*angles), atol=1e-12)


def test_random_passes_cover_the_requested_envelope() -> None:
    off_nadir, alts = [], []
    for s in range(60):
        fp = random_pass(np.random.default_rng([1, s]), 1000.0, 50.0, 10.0)
        for t in (50.0, 55.0, 60.0):
            pose = fp.pose_at(t)
            assert max(abs(pose.pos_ned_m[0]), abs(pose.pos_ned_m[1])) < 500.0
            alts.append(-pose.pos_ned_m[2])
            assert pose.gimbal_q_ned_cam is not None
            boresight = rotation_from_quat(pose.gimbal_q_ned_cam).apply([1.0, 0.0, 0.0])  # camera FRD forward
            off_nadir.append(np.degrees(np.arccos(np.clip(boresight[2], -1, 1))))
    assert min(alts) >= 60.0 and max(alts) <= 150.0
    assert min(off_nadir) < 5.0 and 25.0 < max(off_nadir) < 32.0


def test_night_fraction_is_exact_per_sequence() -> None:
    tods = times_of_day(20, 0.4, 0.15, np.random.default_rng(0))
    assert tods.count("night") == 8 and tods.count("dusk") == 2 and tods.count("day") == 10
    with pytest.raises(ValueError, match="allowed range"):
        times_of_day(3, -0.1, 0.0, np.random.default_rng(0))

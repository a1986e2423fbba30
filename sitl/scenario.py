"""Scenario files: what the simulated vehicle flies, how its autopilot behaves, what goes wrong.

A scenario is a TOML file with the sections ``origin``, ``mission`` (with ``mission.survey``),
``autopilot`` (with ``autopilot.rates``), ``faults``, ``errors`` (the error budget: how the true
world differs from what the payload is told) and ``world``. Every section is a frozen
pydantic model with ``extra="forbid"``; :func:`load_scenario` turns any problem into a
:class:`ScenarioError` with one line per problem: ``file: key.path = value: what is allowed``.

Frames and units: local positions are metres in the NED frame whose origin is the home point
``origin`` on the ground (``alt_amsl_m`` is the ground height above mean sea level); headings are
degrees clockwise from north; rates are Hz; times in ``faults`` are seconds of sim time (since the
autopilot stub started).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from payload_app.mavlink.settings import LinkSettings
from payload_app.settings_base import Settings, SettingsError, read_toml, validate_mapping
from sitl.world.settings import WorldSettings

log = logging.getLogger(__name__)

GRAVITY_M_S2 = 9.80665
MAX_TURN_BANK_DEG = 35.0
"""Steepest bank a survey turn may need (keeps a nadir camera within ~35 deg off nadir)."""


class OriginSettings(Settings):
    """Home position on the ground: the origin of the local NED frame."""

    lat_deg: float = Field(47.397742, ge=-90.0, le=90.0)
    lon_deg: float = Field(8.545594, ge=-180.0, le=180.0)
    alt_amsl_m: float = Field(488.0, ge=-500.0, le=9000.0)
    """Ground height at home above mean sea level (also used as ellipsoidal height: the
    simulated world has zero geoid separation)."""


class SurveySettings(Settings):
    """A lawnmower survey over a rectangle (local metres about home).

    Lanes run along ``heading_deg`` (length ``length_m``) and are stacked ``lane_spacing_m``
    apart across the rectangle's ``width_m``, joined by half-circle turns of radius
    ``lane_spacing_m / 2`` outside the rectangle. The first lane starts at the corner on the
    left-hand side (seen along ``heading_deg``) and runs along the heading.
    """

    centre_north_m: float = 150.0
    centre_east_m: float = 0.0
    length_m: float = Field(200.0, gt=0.0, le=20000.0)
    width_m: float = Field(100.0, ge=0.0, le=20000.0)
    heading_deg: float = Field(10.0, ge=-360.0, le=360.0)
    lane_spacing_m: float = Field(50.0, gt=0.0, le=5000.0)
    alt_agl_m: float = Field(100.0, gt=0.0, le=3000.0)
    ground_speed_m_s: float = Field(10.0, gt=0.0, le=60.0)

    @property
    def lane_count(self) -> int:
        return math.floor(self.width_m / self.lane_spacing_m + 1e-9) + 1

    @property
    def turn_bank_deg(self) -> float:
        """Bank of a coordinated half-circle turn at ground speed: atan(v^2 / (g r))."""
        radius_m = self.lane_spacing_m / 2.0
        return math.degrees(math.atan(self.ground_speed_m_s**2 / (GRAVITY_M_S2 * radius_m)))

    @model_validator(mode="after")
    def _turns_flyable(self) -> SurveySettings:
        if self.lane_count > 1 and self.turn_bank_deg > MAX_TURN_BANK_DEG:
            raise ValueError(
                f"ground_speed_m_s={self.ground_speed_m_s} with lane_spacing_m={self.lane_spacing_m} "
                f"needs {self.turn_bank_deg:.1f} deg of bank in the lane-end turns; allowed <= "
                f"{MAX_TURN_BANK_DEG} deg (fly slower or space the lanes wider)"
            )
        return self


class MissionSettings(Settings):
    """The flight: (take-off,) climb, transit, survey, return to launch, land.

    ``start_alt_agl_m > 0`` starts the stub already airborne and armed above home (handy for a
    short demo); 0 starts it disarmed on the ground.
    """

    start_alt_agl_m: float = Field(0.0, ge=0.0, le=3000.0)
    takeoff_alt_agl_m: float = Field(20.0, gt=0.0, le=3000.0)
    climb_rate_m_s: float = Field(3.0, gt=0.0, le=20.0)
    descent_rate_m_s: float = Field(2.0, gt=0.0, le=20.0)
    transit_speed_m_s: float = Field(8.0, gt=0.0, le=60.0)
    acceleration_m_s2: float = Field(2.0, gt=0.0, le=10.0)
    hover_s: float = Field(2.0, ge=0.0, le=60.0)
    """Dwell at each stop between legs (the vehicle yaws to the next leg meanwhile)."""
    ground_s: float = Field(2.0, ge=0.0, le=600.0)
    """Time on the ground before take-off and after landing."""
    survey: SurveySettings = Field(default_factory=SurveySettings)
    return_to_launch: bool = True
    rtl_alt_agl_m: float | None = Field(None, gt=0.0, le=3000.0)
    """Altitude of the flight back home; None: the survey altitude."""


class TelemetryRatesSettings(Settings):
    """Default stream rates in Hz (0 = off); SET_MESSAGE_INTERVAL changes them at run time."""

    heartbeat_hz: float = Field(1.0, ge=0.0, le=100.0)
    attitude_hz: float = Field(50.0, ge=0.0, le=400.0)
    attitude_quaternion_hz: float = Field(50.0, ge=0.0, le=400.0)
    global_position_int_hz: float = Field(10.0, ge=0.0, le=400.0)
    system_time_hz: float = Field(1.0, ge=0.0, le=100.0)


DEFAULT_PARAMS: dict[str, float] = {
    "SYSID_THISMAV": 1.0,
    "WPNAV_SPEED": 1000.0,
    "RTL_ALT": 10000.0,
    "BATT_CAPACITY": 5200.0,
    "SR0_EXTRA1": 50.0,
    "SR0_POSITION": 10.0,
}


class AutopilotSettings(Settings):
    """Identity, clock, streams, sensor noise and attitude wobble of the simulated autopilot."""

    system_id: int = Field(1, ge=1, le=255)
    component_id: int = Field(1, ge=1, le=255)
    vehicle_type: Literal["quadrotor", "fixed_wing"] = "quadrotor"
    firmware: Literal["ardupilot", "px4"] = "ardupilot"
    boot_offset_ms: float = Field(123456.0, ge=0.0, le=4.0e9)
    """``time_boot_ms`` when the stub starts (so it differs from the payload's clock)."""
    reboot_boot_ms: float = Field(0.0, ge=0.0, le=4.0e9)
    """``time_boot_ms`` at the instant of a reboot fault (the clock restarts from it)."""
    rates: TelemetryRatesSettings = Field(default_factory=TelemetryRatesSettings)
    truth_rate_hz: float = Field(50.0, gt=0.0, le=400.0)
    """Rate at which the stub records its true state (``stub.truth``)."""
    attitude_noise_deg: float = Field(0.0, ge=0.0, le=20.0)
    """Deprecated: use ``errors.attitude_noise_deg`` (a file setting it is mapped there, with a warning)."""
    altitude_noise_m: float = Field(0.0, ge=0.0, le=100.0)
    """Deprecated: white noise (1 sigma) on the sent altitudes; ``errors.altitude_bias_m`` is the
    field-grade model. Still applied, with a warning."""
    position_noise_m: float = Field(0.0, ge=0.0, le=100.0)
    """Deprecated: use ``errors.gps_noise_m`` (mapped there; with ``gps_tau_s`` 0 it stays white noise)."""
    wobble_amplitude_deg: float = Field(0.5, ge=0.0, le=10.0)
    """Peak of the deterministic attitude wobble (part of the TRUE attitude)."""
    wobble_frequency_hz: float = Field(0.4, gt=0.0, le=20.0)
    params: dict[str, float] = Field(default_factory=lambda: dict(DEFAULT_PARAMS))
    """Parameter table served over the parameter protocol (REAL32 values)."""
    payload_component_id: int = Field(LinkSettings.model_fields["supervisor_component_id"].default, ge=1, le=255)
    """Where mission items MAV_CMD_USER_1 go (the payload's supervisor component; default: the
    product's default ``[link] supervisor_component_id``; ``sitl run`` sets it from the profile)."""
    camera_component_id: int = Field(100, ge=1, le=255)
    """Where camera mission items go until a camera's heartbeat (MAV_TYPE_CAMERA) is seen."""
    mission_retry_s: float = Field(1.0, gt=0.0, le=60.0)
    """Mission upload: re-request an item not received this long."""
    mission_timeout_s: float = Field(5.0, gt=0.0, le=600.0)
    """Mission upload: give up (MISSION_ACK OPERATION_CANCELLED) after this long without an item."""
    mission_max_items: int = Field(700, ge=1, le=65535)

    @field_validator("params")
    @classmethod
    def _param_names(cls, params: dict[str, float]) -> dict[str, float]:
        for name in params:
            if not 1 <= len(name) <= 16 or not name.isascii():
                raise ValueError(f"parameter name {name!r}: allowed 1..16 ASCII characters")
        return params


class FaultSettings(Settings):
    """Link and autopilot faults. Times are seconds of sim time since the stub started."""

    latency_ms: float = Field(0.0, ge=0.0, le=10000.0)
    """One-way delay applied to every packet the autopilot sends (TIMESYNC answers too)."""
    jitter_ms: float = Field(0.0, ge=0.0, le=10000.0)
    """Extra delay drawn uniformly from [0, jitter_ms] per packet (order is preserved)."""
    loss_fraction: float = Field(0.0, ge=0.0, lt=1.0)
    link_drop_at_s: float | None = Field(None, ge=0.0)
    link_drop_s: float = Field(0.0, ge=0.0, le=3600.0)
    reboot_at_s: float | None = Field(None, ge=0.0)
    reboot_silence_s: float = Field(2.0, ge=0.0, le=600.0)
    """How long the autopilot is silent while it reboots."""


class ErrorSettings(Settings):
    """The error budget: how the TRUE world differs from what the payload is told (all 0 by default).

    The autopilot stub adds the telemetry errors to what it SENDS (attitude, position, altitude);
    the renderer and the truth use the TRUE camera (mount misalignment, focal length, principal
    point), the TRUE exposure time (stamped trigger + latency + jitter) and the TRUE terrain. The
    payload gets only its calibration, its telemetry and the terrain source its profile names.

    Biases are first-order Gauss-Markov processes, stationary with the given 1 sigma, drawn from
    the run's seed: ``x(t + dt) = x(t) exp(-dt / tau) + sigma sqrt(1 - exp(-2 dt / tau)) n``. A
    bias correlation time of 0 makes each bias a constant for the whole flight (drawn once); a GPS
    correlation time of 0 makes the GPS error white (a fresh draw per message).
    Angles are degrees, lengths metres, times seconds unless the name says ms.
    """

    attitude_noise_deg: float = Field(0.0, ge=0.0, le=20.0)
    """White noise (1 sigma) on each sent Euler angle (roll, pitch, yaw), per message."""
    attitude_bias_deg: float = Field(0.0, ge=0.0, le=20.0)
    """Roll and pitch biases of the sent attitude, 1 sigma each, Gauss-Markov over ``bias_tau_s``."""
    heading_bias_deg: float = Field(0.0, ge=0.0, le=45.0)
    """Yaw bias of the sent attitude, 1 sigma, Gauss-Markov over ``bias_tau_s``."""
    bias_tau_s: float = Field(0.0, ge=0.0, le=1.0e6)
    """Correlation time of the attitude, heading and altitude biases (0: constant)."""
    gps_noise_m: float = Field(0.0, ge=0.0, le=100.0)
    """Horizontal position error of the sent latitude/longitude, 1 sigma north and east each."""
    gps_tau_s: float = Field(0.0, ge=0.0, le=1.0e6)
    """Correlation time of the GPS error (0: white, a fresh draw per message)."""
    altitude_bias_m: float = Field(0.0, ge=0.0, le=100.0)
    """Bias of the sent altitudes (``alt`` and ``relative_alt``), 1 sigma, Gauss-Markov over
    ``bias_tau_s``; HOME_POSITION stays true."""
    mount_misalignment_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """[roll, pitch, yaw] of the true camera against its calibrated mount (applied as a boresight
    rotation after the mount), degrees; exact values, not sigmas."""
    exposure_latency_ms: float = Field(0.0, ge=0.0, le=1000.0)
    """The true exposure comes this long after the stamped trigger time."""
    exposure_jitter_ms: float = Field(0.0, ge=0.0, le=1000.0)
    """1 sigma Gaussian jitter of that latency, per frame (clipped at 0)."""
    focal_error: float = Field(0.0, ge=-0.5, le=0.5)
    """True focal length = calibrated x (1 + focal_error)."""
    principal_point_error_px: tuple[float, float] = (0.0, 0.0)
    """[u, v] offset of the true principal point from the calibrated one, pixels."""
    terrain_relief_m: float = Field(0.0, ge=0.0, le=200.0)
    """Rolling ground height of the world, peak to peak over the world (0 = flat); 0 at home."""

    @field_validator("mount_misalignment_deg", "principal_point_error_px")
    @classmethod
    def _small_and_finite(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if not all(math.isfinite(v) and abs(v) <= 20.0 for v in value):
            raise ValueError(f"{list(value)}: every value must be finite and within +-20")
        return value

    @property
    def is_ideal(self) -> bool:
        """True when the payload is told the exact truth (every error 0)."""
        return all(not any(v) if isinstance(v, tuple) else v == 0 for v in self.__dict__.values())


class Scenario(Settings):
    """One SITL scenario file."""

    name: str = "unnamed"
    description: str = ""
    duration_s: float | None = Field(None, gt=0.0)
    """How long ``payload-app sitl autopilot`` runs by default; None: until landed."""
    origin: OriginSettings = Field(default_factory=OriginSettings)
    mission: MissionSettings = Field(default_factory=MissionSettings)
    autopilot: AutopilotSettings = Field(default_factory=AutopilotSettings)
    faults: FaultSettings = Field(default_factory=FaultSettings)
    errors: ErrorSettings = Field(default_factory=ErrorSettings)
    world: WorldSettings = Field(default_factory=WorldSettings)
    mission_file: Path | None = None
    """A QGroundControl ``.plan`` the vehicle flies (uploaded by the ground tool in ``sitl run``;
    relative to the scenario file). None: fly the scripted ``[mission]``."""

    @model_validator(mode="after")
    def _map_legacy_keys_and_terrain(self) -> Scenario:
        """Old ``[autopilot]`` noise keys move into ``[errors]``; ``terrain_relief_m`` shapes the world."""
        ap, err, updates = self.autopilot, self.errors, {}
        legacy = {"attitude_noise_deg": ("attitude_noise_deg", ap.attitude_noise_deg),
                  "position_noise_m": ("gps_noise_m", ap.position_noise_m)}
        for old, (new, value) in legacy.items():
            if value == 0:
                continue
            if getattr(err, new) != 0:
                raise ValueError(f"autopilot.{old} (deprecated) and errors.{new} are both set; keep errors.{new}")
            log.warning("scenario key autopilot.%s is deprecated; it is applied as errors.%s = %s", old, new, value)
            updates[new] = value
        if ap.altitude_noise_m:
            log.warning("scenario key autopilot.altitude_noise_m is deprecated (white noise on the sent altitudes, "
                        "still applied); the field-grade model is errors.altitude_bias_m")
        if updates:
            object.__setattr__(self, "errors", err.model_copy(update=updates))
            object.__setattr__(self, "autopilot", ap.model_copy(
                update={"attitude_noise_deg": 0.0, "position_noise_m": 0.0}))
        relief = self.errors.terrain_relief_m
        if relief > 0:
            terrain = self.world.terrain
            if terrain.kind != "flat":
                raise ValueError(f"errors.terrain_relief_m = {relief} and world.terrain.kind = {terrain.kind!r} "
                                 "both shape the ground; set only one")
            object.__setattr__(self, "world", self.world.model_copy(
                update={"terrain": terrain.model_copy(update={"kind": "grid", "relief_m": relief})}))
        return self


class ScenarioError(SettingsError):
    """Invalid scenario; ``problems`` holds one ``file: key = value: reason`` line per problem."""


def scenario_from_mapping(data: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate an already parsed scenario (e.g. a dict built by a test)."""
    return validate_mapping(Scenario, data, source, ScenarioError)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file; raises :class:`ScenarioError` naming file and key."""
    scenario = scenario_from_mapping(read_toml(path, ScenarioError, what="scenario file"), str(path))
    if scenario.mission_file is not None and not scenario.mission_file.is_absolute():
        scenario = scenario.model_copy(update={"mission_file": Path(path).parent / scenario.mission_file})
    return scenario

"""Vehicle motion: planned routes on the street graph with speed profiles, and parked vehicles.

A moving vehicle gets, once and deterministically, a long route (a random walk over the graph
without U-turns) turned into one smooth polyline in its lane (corners rounded, offset to the
right of the centre line), and a piecewise constant-acceleration speed profile: accelerate to
cruise, slow for turns and curves, stop at some intersections, wait, go on. ``state_at(t_s)`` is
then an exact, cheap evaluation - no time stepping, so any sim time can be asked in any order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.world.roads import PARKING_STRIP_M, RoadNetwork
from sitl.world.settings import TrafficSettings

CORNER_RADIUS_M = 7.0
LATERAL_ACCEL_M_S2 = 2.0


@dataclass(frozen=True)
class VehiclePose:
    """Where a vehicle is at one sim time.

    ``north_m``/``east_m`` locate the centre of its footprint in the local frame of the world
    origin; ``heading_rad`` is clockwise from north; ``engine_off_s`` is 0 while the engine runs
    (also when waiting at an intersection), else the seconds since it was switched off.
    """

    vehicle_id: int
    north_m: float
    east_m: float
    heading_rad: float
    speed_m_s: float
    engine_off_s: float

    @property
    def moving(self) -> bool:
        return self.speed_m_s > 0.05

    def advanced(self, dt_s: float) -> VehiclePose:
        """The pose ``dt_s`` later at constant velocity (exact to < 1 mm over an event window)."""
        d = self.speed_m_s * dt_s
        return VehiclePose(self.vehicle_id, self.north_m + d * float(np.cos(self.heading_rad)),
                           self.east_m + d * float(np.sin(self.heading_rad)), self.heading_rad, self.speed_m_s,
                           self.engine_off_s + (dt_s if self.engine_off_s > 0 else 0.0))


_BEZIER_T = np.linspace(0.0, 1.0, 7)[:, None]
_BEZIER_W0, _BEZIER_W1, _BEZIER_W2 = (1 - _BEZIER_T) ** 2, 2 * (1 - _BEZIER_T) * _BEZIER_T, _BEZIER_T**2


def _round_corners(pts: np.ndarray, node_idx: list[int], offsets: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Replace each sharp vertex at ``node_idx`` by a quadratic Bezier; carry lane offsets along.

    Points between corners are copied in slices (the world's start-up cost was this loop)."""
    pts_out: list[np.ndarray] = []
    off_out: list[np.ndarray] = []
    new_nodes: list[int] = []
    n_out = 0
    start = 0  # first input point not yet copied
    for i in sorted({i for i in node_idx if 0 < i < len(pts) - 1}):
        pts_out.append(pts[start:i])
        off_out.append(offsets[start:i])
        n_out += i - start
        d_in, d_out = pts[i] - pts[i - 1], pts[i + 1] - pts[i]
        l_in, l_out = math.sqrt(float(d_in.dot(d_in))), math.sqrt(float(d_out.dot(d_out)))  # = np.linalg.norm
        cos = float(np.dot(d_in, d_out) / max(l_in * l_out, 1e-9))
        r = min(CORNER_RADIUS_M, 0.4 * l_in, 0.4 * l_out)
        if cos < 0.996 and r > 0.2:
            p0 = pts[i] - d_in / l_in * r
            p2 = pts[i] + d_out / l_out * r
            pts_out.append(_BEZIER_W0 * p0 + _BEZIER_W1 * pts[i] + _BEZIER_W2 * p2)
            off_out.append(np.linspace(offsets[i - 1], offsets[i + 1], 7))
            n_out += 7
            new_nodes.append(n_out - 4)
            start = i + 1
        else:
            new_nodes.append(n_out)
            start = i
    pts_out.append(pts[start:])
    off_out.append(offsets[start:])
    return np.concatenate(pts_out).astype(np.float64), np.concatenate(off_out).astype(np.float64), new_nodes


def _offset_right(pts: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    d = np.diff(pts, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    tangent = np.vstack([d[:1], d[:-1] + d[1:], d[-1:]])
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    right = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return pts + right * offsets[:, None]


class Route:
    """A lane polyline with cumulative arc length and a time -> arc-length profile."""

    def __init__(self, pts_ne_m: np.ndarray, phases: np.ndarray) -> None:
        self.pts = pts_ne_m
        seg = np.diff(pts_ne_m, axis=0)
        self.s_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
        self.heading = np.arctan2(seg[:, 1], seg[:, 0])
        self.phases = phases  # rows: t0, s0, v0, accel, duration
        self._t0 = phases[:, 0]

    def positions_at(self, t_s: np.ndarray) -> np.ndarray:
        """(N, 2) north/east metres at the sim times ``t_s`` (N,) (vectorised :meth:`state_at`)."""
        t = np.asarray(t_s, dtype=np.float64)
        k = np.maximum(np.searchsorted(self._t0, t, side="right") - 1, 0)
        t0, s0, v0, acc, dur = self.phases[k].T
        dt = np.minimum(np.maximum(t - t0, 0.0), dur)
        s = np.minimum(s0 + v0 * dt + 0.5 * acc * dt * dt, self.s_cum[-1])
        return np.stack([np.interp(s, self.s_cum, self.pts[:, 0]), np.interp(s, self.s_cum, self.pts[:, 1])], axis=1)

    def state_at(self, t_s: float) -> tuple[float, float, float, float]:
        """(north_m, east_m, heading_rad, speed_m_s) at sim time ``t_s``."""
        k = max(int(np.searchsorted(self._t0, t_s, side="right")) - 1, 0)
        t0, s0, v0, acc, dur = self.phases[k]
        dt = min(max(t_s - t0, 0.0), dur)
        s = min(s0 + v0 * dt + 0.5 * acc * dt * dt, self.s_cum[-1])
        v = max(v0 + acc * dt, 0.0)
        j = min(max(int(np.searchsorted(self.s_cum, s, side="right")) - 1, 0), len(self.pts) - 2)
        seg_len = self.s_cum[j + 1] - self.s_cum[j]
        f = (s - self.s_cum[j]) / seg_len if seg_len > 0 else 0.0
        p = self.pts[j] + f * (self.pts[j + 1] - self.pts[j])
        return float(p[0]), float(p[1]), float(self.heading[j]), float(v)


def _piece(t0: float, s0: float, length: float, v0: float, vc: float, v1: float, a: float, b: float
           ) -> list[tuple[float, float, float, float, float]]:
    """Constant-acceleration phases covering ``length`` from speed v0 to v1 with cruise vc."""
    vp = min(vc, float(np.sqrt((2 * a * b * length + b * v0 * v0 + a * v1 * v1) / (a + b))))
    phases = []
    if vp >= max(v0, v1):
        d1 = (vp * vp - v0 * v0) / (2 * a)
        d3 = (vp * vp - v1 * v1) / (2 * b)
        d2 = max(length - d1 - d3, 0.0)
        t, s = t0, s0
        for v_start, acc, dur in (
            (v0, a, (vp - v0) / a),
            (vp, 0.0, d2 / vp if vp > 0 else 0.0),
            (vp, -b, (vp - v1) / b),
        ):
            if dur > 1e-6:
                phases.append((t, s, v_start, acc, dur))
                s += v_start * dur + 0.5 * acc * dur * dur
                t += dur
        return phases
    # too short for the profile: one constant acceleration from v0 to v1
    acc = (v1 * v1 - v0 * v0) / (2 * length)
    dur = 2 * length / max(v0 + v1, 1e-6)
    return [(t0, s0, v0, acc, dur)]


STOP_LINE_BACK_M = 11.0
"""Vehicles stop with their front this far before the intersection centre."""
QUEUE_GAP_M = 2.0
QUEUE_HEADWAY_S = 1.8
"""A queued vehicle leaves at least this long after the one ahead of it."""


@dataclass
class StopQueues:
    """Vehicles waiting at intersection approaches, shared by all routes of a world.

    Key: (from node, to node, lane). Each entry is (t_arrive_s, t_depart_s, slot_m). Routes are
    planned one after the other; a later-planned vehicle queues behind the ones already waiting
    there (earlier-planned vehicles do not see later ones: a simplification, see the report).
    """

    waiting: dict[tuple[int, int, int], list[tuple[float, float, float]]]

    def ahead(self, key: tuple[int, int, int], t_s: float) -> tuple[float, float]:
        """(queue length in metres, last departure time) of the vehicles waiting at ``t_s``."""
        length, last = 0.0, -np.inf
        for t_arr, t_dep, slot in self.waiting.get(key, ()):
            if t_arr <= t_s < t_dep:
                length += slot
                last = max(last, t_dep)
        return length, last

    def add(self, key: tuple[int, int, int], t_arr: float, t_dep: float, slot_m: float) -> None:
        self.waiting.setdefault(key, []).append((t_arr, t_dep, slot_m))


def plan_route(network: RoadNetwork, settings: TrafficSettings, rng: np.random.Generator,
               cruise_m_s: float, lane_pref: int, length_m: float = 4.5, queues: StopQueues | None = None) -> Route:
    """A random route covering ``settings.horizon_s`` for a vehicle of base cruise speed ``cruise_m_s``.

    Stops happen at the stop line of an approach (with probability ``stop_probability``, or
    always when others already queue there); the vehicle then waits behind those in ``queues``.
    """
    queues = queues if queues is not None else StopQueues({})
    k = int(rng.integers(len(network.edges)))
    edge = network.edges[k]
    node = edge.a if rng.random() < 0.5 else edge.b
    budget_m = settings.horizon_s * cruise_m_s * 1.3 + 500.0
    pts: list[np.ndarray] = []
    offsets: list[float] = []
    node_idx: list[int] = []
    approach: list[tuple[int, int, int]] = []
    edge_cruise: list[float] = []
    total = 0.0
    prev_edge = -1
    while total < budget_m:
        path, nxt = network.edge_path(k, node)
        e = network.edges[k]
        lane = min(lane_pref, e.street.lanes_per_direction - 1)
        approach.append((node, nxt, lane))
        off = (lane + 0.5) * e.street.lane_width_m
        if pts:
            node_idx.append(len(pts) - 1)
            path = path[1:]
        pts.extend(path)
        offsets.extend([off] * len(path))
        vc = cruise_m_s * (1.2 if e.street.kind == "arterial" else 1.0)
        vc = min(vc, float(np.sqrt(LATERAL_ACCEL_M_S2 * e.min_radius_m())))
        edge_cruise.append(vc)
        total += e.length_m
        options = [c for c in network.adjacency[nxt] if c != k] or [k]
        prev_edge, k, node = k, int(options[int(rng.integers(len(options)))]), nxt
    del prev_edge
    raw = np.array(pts)
    rounded, offs, nodes = _round_corners(raw, node_idx, np.array(offsets))
    lane_pts = _offset_right(rounded, offs)
    route_tmp = Route(lane_pts, np.zeros((1, 5)))
    node_s = [float(route_tmp.s_cum[i]) for i in nodes]
    turn = []
    for i in nodes:
        h = route_tmp.heading
        dh = np.angle(np.exp(1j * (h[min(i + 3, len(h) - 1)] - h[max(i - 4, 0)])))
        turn.append(abs(float(dh)) > np.radians(20))

    a, b = settings.accel_m_s2, settings.decel_m_s2
    t = -float(rng.uniform(0.0, 120.0))
    s = 0.0
    v = edge_cruise[0]
    phases: list[tuple[float, float, float, float, float]] = []
    for i, s_node in enumerate(node_s):
        key = approach[i]
        wants_stop = rng.random() < settings.stop_probability
        dwell = float(rng.uniform(*settings.stop_duration_s))
        s_line = max(s_node - STOP_LINE_BACK_M - length_m / 2, s + 0.5)
        # when would we reach the stop line (with nobody ahead)? is anybody waiting then?
        trial = _piece(t, s, max(s_line - s, 0.1), v, edge_cruise[i], 0.0, a, b)
        queue_m, last_dep = queues.ahead(key, trial[-1][0] + trial[-1][4])
        if wants_stop or queue_m > 0:
            s_stop = max(s_line - queue_m, s + 0.5)
            piece = _piece(t, s, max(s_stop - s, 0.1), v, edge_cruise[i], 0.0, a, b)
            phases.extend(piece)
            t = piece[-1][0] + piece[-1][4]
            depart = max(t + (dwell if wants_stop else 0.5), last_dep + QUEUE_HEADWAY_S)
            queues.add(key, t, depart, length_m + QUEUE_GAP_M)
            phases.append((t, s_stop, 0.0, 0.0, depart - t))
            t, s, v = depart, s_stop, 0.0
        else:
            v_node = settings.turn_speed_m_s if turn[i] else min(edge_cruise[i], edge_cruise[i + 1])
            v_node = min(v_node, edge_cruise[i], edge_cruise[i + 1])
            piece = _piece(t, s, max(s_node - s, 0.1), v, edge_cruise[i], v_node, a, b)
            phases.extend(piece)
            t = piece[-1][0] + piece[-1][4]
            s, v = s_node, v_node
        if t > settings.horizon_s:
            break
    phases.append((t, s, 0.0, 0.0, float("inf")))
    return Route(lane_pts, np.array(phases))


def kerbside_spots(network: RoadNetwork, rng: np.random.Generator, spacing_m: float = 14.0
                   ) -> np.ndarray:
    """Shuffled kerbside parking spots (N, 3): north_m, east_m, heading_rad (along the street)."""
    spots = []
    for edge in network.edges:
        if edge.street.kind == "curved":
            continue
        p0, p1 = edge.centre_ne_m[0], edge.centre_ne_m[-1]
        length = float(np.linalg.norm(p1 - p0))
        d = (p1 - p0) / length
        right = np.array([-d[1], d[0]])
        margin = 18.0
        off = edge.street.carriageway_m / 2 + PARKING_STRIP_M / 2
        for s in np.arange(margin, length - margin, spacing_m):
            side = 1.0 if rng.random() < 0.5 else -1.0
            p = p0 + d * s + right * off * side
            heading = float(np.arctan2(d[1], d[0])) + (0.0 if side > 0 else np.pi)
            spots.append((p[0], p[1], heading))
    arr = np.array(spots).reshape(-1, 3)
    return arr[rng.permutation(len(arr))]

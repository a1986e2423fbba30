"""Street network: a jittered grid of two- and four-lane streets plus curved streets, as a graph.

Coordinates are local (north_m, east_m) of the world origin. Intersections are the graph nodes,
street pieces between them the edges (each with its centre-line polyline). Vehicles drive on the
right: lane ``k`` (0 = next to the centre line) of a direction lies ``(k + 0.5) * lane_width_m``
to the right of the centre line. Streets carry a parking strip on each side.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from sitl.world.settings import RoadSettings

PARKING_STRIP_M = 2.2
"""Width of the kerbside parking strip on each side of a street."""


@dataclass(frozen=True)
class Street:
    """A drawn street: centre line (K, 2) north/east metres, total width and lanes per direction."""

    centre_ne_m: np.ndarray
    lanes_per_direction: int
    lane_width_m: float
    kind: str  # "street", "arterial" or "curved"

    @property
    def carriageway_m(self) -> float:
        return 2 * self.lanes_per_direction * self.lane_width_m

    @property
    def width_m(self) -> float:
        return self.carriageway_m + 2 * PARKING_STRIP_M


@dataclass(frozen=True)
class Edge:
    """A street piece between intersections ``a`` and ``b``; ``centre_ne_m`` runs from a to b."""

    a: int
    b: int
    centre_ne_m: np.ndarray
    street: Street

    @functools.cached_property
    def length_m(self) -> float:
        """Polyline length (computed once: route planning asks for it thousands of times)."""
        return float(np.linalg.norm(np.diff(self.centre_ne_m, axis=0), axis=1).sum())

    def min_radius_m(self) -> float:
        """Smallest turning radius along the polyline (inf for a straight edge)."""
        return self._min_radius_m

    @functools.cached_property
    def _min_radius_m(self) -> float:
        pts = self.centre_ne_m
        if len(pts) < 3:
            return float("inf")
        d = np.diff(pts, axis=0)
        seg = np.linalg.norm(d, axis=1)
        ang = np.abs(np.diff(np.unwrap(np.arctan2(d[:, 1], d[:, 0]))))
        with np.errstate(divide="ignore"):
            radius = 0.5 * (seg[1:] + seg[:-1]) / ang
        return float(np.min(radius))


@dataclass
class RoadNetwork:
    """Intersections (``nodes_ne_m`` (N, 2)), edges, and the drawn streets."""

    nodes_ne_m: np.ndarray
    edges: list[Edge]
    streets: list[Street]
    grid_north_m: np.ndarray
    """North coordinates of the east-west streets."""
    grid_east_m: np.ndarray
    """East coordinates of the north-south streets."""
    grid_widths: tuple[np.ndarray, np.ndarray] = field(default_factory=lambda: (np.zeros(0), np.zeros(0)))
    """Width (m) of each east-west and each north-south grid street."""
    adjacency: dict[int, list[int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        adj: dict[int, list[int]] = {i: [] for i in range(len(self.nodes_ne_m))}
        for k, edge in enumerate(self.edges):
            adj[edge.a].append(k)
            adj[edge.b].append(k)
        self.adjacency = adj

    def edge_path(self, k: int, from_node: int) -> tuple[np.ndarray, int]:
        """Centre line of edge ``k`` oriented away from ``from_node``, and the node it leads to."""
        edge = self.edges[k]
        if from_node == edge.a:
            return edge.centre_ne_m, edge.b
        return edge.centre_ne_m[::-1], edge.a


def _grid_lines(size_m: float, settings: RoadSettings, rng: np.random.Generator) -> np.ndarray:
    half = size_m / 2.0
    lines = []
    pos = -half + 0.5 * settings.block_m
    while pos < half - 0.3 * settings.block_m:
        lines.append(pos + rng.uniform(-settings.block_jitter_m, settings.block_jitter_m))
        pos += settings.block_m
    return np.array(sorted(lines))


def _curve(a: np.ndarray, b: np.ndarray, bulge_sign: float, n_pts: int = 24) -> np.ndarray:
    """Cubic Bezier from a to b bulging to one side, tangents 20 deg off the chord."""
    chord = b - a
    ang = np.radians(20.0) * bulge_sign
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    c1 = a + 0.35 * rot @ chord
    c2 = b - 0.35 * rot.T @ chord
    t = np.linspace(0.0, 1.0, n_pts)[:, None]
    return (1 - t) ** 3 * a + 3 * (1 - t) ** 2 * t * c1 + 3 * (1 - t) * t**2 * c2 + t**3 * b


def build_road_network(size_m: float, settings: RoadSettings, rng: np.random.Generator) -> RoadNetwork:
    """Deterministic (given ``rng``) grid of streets with curved streets cutting through blocks."""
    half = size_m / 2.0
    rows = _grid_lines(size_m, settings, rng)  # north coordinates of E-W streets
    cols = _grid_lines(size_m, settings, rng)  # east coordinates of N-S streets
    if len(rows) < 2 or len(cols) < 2:
        raise ValueError(
            f"world.size_m = {size_m} with roads.block_m = {settings.block_m} gives fewer than 2 streets "
            "each way; use a larger world or smaller blocks"
        )
    lw = settings.lane_width_m

    def lanes(i: int) -> int:
        return 2 if i % settings.arterial_every == 1 else 1

    row_streets = [Street(np.array([[n, -half], [n, half]]), lanes(i), lw, "arterial" if lanes(i) == 2 else "street")
                   for i, n in enumerate(rows)]
    col_streets = [Street(np.array([[-half, e], [half, e]]), lanes(j), lw, "arterial" if lanes(j) == 2 else "street")
                   for j, e in enumerate(cols)]
    nr, nc = len(rows), len(cols)
    nodes = np.array([[n, e] for n in rows for e in cols])

    def node(i: int, j: int) -> int:
        return i * nc + j

    edges: list[Edge] = []
    for i in range(nr):
        for j in range(nc - 1):
            edges.append(Edge(node(i, j), node(i, j + 1), nodes[[node(i, j), node(i, j + 1)]], row_streets[i]))
    for j in range(nc):
        for i in range(nr - 1):
            edges.append(Edge(node(i, j), node(i + 1, j), nodes[[node(i, j), node(i + 1, j)]], col_streets[j]))

    streets = row_streets + col_streets
    blocks = [(i, j) for i in range(nr - 1) for j in range(nc - 1)]
    chosen = rng.permutation(len(blocks))[: settings.curved_roads]
    for k in chosen:
        i, j = blocks[int(k)]
        if rng.random() < 0.5:
            a, b = node(i, j), node(i + 1, j + 1)
        else:
            a, b = node(i, j + 1), node(i + 1, j)
        centre = _curve(nodes[a], nodes[b], 1.0 if rng.random() < 0.5 else -1.0)
        street = Street(centre, 1, lw, "curved")
        streets.append(street)
        edges.append(Edge(a, b, centre, street))
    widths = (np.array([s.width_m for s in row_streets]), np.array([s.width_m for s in col_streets]))
    return RoadNetwork(nodes, edges, streets, rows, cols, widths)

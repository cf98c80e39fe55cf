"""Procedural indoor layouts: rectangular rooms on a grid, joined by doors, generated from a seed.

A layout is pure geometry (no rendering): rooms, doors, distractor objects,
a start pose and a goal. World coordinates follow ROS: metres, ``x`` east,
``y`` north, yaw counter-clockwise from ``+x``. The MiniWorld world
(:mod:`lspe_offline.sim.world`) builds its 3D scene from it, and evaluation
uses :meth:`Layout.shortest_path_length` (for SPL) and :meth:`Layout.floor_plan`
(for coverage heatmaps and replay).

Levels echo the paper's Fig. 4 (small, medium and large mazes): ``easy`` has
4 rooms with wide doors, ``medium`` 6, ``hard`` 9 to 11 with narrow doors and
distractor boxes. Rooms are cells of a grid chosen as a random connected set;
doors form a random spanning tree of the cells' adjacency plus a few extra
doors, so there are loops but most paths are unique.

Every waypoint a path uses (start, goal, each door's two approach points) lies
at least ``inset`` metres from every wall of its room, and distractors hug
the walls, so a straight segment between two waypoints of the same room is
free of obstacles (a rectangle shrunk by ``inset`` is convex). That is what
lets an oracle follow :meth:`Layout.shortest_path` without collisions.
"""

from __future__ import annotations

import functools
import heapq
import importlib.util
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lspe_offline.errors import LspeError

#: Wall textures of MiniWorld (each has a ``<name>_1.png``); every room of a layout gets its own.
WALL_TEXTURES = (
    "brick_wall", "cinder_blocks", "concrete", "concrete_tiles", "drywall", "stucco",
    "wood_planks", "marble", "metal_grill", "rock", "cardboard", "wood", "airduct_grate",
    "slime", "white", "water",
)
FLOOR_TEXTURES = ("floor_tiles_bw", "asphalt", "concrete_tiles", "wood_planks", "marble", "concrete")
DISTRACTOR_COLORS = ("red", "green", "blue", "purple", "yellow", "grey")

WALL_THICKNESS = 0.2
"""Gap between neighbouring rooms (m): the depth of every door."""
INSET = 1.0
"""Distance (m) of every path waypoint from the walls of its room."""
AGENT_RADIUS = 0.3
"""The robot's collision radius (m): a Go2 is about 0.7 m long and 0.31 m wide."""


@dataclass(frozen=True)
class LevelSpec:
    """What a difficulty level draws from."""

    grid: tuple[int, int]
    """Rows and columns of the grid the rooms are chosen from."""
    rooms: tuple[int, int]
    """Fewest and most rooms (inclusive)."""
    room_size: tuple[float, float]
    """Range of each grid column's width and row's height (m)."""
    door_width: tuple[float, float]
    """Range of door widths (m)."""
    extra_doors: int
    """Doors beyond the spanning tree (loops)."""
    distractors_per_room: float
    """Boxes along the walls, per room on average."""


LEVELS: dict[str, LevelSpec] = {
    "easy": LevelSpec((3, 3), (4, 4), (4.0, 5.5), (1.5, 1.8), 1, 0.0),
    "medium": LevelSpec((3, 3), (6, 6), (3.5, 5.0), (1.1, 1.3), 1, 0.5),
    "hard": LevelSpec((4, 4), (9, 11), (3.0, 4.5), (0.85, 1.0), 1, 1.2),
}
LEVEL_IDS = {name: i for i, name in enumerate(LEVELS)}


def check_level(level: str, field_name: str = "level") -> str:
    if level not in LEVELS:
        raise LspeError(f"{field_name}: unknown level {level!r}; one of {', '.join(LEVELS)}")
    return level


@dataclass(frozen=True)
class Room:
    """An axis-aligned rectangular room ``[x0, x1] x [y0, y1]`` with its textures."""

    index: int
    cell: tuple[int, int]
    x0: float
    y0: float
    x1: float
    y1: float
    wall_texture: str
    floor_texture: str

    @property
    def center(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        return (self.x0 + margin <= x <= self.x1 - margin) and (self.y0 + margin <= y <= self.y1 - margin)


@dataclass(frozen=True)
class Door:
    """An opening of ``width`` m in the wall between two rooms, centred at ``center``.

    ``normal`` is ``"x"`` for a door in a vertical wall (crossed along x) and
    ``"y"`` for one in a horizontal wall.
    """

    rooms: tuple[int, int]
    center: tuple[float, float]
    normal: str
    width: float

    def approach(self, layout: Layout, room: int) -> tuple[float, float]:
        """The waypoint ``INSET`` m inside ``room``, straight in front of the door."""
        r = layout.rooms[room]
        cx, cy = self.center
        if self.normal == "x":
            return (r.x0 + INSET, cy) if cx < r.x0 else (r.x1 - INSET, cy)
        return (cx, r.y0 + INSET) if cy < r.y0 else (cx, r.y1 - INSET)


@dataclass(frozen=True)
class Distractor:
    """A box of side ``size`` m standing against a wall."""

    x: float
    y: float
    size: float
    color: str

    @property
    def radius(self) -> float:
        # MiniWorld's bounding circle of a box (its half diagonal).
        return math.sqrt(2.0) * self.size / 2


@dataclass(frozen=True)
class PlanTransform:
    """World (x, y) metres -> floor-plan pixel (column, row) of :meth:`Layout.floor_plan`."""

    px_per_m: float
    x_min: float
    y_max: float

    @property
    def matrix(self) -> np.ndarray:
        """The 2x3 affine map [col, row] = M @ [x, y, 1] (row grows southwards)."""
        s = self.px_per_m
        return np.array([[s, 0.0, -s * self.x_min], [0.0, -s, s * self.y_max]])

    def to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Float pixel coordinates (..., 2) of world points (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([(xy[..., 0] - self.x_min) * self.px_per_m,
                         (self.y_max - xy[..., 1]) * self.px_per_m], axis=-1)


@dataclass
class Layout:
    """One generated world: rooms, doors, distractors, a start pose ``(x, y, yaw)`` and a goal ``(x, y)``."""

    level: str
    seed: int
    rooms: list[Room]
    doors: list[Door]
    distractors: list[Distractor]
    start: tuple[float, float, float]
    goal: tuple[float, float]
    start_room: int
    goal_room: int
    wall_thickness: float = WALL_THICKNESS
    inset: float = INSET
    _neighbours: dict[int, list[int]] = field(default_factory=dict, repr=False, compare=False)

    # --- geometry -------------------------------------------------------------------

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of all rooms."""
        return (min(r.x0 for r in self.rooms), min(r.y0 for r in self.rooms),
                max(r.x1 for r in self.rooms), max(r.y1 for r in self.rooms))

    @property
    def door_widths(self) -> np.ndarray:
        return np.array([d.width for d in self.doors])

    def room_at(self, x: float, y: float) -> int | None:
        """Index of the room containing (x, y); in a doorway, the nearest room's; outside all, None."""
        for r in self.rooms:
            if r.contains(x, y):
                return r.index
        best, best_d = None, self.wall_thickness + 1e-6
        for r in self.rooms:
            d = math.hypot(max(r.x0 - x, 0, x - r.x1), max(r.y0 - y, 0, y - r.y1))
            if d <= best_d:
                best, best_d = r.index, d
        return best

    def room_hops(self, source: int) -> dict[int, int]:
        """Door-graph distance (number of doors) from room ``source`` to every room."""
        hops = {source: 0}
        frontier = [source]
        while frontier:
            nxt = []
            for a in frontier:
                for b in self.neighbours(a):
                    if b not in hops:
                        hops[b] = hops[a] + 1
                        nxt.append(b)
            frontier = nxt
        return hops

    def neighbours(self, room: int) -> list[int]:
        if not self._neighbours:
            for d in self.doors:
                self._neighbours.setdefault(d.rooms[0], []).append(d.rooms[1])
                self._neighbours.setdefault(d.rooms[1], []).append(d.rooms[0])
        return self._neighbours.get(room, [])

    # --- paths ----------------------------------------------------------------------

    def shortest_path(self, a: tuple[float, float] | np.ndarray,
                      b: tuple[float, float] | np.ndarray) -> np.ndarray:
        """Waypoints (K, 2) from ``a`` to ``b`` through doors, shortest over the door graph.

        The graph's nodes are ``a``, ``b`` and both approach points of every
        door; segments join nodes of the same room, and each door joins its
        two approach points (a straight, perpendicular crossing).
        """
        a = (float(a[0]), float(a[1]))
        b = (float(b[0]), float(b[1]))
        ra, rb = self.room_at(*a), self.room_at(*b)
        if ra is None or rb is None:
            raise LspeError(f"layout {self.level}/{self.seed}: point {a if ra is None else b} "
                            "is outside every room")
        nodes: list[tuple[float, float]] = [a, b]
        node_room: list[int] = [ra, rb]
        for d in self.doors:
            for room in d.rooms:
                nodes.append(d.approach(self, room))
                node_room.append(room)
        by_room: dict[int, list[int]] = {}
        for i, room in enumerate(node_room):
            by_room.setdefault(room, []).append(i)
        edges: dict[int, list[tuple[int, float]]] = {i: [] for i in range(len(nodes))}

        def link(i: int, j: int) -> None:
            w = math.dist(nodes[i], nodes[j])
            edges[i].append((j, w))
            edges[j].append((i, w))

        for members in by_room.values():
            for p, i in enumerate(members):
                for j in members[p + 1:]:
                    link(i, j)
        for k in range(len(self.doors)):
            link(2 + 2 * k, 3 + 2 * k)

        dist = {0: 0.0}
        prev: dict[int, int] = {}
        heap = [(0.0, 0)]
        while heap:
            d0, i = heapq.heappop(heap)
            if i == 1:
                break
            if d0 > dist.get(i, math.inf):
                continue
            for j, w in edges[i]:
                nd = d0 + w
                if nd < dist.get(j, math.inf):
                    dist[j], prev[j] = nd, i
                    heapq.heappush(heap, (nd, j))
        if 1 not in dist:
            raise LspeError(f"layout {self.level}/{self.seed}: no path from {a} to {b}")
        path = [1]
        while path[-1] != 0:
            path.append(prev[path[-1]])
        return np.array([nodes[i] for i in reversed(path)], dtype=np.float64)

    def shortest_path_length(self, a: tuple[float, float] | np.ndarray,
                             b: tuple[float, float] | np.ndarray) -> float:
        """Length (m) of :meth:`shortest_path` from ``a`` to ``b``."""
        path = self.shortest_path(a, b)
        return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())

    @property
    def goal_distance(self) -> float:
        """Shortest path length (m) from the start to the goal."""
        return self.shortest_path_length(self.start[:2], self.goal)

    def random_point(self, rng: np.random.Generator, room: int | None = None) -> tuple[float, float]:
        """A uniform point at least ``inset`` from the walls of ``room`` (a random room when None)."""
        r = self.rooms[int(rng.integers(len(self.rooms))) if room is None else room]
        return (float(rng.uniform(r.x0 + self.inset, r.x1 - self.inset)),
                float(rng.uniform(r.y0 + self.inset, r.y1 - self.inset)))

    # --- pictures -------------------------------------------------------------------

    def floor_plan(self, px_per_m: float = 20.0, margin_m: float = 0.5,
                   markers: bool = True) -> tuple[np.ndarray, PlanTransform]:
        """A top-down RGB uint8 picture of the layout and the world->pixel transform that goes with it.

        Rooms are filled with the mean colour of their wall texture, walls and
        the outside are dark, distractors grey discs and, with ``markers``, the
        layout's start a green disc and its goal a red one.
        """
        import cv2

        if px_per_m <= 0:
            raise LspeError(f"px_per_m: must be positive, got {px_per_m}")
        x0, y0, x1, y1 = self.bounds
        tf = PlanTransform(float(px_per_m), x0 - margin_m, y1 + margin_m)
        width = math.ceil((x1 - x0 + 2 * margin_m) * px_per_m)
        height = math.ceil((y1 - y0 + 2 * margin_m) * px_per_m)
        img = np.full((height, width, 3), 40, dtype=np.uint8)

        def rect(xa: float, ya: float, xb: float, yb: float, color: tuple[int, ...]) -> None:
            (ca, ra), (cb, rb) = tf.to_pixel(np.array([[xa, yb], [xb, ya]]))
            cv2.rectangle(img, (round(ca), round(ra)),
                          (round(cb) - 1, round(rb) - 1), color, thickness=-1)

        for r in self.rooms:
            rect(r.x0, r.y0, r.x1, r.y1, texture_color(r.wall_texture))
        for d in self.doors:
            color = texture_color(self.rooms[d.rooms[0]].wall_texture)
            cx, cy = d.center
            h, t = d.width / 2, self.wall_thickness / 2 + 1e-3
            if d.normal == "x":
                rect(cx - t, cy - h, cx + t, cy + h, color)
            else:
                rect(cx - h, cy - t, cx + h, cy + t, color)

        def disc(x: float, y: float, radius: float, color: tuple[int, ...]) -> None:
            c, r = tf.to_pixel(np.array([x, y]))
            cv2.circle(img, (round(c), round(r)), max(1, round(radius * px_per_m)),
                       color, thickness=-1, lineType=cv2.LINE_AA)

        for o in self.distractors:
            disc(o.x, o.y, o.size / 2, (110, 110, 110))
        if markers:
            disc(self.start[0], self.start[1], 0.3, (40, 200, 60))
            disc(self.goal[0], self.goal[1], 0.3, (220, 40, 40))
        return img, tf

    def to_dict(self) -> dict:
        """A JSON-safe description (the seed and level regenerate it; this is for reading)."""
        out = asdict(self)
        out.pop("_neighbours", None)
        return out


@functools.cache
def texture_color(name: str) -> tuple[int, int, int]:
    """Mean RGB of MiniWorld's ``<name>_1.png`` (found without importing MiniWorld, which opens a GL
    context)."""
    spec = importlib.util.find_spec("miniworld")
    if spec is not None and spec.submodule_search_locations:
        path = Path(next(iter(spec.submodule_search_locations))) / "textures" / f"{name}_1.png"
        if path.is_file():
            import cv2

            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if bgr is not None:
                b, g, r = bgr.reshape(-1, 3).mean(axis=0)
                return (int(r), int(g), int(b))
    h = sum(ord(c) * 31 ** i for i, c in enumerate(name)) % 0xFFFFFF
    return ((h >> 16) & 255, (h >> 8) & 255, h & 255)


# --- generation -----------------------------------------------------------------------


def generate_layout(level: str, seed: int) -> Layout:
    """The layout of ``level`` for ``seed``: the same pair always gives the same layout."""
    spec = LEVELS[check_level(level)]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), LEVEL_IDS[level], 0x1A7]))
    rows, cols = spec.grid
    widths = rng.uniform(*spec.room_size, size=cols)
    heights = rng.uniform(*spec.room_size, size=rows)
    xs = np.concatenate([[0.0], np.cumsum(widths + WALL_THICKNESS)])
    ys = np.concatenate([[0.0], np.cumsum(heights + WALL_THICKNESS)])

    cells = _connected_cells(rng, rows, cols, int(rng.integers(spec.rooms[0], spec.rooms[1] + 1)))
    wall_tex = rng.permutation(len(WALL_TEXTURES))
    rooms = []
    for i, (r, c) in enumerate(cells):
        rooms.append(Room(i, (r, c), float(xs[c]), float(ys[r]), float(xs[c] + widths[c]),
                          float(ys[r] + heights[r]), WALL_TEXTURES[wall_tex[i]],
                          FLOOR_TEXTURES[int(rng.integers(len(FLOOR_TEXTURES)))]))
    index = {room.cell: room.index for room in rooms}

    adjacent = [(index[(r, c)], index[(r + dr, c + dc)]) for (r, c) in cells
                for dr, dc in ((0, 1), (1, 0)) if (r + dr, c + dc) in index]
    tree, rest = _spanning_tree(rng, len(rooms), adjacent)
    extra = [rest[i] for i in rng.permutation(len(rest))[: spec.extra_doors]]
    doors = [_make_door(rng, rooms[a], rooms[b], spec) for a, b in sorted(tree + extra)]

    layout = Layout(level, int(seed), rooms, doors, [], (0.0, 0.0, 0.0), (0.0, 0.0), 0, 0)
    layout.distractors = _place_distractors(rng, layout, round(spec.distractors_per_room * len(rooms)))

    start_room = int(rng.integers(len(rooms)))
    hops = layout.room_hops(start_room)
    others = [i for i in range(len(rooms)) if i != start_room]
    # Far rooms are likelier goals: weight by squared door distance.
    weights = np.array([hops[i] ** 2 for i in others], dtype=float)
    goal_room = int(others[rng.choice(len(others), p=weights / weights.sum())])
    sx, sy = layout.random_point(rng, start_room)
    layout.start = (sx, sy, float(rng.uniform(-math.pi, math.pi)))
    layout.goal = layout.random_point(rng, goal_room)
    layout.start_room, layout.goal_room = start_room, goal_room
    return layout


def _connected_cells(rng: np.random.Generator, rows: int, cols: int, n: int) -> list[tuple[int, int]]:
    """``n`` grid cells grown from a random seed cell, each new one touching the set."""
    chosen = [(int(rng.integers(rows)), int(rng.integers(cols)))]
    while len(chosen) < n:
        frontier = sorted({(r + dr, c + dc) for r, c in chosen
                           for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0))
                           if 0 <= r + dr < rows and 0 <= c + dc < cols} - set(chosen))
        chosen.append(frontier[int(rng.integers(len(frontier)))])
    return sorted(chosen)


def _spanning_tree(rng: np.random.Generator, n: int, edges: list[tuple[int, int]],
                   ) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """Random spanning tree (Kruskal over shuffled edges): (tree edges, the others)."""
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    tree, rest = [], []
    for k in rng.permutation(len(edges)):
        a, b = edges[k]
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            tree.append((a, b))
        else:
            rest.append((a, b))
    return tree, rest


def _make_door(rng: np.random.Generator, a: Room, b: Room, spec: LevelSpec) -> Door:
    width = float(rng.uniform(*spec.door_width))
    # Keep the door's approach point in the room's core and its jambs clear of the corners.
    margin = max(INSET, width / 2 + 0.3)
    if a.cell[0] == b.cell[0]:
        lo, hi = a.y0 + margin, a.y1 - margin
        return Door((a.index, b.index), ((a.x1 + b.x0) / 2, float(rng.uniform(lo, hi))), "x", width)
    lo, hi = a.x0 + margin, a.x1 - margin
    return Door((a.index, b.index), (float(rng.uniform(lo, hi)), (a.y1 + b.y0) / 2), "y", width)


def _place_distractors(rng: np.random.Generator, layout: Layout, count: int) -> list[Distractor]:
    """Boxes against walls, away from doors and each other (so waypoint segments stay clear)."""
    placed: list[Distractor] = []
    for _ in range(count):
        for _attempt in range(50):
            room = layout.rooms[int(rng.integers(len(layout.rooms)))]
            size = float(rng.uniform(0.3, 0.4))
            off = math.sqrt(2.0) * size / 2 + 0.03
            side = int(rng.integers(4))
            if side in (0, 1):  # west / east wall
                x = room.x0 + off if side == 0 else room.x1 - off
                y = float(rng.uniform(room.y0 + off, room.y1 - off))
            else:  # south / north wall
                y = room.y0 + off if side == 2 else room.y1 - off
                x = float(rng.uniform(room.x0 + off, room.x1 - off))
            near_door = any(
                math.dist((x, y), d.center) < d.width / 2 + 0.6 + off + layout.wall_thickness
                for d in layout.doors if room.index in d.rooms
            )
            crowded = any(math.dist((x, y), (o.x, o.y)) < o.radius + off + 0.1 for o in placed)
            if not (near_door or crowded):
                placed.append(Distractor(x, y, size,
                                         DISTRACTOR_COLORS[int(rng.integers(len(DISTRACTOR_COLORS)))]))
                break
    return placed

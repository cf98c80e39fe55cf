"""How a building looks on a given day: light, furniture, people walking by, and the camera's own effects.

A real building is not the same on the day the robot drives in it as on the
days it was recorded: daylight and lamps change, somebody moves the boxes,
people walk past, and the camera's auto-exposure answers with gain noise and
motion blur. A :class:`Day` holds all of that for one run or one evaluation
episode; :meth:`~lspe_offline.sim.world.LayoutWorld.set_day` puts it into the
MiniWorld scene and :func:`camera_effects` onto each frame.

**Recorded days** (``simulate --appearance varied``, :func:`recording_day`), one per run, since a Go2
is powered up for each run:

- *Light*: the diffuse level uniform in MiniWorld's own domain-randomisation range (0.45–0.8, its
  ``light_color``), the ambient in its range (0.35–0.55, ``light_ambient``), a colour temperature
  shifting red against blue by up to ±0.06 (warm lamps, cool daylight), and the light's position
  anywhere in MiniWorld's range (±40 m across, 2.5–5 m up): the time of day.
- *Furniture*: every distractor box slid along its wall by up to ±0.6 m, except a box that the run's
  own path comes near, where it stays (below).
- *People*: 0 to :func:`people_count` passers-by, each walking once along the door graph between two
  points of the building at 0.6–1.2 m/s, setting off at a random time of the run (:func:`passers_by`). They make way for the operator's robot (one within 2.5 m
  and not behind it steps sideways to 1.5 m beside its line of travel, :func:`step_aside`), so they
  are seen and never hit.
- *Camera*: auto-exposure gain, sensor noise that grows with the gain, and horizontal motion blur
  at the yaw rate; the bag's JPEG is the recorder's own.

A varied recording keeps the fixed recording's poses, commands and timestamps, bit for bit (a test
checks it): the motion of a run is simulated first, in the building as the layout has it, and the day
is drawn only for what the camera sees, from a random stream of its own. That is why people step
aside and why a box stays where the run's path came within touching distance of where it stood or
of where it would go: either would change the motion.

**The deployment day** (``evaluate --deploy-day changed``, :func:`deployment_day`), one per episode:

- *Light outside the recorded range*, darker (diffuse 0.25–0.40, ambient 0.22–0.32: an evening) or
  brighter (diffuse 0.85–1.0, ambient 0.58–0.70: a sunlit afternoon), half the episodes each.
- *Every box moved* along its wall by 0.3–0.6 m.
- *People walking* (:func:`people_count` of them) who are obstacles: the robot's disc collides with
  theirs, they occlude what is behind them, and they do not step aside; a person whose next step
  would touch the robot waits, and one kept waiting :data:`PATIENCE` s in all while the robot stays
  within :data:`YIELD_RADIUS` of them turns back along their route, as somebody who meets a robot in
  a corridor does (:meth:`Walker.advance`). Their routes keep 1 m from the episode's start and goal,
  so nobody parks on a goal. (Before 2026-12-24 a person waited for as long as the robot stood in
  their way: on the target-days benchmark's hard changed day, 43 of 105 failed episodes ended in such
  a stand-off, the person within 1 m of the robot for most of the last 15 s, kept waiting 6–59 s;
  nobody kept waiting by a robot in a real corridor stands there that long.)
- *Camera effects*, as recorded, and the frame goes through JPEG at the bag's quality (90), as the
  robot's own camera topic would hand it over.

``deploy_day="same"`` repeats the recording's kind of day. After a fixed recording it is the building
as the layout has it, under MiniWorld's default light, with no people and no camera effects: what
every evaluation measured before this module existed. After a varied one (``evaluate --appearance
varied``) each episode is a day drawn as :func:`recording_day` draws a run's, through the bag's JPEG.
(Measured on one easy building: a policy trained on a varied recording reached 50–66 % on the plain
default-light day, below its 78–90 % on a changed day. MiniWorld's default light stands at (0, 2.5, 0),
inside the building, where every recorded day's stands tens of metres away, and its frames carry no
camera noise: the plain day was the one the recording had never seen.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from lspe_offline.errors import LspeError
from lspe_offline.sim.layout import AGENT_RADIUS, Distractor, Layout

Appearance = Literal["fixed", "varied"]
DeployDay = Literal["same", "changed"]

DEFAULT_DIFFUSE = 0.7
DEFAULT_AMBIENT = 0.45
DEFAULT_LIGHT_POS = (0.0, 2.5, 0.0)
RECORDED_DIFFUSE = (0.45, 0.8)
"""Diffuse light level of a recorded day: MiniWorld's ``light_color`` randomisation range."""
RECORDED_AMBIENT = (0.35, 0.55)
"""Ambient light level of a recorded day: MiniWorld's ``light_ambient`` randomisation range."""
DARKER = ((0.25, 0.40), (0.22, 0.32))
"""(diffuse, ambient) ranges of a darker deployment day, below every recorded one."""
BRIGHTER = ((0.85, 1.0), (0.58, 0.70))
"""(diffuse, ambient) ranges of a brighter deployment day, above every recorded one."""
TINT = 0.06
"""Largest colour-temperature shift: red up and blue down by this (warm), or the other way (cool)."""
BOX_SLIDE = 0.6
"""Furthest (m) a box is slid along its wall between days."""
PERSON_RADIUS = 0.25
"""A person's collision disc (m): shoulders about 0.45 m wide."""
PERSON_SPEED = (0.6, 1.2)
"""Walking speed range (m/s)."""
CLEARANCE = AGENT_RADIUS + PERSON_RADIUS + 0.1
"""Centre distance (m) at which a person waits for (deployment) or steps aside for (recording) the robot."""
YIELD_RADIUS = 2.5
"""Distance (m) at which a person in a recording makes way for the operator's robot."""
PATIENCE = 2.0
"""Seconds a deployment day's person waits, in all, for a robot in their way before turning back."""
YIELD_SIDE = 1.5
"""How far (m) beside the robot's line of travel a person who makes way stands."""
JPEG_QUALITY = 90
"""The bag's JPEG quality (the recorder's default), applied to a deployment day's frames."""
CLOTHES = ("blue", "red", "green", "purple", "grey", "yellow")


@dataclass(frozen=True)
class Light:
    """The scene's one point light: diffuse and ambient RGB and position (MiniWorld's x, y up, z)."""

    diffuse: tuple[float, float, float] = (DEFAULT_DIFFUSE,) * 3
    ambient: tuple[float, float, float] = (DEFAULT_AMBIENT,) * 3
    position: tuple[float, float, float] = DEFAULT_LIGHT_POS


@dataclass
class Walker:
    """A person walking to and fro along a polyline of waypoints (the door graph's path between two
    points), ``offset`` m into it at the start."""

    route: np.ndarray
    """[K, 2] waypoints (x, y), K ≥ 2."""
    speed: float
    offset: float = 0.0
    clothes: str = "blue"
    travelled: float = field(default=0.0, init=False)
    """Where along the route, there and back (:meth:`position_at`): metres walked so far, until the
    person turns back (a waiting person does not advance)."""
    waited: float = field(default=0.0, init=False)
    """Seconds kept waiting by the robot since it last came within :data:`YIELD_RADIUS`."""
    once: bool = False
    """Walk the route once, from ``start`` s into the run, and be gone before and after."""
    start: float = 0.0

    def __post_init__(self) -> None:
        self.route = np.asarray(self.route, dtype=np.float64).reshape(-1, 2)
        seg = np.linalg.norm(np.diff(self.route, axis=0), axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.travelled = float(self.offset)

    @property
    def length(self) -> float:
        return float(self._cum[-1])

    def present_at(self, seconds: float) -> bool:
        """Whether the person is in the building ``seconds`` into the run (always, unless ``once``)."""
        return not self.once or 0.0 <= seconds - self.start <= self.length / max(self.speed, 1e-9)

    def at_time(self, seconds: float) -> np.ndarray | None:
        """Where a person who never waits is ``seconds`` into the run (None: not in the building)."""
        if not self.present_at(seconds):
            return None
        return self.position_at(self.offset + self.speed * (seconds - (self.start if self.once else 0.0)))

    def position_at(self, travelled: float) -> np.ndarray:
        """(x, y) after walking ``travelled`` m, turning back at either end."""
        total = self.length
        if total <= 1e-9:
            return self.route[0].copy()
        s = travelled % (2 * total)
        s = s if s <= total else 2 * total - s
        i = int(np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self.route) - 2))
        f = (s - self._cum[i]) / max(self._cum[i + 1] - self._cum[i], 1e-9)
        return self.route[i] + f * (self.route[i + 1] - self.route[i])

    @property
    def position(self) -> np.ndarray:
        return self.position_at(self.travelled)

    def heading(self) -> float:
        """Yaw the person faces (along the way they walk)."""
        a, b = self.position_at(self.travelled), self.position_at(self.travelled + 0.05)
        return math.atan2(b[1] - a[1], b[0] - a[0])

    def advance(self, dt: float, robot_xy: np.ndarray | None = None) -> None:
        """Walk ``dt`` s on, unless the next position would touch the robot at ``robot_xy``: then wait,
        and once kept waiting :data:`PATIENCE` s in all (counted while the robot stays within
        :data:`YIELD_RADIUS`) turn back and walk the other way where that is free."""
        if robot_xy is None:
            self.travelled += self.speed * dt
            return
        robot_xy = np.asarray(robot_xy, dtype=np.float64)[:2]
        if np.linalg.norm(self.position - robot_xy) >= YIELD_RADIUS:
            self.waited = 0.0
        blocked = lambda: np.linalg.norm(self.position_at(self.travelled + self.speed * dt) - robot_xy) < CLEARANCE
        if blocked():
            self.waited += dt
            if self.waited < PATIENCE:
                return
            self.turn_back()
            self.waited = 0.0
            if blocked():
                return
        self.travelled += self.speed * dt

    def turn_back(self) -> None:
        """Face the other way where one stands: the same position, walked from the route's other end."""
        loop = 2 * self.length
        if loop <= 1e-9:
            return
        base = math.floor(self.travelled / loop) * loop
        self.travelled = base + (loop - (self.travelled - base))


@dataclass
class Day:
    """One day in a building: its light, where the boxes stand, who walks by, and the camera."""

    light: Light = field(default_factory=Light)
    boxes: tuple[Distractor, ...] | None = None
    """The distractors where they stand today; None: where the layout has them."""
    people: list[Walker] = field(default_factory=list)
    solid_people: bool = False
    """Whether people are obstacles (deployment) or step aside for the robot (recording)."""
    camera: bool = False
    """Auto-exposure gain, noise and motion blur on each frame (:func:`camera_effects`)."""
    jpeg: int = 0
    """JPEG quality a frame goes through (0: none; the recorder encodes its own)."""
    seed: int = 0
    """Seed of the camera's per-frame noise."""
    kind: str = "nominal"
    """What made it: nominal, recorded, darker or brighter."""

    @property
    def nominal(self) -> bool:
        return self.kind == "nominal"

    def describe(self, layout: Layout) -> dict:
        """What an episode marker or a results file says about the day in ``layout``."""
        moved = 0 if self.boxes is None else sum(b != o for b, o in zip(self.boxes, layout.distractors))
        return {"kind": self.kind, "diffuse": [round(v, 3) for v in self.light.diffuse],
                "ambient": [round(v, 3) for v in self.light.ambient],
                "light_position": [round(v, 2) for v in self.light.position],
                "boxes_moved": int(moved), "people": len(self.people)}


def check_appearance(value: str, field_name: str = "appearance") -> str:
    if value not in ("fixed", "varied"):
        raise LspeError(f"{field_name}: must be fixed or varied, got {value!r}")
    return value


def check_deploy_day(value: str, field_name: str = "deploy_day") -> str:
    if value not in ("same", "changed"):
        raise LspeError(f"{field_name}: must be same or changed, got {value!r}")
    return value


def people_count(layout: Layout) -> int:
    """People walking on a busy day: one per four rooms, at least one (easy 1, medium 2, hard 3)."""
    return max(1, math.ceil(len(layout.rooms) / 4))


def _tinted(level: float, tint: float) -> tuple[float, float, float]:
    return (float(np.clip(level + tint, 0, 1)), float(np.clip(level, 0, 1)), float(np.clip(level - tint, 0, 1)))


def _light(rng: np.random.Generator, diffuse: tuple[float, float], ambient: tuple[float, float]) -> Light:
    tint = float(rng.uniform(-TINT, TINT))
    return Light(_tinted(float(rng.uniform(*diffuse)), tint), _tinted(float(rng.uniform(*ambient)), tint),
                 (float(rng.uniform(-40, 40)), float(rng.uniform(2.5, 5.0)), float(rng.uniform(-40, 40))))


def _wall_axis(layout: Layout, box: Distractor) -> tuple[int, float, float] | None:
    """(axis the box may slide along: 0 = x, 1 = y; its lowest and highest centre) for a box against a
    wall of its room, or None when it is in no room."""
    room = layout.room_at(box.x, box.y)
    if room is None:
        return None
    r = layout.rooms[room]
    off = box.radius + 0.03
    near_x = min(abs(box.x - r.x0), abs(box.x - r.x1))
    near_y = min(abs(box.y - r.y0), abs(box.y - r.y1))
    if near_x <= near_y:  # against a west or east wall: slides along y
        return 1, r.y0 + off, r.y1 - off
    return 0, r.x0 + off, r.x1 - off


def _slid(layout: Layout, box: Distractor, shift: float, others: list[Distractor]) -> Distractor | None:
    """``box`` slid ``shift`` m along its wall, or None when that lands near a door or another box."""
    axis = _wall_axis(layout, box)
    if axis is None:
        return None
    a, lo, hi = axis
    x, y = (float(np.clip(box.x + shift, lo, hi)), box.y) if a == 0 else (box.x, float(np.clip(box.y + shift, lo, hi)))
    room = layout.room_at(box.x, box.y)
    off = box.radius + 0.03
    if any(math.dist((x, y), d.center) < d.width / 2 + 0.6 + off + layout.wall_thickness
           for d in layout.doors if room in d.rooms):
        return None
    if any(math.dist((x, y), (o.x, o.y)) < o.radius + off + 0.1 for o in others):
        return None
    return Distractor(x, y, box.size, box.color)


def moved_boxes(layout: Layout, rng: np.random.Generator, shift: tuple[float, float],
                keep_clear: np.ndarray | None = None) -> tuple[Distractor, ...]:
    """The layout's boxes, each slid along its wall by a uniform ``shift`` range of metres either way.

    A box stays put where its slide would land by a door or another box, and, with ``keep_clear``
    ([N, 2] positions of the robot), where the robot came within touching distance of where it stood
    or of where it would go."""
    placed: list[Distractor] = []
    for box in layout.distractors:
        amount = float(rng.uniform(*shift)) * float(rng.choice([-1.0, 1.0]))
        moved = _slid(layout, box, amount, placed)
        if moved is not None and keep_clear is not None and len(keep_clear):
            reach = box.radius + AGENT_RADIUS + 0.1
            for b in (box, moved):
                if np.min(np.linalg.norm(keep_clear[:, :2] - np.array([b.x, b.y]), axis=1)) < reach:
                    moved = None
                    break
        placed.append(moved if moved is not None else box)
    return tuple(placed)


def _far_from(route: np.ndarray, points: list[np.ndarray], margin: float) -> bool:
    """Whether every segment of ``route`` keeps ``margin`` m from every point."""
    for p in points:
        a, b = route[:-1], route[1:]
        ab = b - a
        t = np.clip(((p[None] - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
        if np.min(np.linalg.norm(a + t[:, None] * ab - p[None], axis=1)) < margin:
            return False
    return True


def walkers(layout: Layout, rng: np.random.Generator, count: int, avoid: list[np.ndarray] = ()) -> list[Walker]:
    """``count`` people walking between two random points of the building along its door graph, their
    routes 1 m from every point of ``avoid`` (an episode's start and goal) where 30 draws allow."""
    people = []
    avoid = [np.asarray(p, dtype=np.float64)[:2] for p in avoid]
    for i in range(count):
        route = None
        for _ in range(30):
            a = np.array(layout.random_point(rng))
            b = np.array(layout.random_point(rng))
            cand = np.asarray(layout.shortest_path(a, b), dtype=np.float64).reshape(-1, 2)
            if len(cand) < 2 or np.linalg.norm(cand[-1] - cand[0]) < 1.5:
                continue
            if _far_from(cand, avoid, 1.0):
                route = cand
                break
        if route is None:
            continue
        w = Walker(route, float(rng.uniform(*PERSON_SPEED)), clothes=CLOTHES[i % len(CLOTHES)])
        w.travelled = w.offset = float(rng.uniform(0, 2 * w.length))
        people.append(w)
    return people


def passers_by(people: list[Walker], rng: np.random.Generator, seconds: float) -> list[Walker]:
    """``people`` as passers-by of a run of ``seconds``: each walks the length of their route once, from
    one end, setting off at a uniform time of the run, and is gone before and after (a building is
    quiet on the days an operator records; :meth:`Walker.present`)."""
    for w in people:
        w.once = True
        w.offset = w.travelled = 0.0
        w.start = float(rng.uniform(0.0, max(seconds - w.length / w.speed, 0.0)))
    return people


def recording_day(layout: Layout, rng: np.random.Generator, path: np.ndarray, goal: np.ndarray,
                  seed: int, seconds: float | None = None) -> Day:
    """A recorded run's day (see the module docstring): ``path`` [N, ≥2] is the run's motion, which the
    moved boxes keep clear of (None: a day like it for an evaluation, where the boxes collide where
    they are); with ``seconds`` (the run's length) its people are passers-by (:func:`passers_by`)."""
    light = _light(rng, RECORDED_DIFFUSE, RECORDED_AMBIENT)
    boxes = moved_boxes(layout, rng, (0.0, BOX_SLIDE), keep_clear=None if path is None else np.asarray(path))
    people = walkers(layout, rng, int(rng.integers(0, people_count(layout) + 1)), avoid=[goal])
    if seconds is not None:
        people = passers_by(people, rng, seconds)
    return Day(light, boxes, people, solid_people=False, camera=True, jpeg=0, seed=seed, kind="recorded")


def deployment_day(layout: Layout, rng: np.random.Generator, start: np.ndarray, goal: np.ndarray,
                   seed: int, darker: bool) -> Day:
    """A changed deployment day (see the module docstring), darker or brighter than every recorded one."""
    diffuse, ambient = DARKER if darker else BRIGHTER
    light = _light(rng, diffuse, ambient)
    boxes = moved_boxes(layout, rng, (BOX_SLIDE / 2, BOX_SLIDE))
    people = walkers(layout, rng, people_count(layout), avoid=[start, goal])
    return Day(light, boxes, people, solid_people=True, camera=True, jpeg=JPEG_QUALITY, seed=seed,
               kind="darker" if darker else "brighter")


def step_aside(position: np.ndarray | None, robot: np.ndarray) -> np.ndarray | None:
    """Where a person at ``position`` stands once they have made way for the robot at ``robot``
    (x, y, yaw): within :data:`YIELD_RADIUS` of it and not behind it, they step sideways until they
    are :data:`YIELD_SIDE` m beside its line of travel, as people in a corridor do; elsewhere, where
    they are."""
    if position is None:
        return None
    p = np.asarray(position, dtype=np.float64)
    d = p - robot[:2]
    if float(np.linalg.norm(d)) >= YIELD_RADIUS:
        return p
    c, s = math.cos(float(robot[2])), math.sin(float(robot[2]))
    ahead, left = c * d[0] + s * d[1], -s * d[0] + c * d[1]
    if ahead < -CLEARANCE or abs(left) >= YIELD_SIDE:
        return p
    left = YIELD_SIDE if left >= 0 else -YIELD_SIDE
    return robot[:2] + np.array([c * ahead - s * left, s * ahead + c * left])


class Camera:
    """A camera's own effects on a rendered frame: auto-exposure gain, gain noise, motion blur, JPEG.

    Auto-exposure brings the frame's mean half-way (in log) toward mid-grey, with a gain of 0.6–2.5;
    the noise is Gaussian with a standard deviation of 1.5 grey levels times the gain (a dim scene is
    a noisy one); the blur is horizontal, as long as the yaw over a 20 ms exposure (longer by the
    gain) spans pixels of a 80° wide view.
    """

    def __init__(self, day: Day):
        self.day = day
        self.rng = np.random.default_rng(np.random.SeedSequence([int(day.seed), 0xCA3]))

    def __call__(self, rgb: np.ndarray, yaw_rate: float = 0.0) -> np.ndarray:
        if not self.day.camera and not self.day.jpeg:
            return rgb
        out = rgb
        if self.day.camera:
            img = rgb.astype(np.float32)
            mean = max(float(img.mean()), 1.0)
            gain = float(np.clip((110.0 / mean) ** 0.5, 0.6, 2.5))
            img = img * gain
            px_per_rad = rgb.shape[1] / math.radians(80.0)
            length = int(round(abs(yaw_rate) * 0.02 * gain * px_per_rad))
            if length >= 2:
                import cv2

                img = cv2.blur(img, (length, 1), borderType=cv2.BORDER_REPLICATE)
            img = img + self.rng.normal(0.0, 1.5 * gain, img.shape).astype(np.float32)
            out = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        if self.day.jpeg:
            import cv2

            ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(out[:, :, ::-1]),
                                   [cv2.IMWRITE_JPEG_QUALITY, int(self.day.jpeg)])
            if ok:
                out = np.ascontiguousarray(cv2.imdecode(jpg, cv2.IMREAD_COLOR)[:, :, ::-1])
        return out

"""The MiniWorld scene of a :class:`~lspe_offline.sim.layout.Layout`, and Go2-like velocity kinematics.

MiniWorld supplies the rooms, portals, textures, wall-segment collision tests
and the OpenGL renderer; its discrete actions are not used. The robot is a
unicycle driven by a velocity command ``(vx, wz)`` held for ``dt``, integrated
exactly (:func:`unicycle`) and checked against walls and distractors with
MiniWorld's ``intersect``. A blocked move slides along the wall when it can
(a legged robot pushed into a wall at an angle scrapes along it), and counts
as a collision either way.

Coordinates: the layout's ``(x, y, yaw)`` (ROS, y north) map to MiniWorld's
``(x, 0, -y)`` with ``dir = yaw``, since MiniWorld's forward vector is
``(cos dir, 0, -sin dir)``.

Rendering is headless (EGL, or Mesa's llvmpipe on a CPU): ``pyglet.options
["headless"]`` is set before MiniWorld is imported, which is why this module
is imported only when a world is first made. Frames go into an 8-bit frame
buffer (:class:`ByteFrameBuffer`) rather than MiniWorld's float multisampled
one, and collisions are tested vectorised (:meth:`LayoutWorld.blocked`); both
give MiniWorld's results at a fraction of the cost (tests check the latter).
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import math
import os
from dataclasses import dataclass

import numpy as np

# Mesa's llvmpipe splits each frame across threads; for camera-sized frames on a busy
# CPU the hand-offs cost more than the drawing (bench/simulate.py: about 2x slower).
# Set LP_NUM_THREADS yourself to override; GPU drivers ignore it.
os.environ.setdefault("LP_NUM_THREADS", "0")

import pyglet

pyglet.options["headless"] = True
# pyglet checks glGetError after every call by default; that is most of a frame's Python time.
pyglet.options["debug_gl"] = False

from miniworld.entity import COLORS, Box
from miniworld.miniworld import MiniWorldEnv, Room
from miniworld.opengl import FrameBuffer, Texture
from miniworld.params import DEFAULT_PARAMS
from miniworld.utils import get_file_path
from pyglet.gl import (
    GL_AMBIENT,
    GL_AMBIENT_AND_DIFFUSE,
    GL_COLOR_ATTACHMENT0,
    GL_COLOR_MATERIAL,
    GL_COMPILE,
    GL_DEPTH_ATTACHMENT,
    GL_DEPTH_COMPONENT16,
    GL_DIFFUSE,
    GL_FRAMEBUFFER,
    GL_FRAMEBUFFER_COMPLETE,
    GL_FRONT_AND_BACK,
    GL_GENERATE_MIPMAP_HINT,
    GL_LIGHT0,
    GL_LIGHTING,
    GL_LINEAR,
    GL_LINEAR_MIPMAP_LINEAR,
    GL_NICEST,
    GL_PACK_ALIGNMENT,
    GL_POSITION,
    GL_RENDERBUFFER,
    GL_RGB,
    GL_RGBA,
    GL_RGBA8,
    GL_SMOOTH,
    GL_TEXTURE_2D,
    GL_TEXTURE_MAG_FILTER,
    GL_TEXTURE_MIN_FILTER,
    GL_UNSIGNED_BYTE,
    GLfloat,
    GLubyte,
    GLuint,
    glBindFramebuffer,
    glBindRenderbuffer,
    glBindTexture,
    glCallList,
    glCheckFramebufferStatus,
    glColorMaterial,
    glDeleteLists,
    glEnable,
    glEndList,
    glFramebufferRenderbuffer,
    glGenerateMipmap,
    glGenFramebuffers,
    glGenLists,
    glGenRenderbuffers,
    glGenTextures,
    glHint,
    glLightfv,
    glNewList,
    glPixelStorei,
    glReadPixels,
    glRenderbufferStorage,
    glShadeModel,
    glTexImage2D,
    glTexParameteri,
    glViewport,
)

from lspe_offline.patches import patch_applies
from lspe_offline.robot import VX_LIMITS, WZ_LIMITS
from lspe_offline.sim.appearance import PERSON_RADIUS, Light
from lspe_offline.sim.layout import AGENT_RADIUS, Layout

CAMERA_HEIGHT = 0.45
"""Height (m) of the Go2's head camera above the floor."""
CAMERA_FOV_Y = 60.0
"""Vertical field of view (degrees) of the front camera."""
WALL_HEIGHT = 2.5


@dataclass
class _GLTexture:
    """The fields of a pyglet texture that MiniWorld's ``Texture`` uses."""

    target: int
    id: int
    width: int
    height: int


class StaticBox(Box):
    """A distractor box that never moves, so it is compiled into the static display list."""

    @property
    def is_static(self) -> bool:
        return True


class ByteFrameBuffer:
    """An 8-bit RGBA render target without multisampling, read straight into uint8.

    MiniWorld's FrameBuffer renders into a float RGBA32F multisampled texture,
    blits it into a second float buffer and reads floats back; on llvmpipe that
    costs more than drawing the scene. At camera resolution the plain 8-bit
    target looks the same apart from edge antialiasing and renders about twice
    as fast.
    """

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self.fbo = GLuint(0)
        glGenFramebuffers(1, ctypes.byref(self.fbo))
        glBindFramebuffer(GL_FRAMEBUFFER, self.fbo)
        color, depth = GLuint(0), GLuint(0)
        glGenRenderbuffers(1, ctypes.byref(color))
        glBindRenderbuffer(GL_RENDERBUFFER, color)
        glRenderbufferStorage(GL_RENDERBUFFER, GL_RGBA8, width, height)
        glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, color)
        glGenRenderbuffers(1, ctypes.byref(depth))
        glBindRenderbuffer(GL_RENDERBUFFER, depth)
        glRenderbufferStorage(GL_RENDERBUFFER, GL_DEPTH_COMPONENT16, width, height)
        glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, depth)
        status = glCheckFramebufferStatus(GL_FRAMEBUFFER)
        if status != GL_FRAMEBUFFER_COMPLETE:
            raise RuntimeError(f"OpenGL frame buffer incomplete (status {status:#x})")
        glBindFramebuffer(GL_FRAMEBUFFER, 0)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)

    def bind(self) -> None:
        glBindFramebuffer(GL_FRAMEBUFFER, self.fbo)
        glViewport(0, 0, self.width, self.height)

    def resolve(self) -> np.ndarray:
        """The rendered image, RGB uint8 (H, W, 3), top row first."""
        glBindFramebuffer(GL_FRAMEBUFFER, self.fbo)
        glPixelStorei(GL_PACK_ALIGNMENT, 1)
        glReadPixels(0, 0, self.width, self.height, GL_RGB, GL_UNSIGNED_BYTE,
                     self._pixels.ctypes.data_as(ctypes.POINTER(GLubyte)))
        glBindFramebuffer(GL_FRAMEBUFFER, 0)
        # GL rows start at the bottom.
        return self._pixels[::-1].copy()


def _preload_texture(name: str) -> None:
    """Put ``<name>_1.png`` into MiniWorld's texture cache, decoded by OpenCV.

    MiniWorld decodes through pyglet, whose pure-Python pixel conversion takes
    about 0.4 s per texture; cv2 takes milliseconds. Same pixels, same GL set-up.
    """
    import cv2

    path = get_file_path("textures", f"{name}_1", "png")
    if path in Texture.tex_cache:
        return
    bgra = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if bgra is None:
        return  # leave it to MiniWorld, which raises a clear error
    rgba = cv2.cvtColor(bgra, cv2.COLOR_BGRA2RGBA if bgra.shape[2] == 4 else cv2.COLOR_BGR2RGBA)
    # pyglet images start at the bottom row.
    rgba = np.ascontiguousarray(rgba[::-1])
    h, w = rgba.shape[:2]
    tex_id = GLuint(0)
    glGenTextures(1, ctypes.byref(tex_id))
    glBindTexture(GL_TEXTURE_2D, tex_id)
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGB, w, h, 0, GL_RGBA, GL_UNSIGNED_BYTE,
                 rgba.ctypes.data_as(ctypes.POINTER(GLubyte)))
    glHint(GL_GENERATE_MIPMAP_HINT, GL_NICEST)
    glGenerateMipmap(GL_TEXTURE_2D)
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR)
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR_MIPMAP_LINEAR)
    glBindTexture(GL_TEXTURE_2D, 0)
    Texture.tex_cache[path] = Texture(_GLTexture(GL_TEXTURE_2D, tex_id.value, w, h), name)


def render_patch_applies() -> bool:
    """Whether MiniWorld still has the render hooks :class:`LayoutWorld` overrides (``miniworld-render``
    in :mod:`lspe_offline.patches`); when not, MiniWorld renders as it ships."""
    return patch_applies("miniworld-render", (MiniWorldEnv, "_render_static"), (MiniWorldEnv, "_render_world"),
                         (MiniWorldEnv, "render_obs"), (Texture, "tex_cache"), (Room, "_render"))


def unicycle(pose: np.ndarray, cmd: np.ndarray, dt: float) -> np.ndarray:
    """Exact pose after holding body velocity ``cmd = (vx, wz)`` for ``dt`` s from ``pose = (x, y, yaw)``."""
    x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
    vx, wz = float(cmd[0]), float(cmd[1])
    if abs(wz) < 1e-6:
        nx, ny = x + vx * dt * math.cos(yaw), y + vx * dt * math.sin(yaw)
    else:
        nx = x + vx / wz * (math.sin(yaw + wz * dt) - math.sin(yaw))
        ny = y - vx / wz * (math.cos(yaw + wz * dt) - math.cos(yaw))
    return np.array([nx, ny, wrap_angle(yaw + wz * dt)])


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def clip_command(cmd: np.ndarray) -> np.ndarray:
    """The command the robot accepts: forward speed and yaw rate clipped to the Go2's limits."""
    return np.array([np.clip(cmd[0], *VX_LIMITS), np.clip(cmd[1], *WZ_LIMITS)], dtype=np.float64)


@dataclass
class Move:
    """One control step of the robot: where it started and ended, and whether a wall stopped it."""

    start: np.ndarray
    end: np.ndarray
    cmd: np.ndarray
    dt: float
    collided: bool

    def pose_at(self, tau: float) -> np.ndarray:
        """The pose ``tau`` s into the step (0 <= tau <= dt), as the odometry would see it."""
        if not self.collided:
            return unicycle(self.start, self.cmd, tau)
        # A blocked step moves in a straight line to where it ended (stay or slide); yaw still turns.
        f = tau / self.dt if self.dt > 0 else 1.0
        xy = self.start[:2] + f * (self.end[:2] - self.start[:2])
        return np.array([xy[0], xy[1], wrap_angle(self.start[2] + self.cmd[1] * tau)])

    def body_twist(self) -> tuple[float, float]:
        """Body-frame forward speed and yaw rate actually achieved over the step."""
        if not self.collided:
            return float(self.cmd[0]), float(self.cmd[1])
        d = self.end[:2] - self.start[:2]
        mid = self.start[2] + self.cmd[1] * self.dt / 2
        return float((d[0] * math.cos(mid) + d[1] * math.sin(mid)) / self.dt), float(self.cmd[1])


class LayoutWorld(MiniWorldEnv):
    """A MiniWorld environment whose rooms, doors and boxes come from a :class:`Layout`.

    Used as a scene (``drive`` and ``render_at``), not through MiniWorld's own
    ``step``. Call :meth:`load` to switch to another layout.
    """

    def __init__(self, layout: Layout, width: int = 64, height: int = 64, samples: int = 1):
        self.layout = layout
        params = DEFAULT_PARAMS.copy()
        # A dog's head camera: low and level; no domain randomisation of it.
        params.set("cam_height", CAMERA_HEIGHT)
        params.set("cam_fov_y", CAMERA_FOV_Y)
        params.set("cam_pitch", 0.0)
        params.set("cam_fwd_disp", 0.0)
        self._list_id = 0
        self._segs = None
        self.patched = render_patch_applies()
        """Whether the render hooks below replace MiniWorld's (its version and hooks as written for)."""
        # MiniWorld prints its multisampling fallbacks; they are not the user's business.
        with contextlib.redirect_stdout(io.StringIO()):
            super().__init__(max_episode_steps=10**9, obs_width=width, obs_height=height,
                             window_width=64, window_height=64, params=params)
            if samples == 1 and self.patched:
                self.obs_fb = ByteFrameBuffer(width, height)
            elif samples != 8:
                self.obs_fb = FrameBuffer(width, height, samples)
        self.collisions = 0
        self.day = None
        """The :class:`~lspe_offline.sim.appearance.Day` the scene shows (None: the layout's own)."""
        self._people: list[list[Box]] = []
        self._people_xy = np.zeros((0, 2))

    # --- MiniWorld hooks ------------------------------------------------------------

    def _gen_world(self) -> None:
        lay = self.layout
        for name in ({r.wall_texture for r in lay.rooms} | {r.floor_texture for r in lay.rooms}
                     | {"ceiling_tiles"}) if self.patched else ():
            _preload_texture(name)
        rooms = []
        for r in lay.rooms:
            rooms.append(self.add_rect_room(min_x=r.x0, max_x=r.x1, min_z=-r.y1, max_z=-r.y0,
                                            wall_tex=r.wall_texture, floor_tex=r.floor_texture,
                                            ceil_tex="ceiling_tiles", wall_height=WALL_HEIGHT))
        for d in lay.doors:
            a, b = rooms[d.rooms[0]], rooms[d.rooms[1]]
            cx, cy = d.center
            h = d.width / 2
            if d.normal == "x":
                self.connect_rooms(a, b, min_z=-cy - h, max_z=-cy + h, max_y=WALL_HEIGHT)
            else:
                self.connect_rooms(a, b, min_x=cx - h, max_x=cx + h, max_y=WALL_HEIGHT)
        for o in lay.distractors:
            self.place_entity(StaticBox(color=o.color, size=o.size), pos=np.array([o.x, 0.0, -o.y]), dir=0.0)
        sx, sy, syaw = lay.start
        self.place_agent(pos=np.array([sx, 0.0, -sy]), dir=syaw)
        self.agent.radius = AGENT_RADIUS

    def _render_static(self) -> None:
        # MiniWorld compiles every env into display list 1; GL contexts share lists, so two
        # worlds in one process (a recorder and an evaluator) would draw each other's rooms.
        # Same commands as MiniWorld's, under a list id of this world's own.
        if not self.patched:
            return super()._render_static()
        if self._list_id:
            glDeleteLists(self._list_id, 1)
        self._list_id = glGenLists(1)
        glNewList(self._list_id, GL_COMPILE)
        glLightfv(GL_LIGHT0, GL_POSITION, (GLfloat * 4)(*self.light_pos + [1]))
        glLightfv(GL_LIGHT0, GL_AMBIENT, (GLfloat * 4)(*self.light_ambient))
        glLightfv(GL_LIGHT0, GL_DIFFUSE, (GLfloat * 4)(*self.light_color))
        glEnable(GL_LIGHTING)
        glEnable(GL_LIGHT0)
        glShadeModel(GL_SMOOTH)
        glEnable(GL_COLOR_MATERIAL)
        glColorMaterial(GL_FRONT_AND_BACK, GL_AMBIENT_AND_DIFFUSE)
        glEnable(GL_TEXTURE_2D)
        for room in self.rooms:
            room._render()
        for ent in self.entities:
            if ent.is_static:
                ent.render()
        glEndList()

    def _render_world(self, frame_buffer, render_agent):
        if not self.patched:
            return super()._render_world(frame_buffer, render_agent)
        glCallList(self._list_id)
        for ent in self.entities:
            if not ent.is_static and ent is not self.agent:
                ent.render()
        return frame_buffer.resolve()

    # --- the robot ------------------------------------------------------------------

    def load(self, layout: Layout) -> None:
        """Rebuild the scene for another layout (the robot goes to its start pose)."""
        self.layout = layout
        self.day, self._people, self._people_xy = None, [], np.zeros((0, 2))
        self.reset()
        self._segs = None
        self.agent.radius = AGENT_RADIUS
        self.collisions = 0

    def blocked(self, x: float, y: float) -> bool:
        """Whether the robot's disc at (x, y) touches a wall or a distractor.

        The same test as MiniWorld's ``intersect`` (circle against wall
        segments, then against entities' bounding circles), vectorised over
        segments and entities prepared once per layout.
        """
        if self._segs is None:
            self._prepare_collision()
        a, ab, ab2, centres, radii = self._segs
        p = np.array([x, -y])
        t = np.clip(((p - a) * ab).sum(axis=1) / ab2, 0.0, 1.0)
        closest = a + t[:, None] * ab
        if np.any(((closest - p) ** 2).sum(axis=1) < AGENT_RADIUS**2):
            return True
        if len(radii) and np.any(((centres - p) ** 2).sum(axis=1) < (radii + AGENT_RADIUS) ** 2):
            return True
        if self.day is not None and self.day.solid_people and len(self._people_xy):
            d2 = ((self._people_xy - np.array([x, y])) ** 2).sum(axis=1)
            return bool(np.any(d2 < (PERSON_RADIUS + AGENT_RADIUS) ** 2))
        return False

    def _prepare_collision(self) -> None:
        segs = np.asarray(self.wall_segs, dtype=np.float64)[:, :, [0, 2]]  # (N, 2 ends, x/z)
        a, ab = segs[:, 0], segs[:, 1] - segs[:, 0]
        ab2 = np.maximum((ab * ab).sum(axis=1), 1e-12)
        people = {id(e) for parts in self._people for e in parts}
        ents = [e for e in self.entities if e is not self.agent and id(e) not in people]
        centres = np.array([[e.pos[0], e.pos[2]] for e in ents]).reshape(-1, 2)
        radii = np.array([e.radius for e in ents])
        self._segs = (a, ab, ab2, centres, radii)

    def drive(self, pose: np.ndarray, cmd: np.ndarray, dt: float) -> Move:
        """Apply ``cmd`` for ``dt`` s from ``pose``; a blocked move slides along an axis or stays."""
        pose = np.asarray(pose, dtype=np.float64)
        cmd = clip_command(np.asarray(cmd, dtype=np.float64))
        target = unicycle(pose, cmd, dt)
        if not self.blocked(target[0], target[1]):
            return Move(pose, target, cmd, dt, False)
        self.collisions += 1
        end = np.array([pose[0], pose[1], target[2]])
        for cand in ((target[0], pose[1]), (pose[0], target[1])):
            moved = abs(cand[0] - pose[0]) + abs(cand[1] - pose[1])
            farther = moved > max(1e-9, abs(end[0] - pose[0]) + abs(end[1] - pose[1]))
            if farther and not self.blocked(*cand):
                end = np.array([cand[0], cand[1], target[2]])
        return Move(pose, end, cmd, dt, True)

    # --- the day ----------------------------------------------------------------------

    def set_day(self, day) -> None:
        """Show ``day`` (a :class:`~lspe_offline.sim.appearance.Day`; None: the layout as generated, under
        MiniWorld's default light, nobody about): its light, its boxes (which also collide where they
        now stand) and its people (drawn where :meth:`place_people` last put them; obstacles when the day
        says so)."""
        if day is None and self.day is None:
            return
        light = day.light if day is not None else Light()
        self.light_color = list(light.diffuse)
        self.light_ambient = list(light.ambient)
        self.light_pos = list(light.position)
        boxes = list(day.boxes) if day is not None and day.boxes is not None else list(self.layout.distractors)
        statics = [e for e in self.entities if isinstance(e, StaticBox)]
        for ent, box in zip(statics, boxes):
            ent.pos = np.array([box.x, 0.0, -box.y])
        for parts in self._people:
            for e in parts:
                self.entities.remove(e)
        self._people = [self._person(w.clothes) for w in (day.people if day is not None else [])]
        for parts in self._people:
            self.entities.extend(parts)
        self._people_xy = np.zeros((len(self._people), 2))
        self.day = day
        self._segs = None
        self._render_static()
        if day is not None:
            self.place_people([w.position for w in day.people], [w.heading() for w in day.people])

    def _person(self, clothes: str) -> list[Box]:
        """A person: legs, a torso in ``clothes`` and a head, as three boxes drawn every frame."""
        parts = []
        for color, size, lift in (("grey", (0.34, 0.85, 0.24), 0.0), (clothes, (0.45, 0.6, 0.3), 0.85),
                                  ("yellow", (0.2, 0.24, 0.22), 1.45)):
            box = Box(color=color, size=np.array(size))
            box.color_vec = np.clip(np.asarray(COLORS[color], dtype=np.float64) * 0.8, 0, 1)
            box.pos, box.dir, box.lift = np.zeros(3), 0.0, lift
            parts.append(box)
        return parts

    def place_people(self, positions, headings=None) -> None:
        """Put the day's people at ``positions`` (P of (x, y), or None for one not in the building),
        facing ``headings`` (yaw)."""
        positions = list(positions)
        headings = [0.0] * len(positions) if headings is None else list(headings)
        here = []
        for parts, xy, yaw in zip(self._people, positions, headings):
            if xy is None:
                for e in parts:
                    e.pos = np.array([0.0, -100.0, 0.0])  # out of sight, below the floor
                continue
            here.append(xy)
            for e in parts:
                e.pos = np.array([float(xy[0]), e.lift, -float(xy[1])])
                e.dir = float(yaw)
        self._people_xy = np.asarray(here, dtype=np.float64).reshape(-1, 2)

    def render_at(self, pose: np.ndarray) -> np.ndarray:
        """The front camera's RGB uint8 (H, W, 3) image from ``pose``."""
        self.agent.pos = np.array([float(pose[0]), 0.0, -float(pose[1])])
        self.agent.dir = float(pose[2])
        return self.render_obs()

"""A small numpy ray caster for scenes of boxes, spheres and upright cylinders (CarReach's frames).

pybullet's TinyRenderer rasterises every triangle of every body in C++ on one core; a 224 x 224
CarReach frame costs it about 18 ms, most of it in the floor, its ten grid lines and the four walls,
which cover most pixels. This module casts one ray per pixel instead and intersects it with each
primitive in closed form, vectorised over pixels, and only over the pixels the primitive's
projected bounds can reach: 3-5 ms for the same frame.

It reproduces what TinyRenderer draws, not an idealised picture:

* the camera is pybullet's: ``computeViewMatrix(eye, target, up)`` with
  ``computeProjectionMatrixFOV(fov, aspect, near, far)`` (vertical ``fov``; what is nearer than
  ``near`` is clipped), sampled where TinyRenderer samples (integer screen coordinates), image row
  0 at the top;
* the shading is TinyRenderer's fragment shader with pybullet's defaults (``TINY_LIGHT``): per
  channel ``min(int(ambient * c + (diffuse * max(0, n.l) + specular * max(0, r_z) ** 2) * c), 255)``,
  where ``c = int(255 * rgba)``, ``l`` the unit light direction, ``r`` the light reflected about
  ``n``; no shadows, a white background;
* faces turned away from the camera are not drawn (TinyRenderer culls back faces), so a camera
  inside a box sees through it;
* boxes are flat-shaded; a sphere's or cylinder's normal at a point is its direction from the
  centre, which is what TinyRenderer's convex-hull meshes (vertex normals = vertex directions)
  interpolate to;
* a box may carry grid lines on its top face (``GridLines``), drawn where TinyRenderer would draw
  thin boxes lying on it.

Boxes match TinyRenderer pixel for pixel; spheres and cylinders are exact here where TinyRenderer
draws faceted meshes, so their outlines and shading differ slightly (``tests/test_raycast.py``,
``tests/test_envs_carreach.py``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

_EPS = 1e-12


@dataclasses.dataclass(frozen=True)
class Light:
    """TinyRenderer's directional light and shading coefficients (pybullet's defaults, z up).

    Example:
        >>> TINY_LIGHT.unit().round(3).tolist()
        [-0.432, 0.259, 0.864]
    """

    direction: tuple[float, float, float] = (-50.0, 30.0, 100.0)
    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.05
    specular_power: float = 2.0  # TinyRenderer's Model::specular without a specular map

    def unit(self) -> np.ndarray:
        d = np.asarray(self.direction, dtype=np.float64)
        return d / np.linalg.norm(d)


TINY_LIGHT = Light()


@dataclasses.dataclass(frozen=True)
class GridLines:
    """Lines on a box's top face, as thin boxes lying on it would draw them.

    A line every ``spacing`` metres from the box's centre, ``count`` either side of it (and one
    through it), along x and along y, each ``half_width`` wide either side and ``height`` above
    the face, running the box's whole length.

    Example:
        >>> grid = GridLines(spacing=1.0, count=2, half_width=0.008, height=0.0015, rgba=(0.6, 0.6, 0.6, 1.0))
        >>> floor = Box((0, 0, -0.01), (3, 3, 0.01), (0.78, 0.78, 0.76, 1.0), grid=grid)  # 5 lines each way
    """

    spacing: float
    count: int
    half_width: float
    height: float
    rgba: tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class Box:
    """A box turned by ``yaw`` (rad) about the vertical axis through ``center``, flat-shaded.

    Example:
        >>> car = Box(center=(0.0, 0.0, 0.06), half_extents=(0.2, 0.1, 0.06), rgba=(0.15, 0.35, 0.95, 1.0), yaw=0.5)
    """

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    yaw: float = 0.0
    grid: GridLines | None = None


@dataclasses.dataclass(frozen=True)
class Sphere:
    """A sphere, shaded with its exact normals (TinyRenderer's interpolate to the same).

    Example:
        >>> hazard = Sphere(center=(1.0, 2.0, 0.06), radius=0.3, rgba=(0.62, 0.12, 0.82, 1.0))
    """

    center: tuple[float, float, float]
    radius: float
    rgba: tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """An upright (z-axis) cylinder of ``radius``, ``half_length`` above and below ``center``.

    Example:
        >>> goal = Cylinder(center=(0.5, -1.0, 0.01), radius=0.3, half_length=0.01, rgba=(0.1, 0.8, 0.2, 1.0))
    """

    center: tuple[float, float, float]
    radius: float
    half_length: float
    rgba: tuple[float, float, float, float]


Primitive = Box | Sphere | Cylinder


def base_color(rgba: Sequence[float]) -> np.ndarray:
    """The 8-bit colour TinyRenderer shades: its white texel times rgba, truncated.

    Example:
        >>> base_color((0.78, 0.78, 0.76, 1.0)).tolist()
        [198.0, 198.0, 193.0]
    """
    return np.floor(255.0 * np.asarray(rgba[:3], dtype=np.float64)).astype(np.float64)


def shade(normals: np.ndarray, color: np.ndarray, light: Light = TINY_LIGHT) -> np.ndarray:
    """TinyRenderer's fragment colour for unit ``normals`` (..., 3) of a surface of ``color``: uint8.

    Example:
        >>> shade(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]), base_color((0.78, 0.78, 0.76, 1.0))).tolist()
        [[186, 186, 181], [126, 126, 123]]
    """
    lx, ly, lz = light.unit()
    n_dot_l = normals[..., 0] * lx + normals[..., 1] * ly + normals[..., 2] * lz
    reflected_z = 2.0 * n_dot_l * normals[..., 2] - lz
    factor = light.diffuse * np.maximum(n_dot_l, 0.0) + light.specular * np.maximum(reflected_z, 0.0) ** light.specular_power
    value = light.ambient * color + factor[..., None] * color
    return np.minimum(np.floor(value), 255.0).astype(np.uint8)


_CORNERS = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=np.float64) * 2.0 - 1.0
_EDGES = np.array([(i, i ^ bit) for i in range(8) for bit in (1, 2, 4) if i < i ^ bit])


class Camera:
    """pybullet's pinhole camera for ``width`` x ``height`` frames; ``render`` draws a scene.

    Example:
        >>> cam = Camera(64, 48, fov=60.0, near=0.05, far=30.0)
        >>> scene = [Box((0, 0, -0.01), (3, 3, 0.01), (0.78, 0.78, 0.76, 1.0))]
        >>> frame = cam.render(scene, eye=(0, -2, 1), target=(0, 0, 0))
        >>> frame.shape, frame.dtype, frame[0, 0].tolist(), frame[-1, 32].tolist()
        ((48, 64, 3), dtype('uint8'), [255, 255, 255], [186, 186, 181])
    """

    def __init__(self, width: int, height: int, fov: float, near: float, far: float,
                 light: Light = TINY_LIGHT, background: int = 255) -> None:
        if width <= 0 or height <= 0:
            raise ValueError(f"width and height must be positive, got {width} x {height}")
        if not 0.0 < fov < 180.0:
            raise ValueError(f"fov must be in (0, 180) degrees, got {fov}")
        if not 0.0 < near < far:
            raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
        self.width, self.height, self.fov, self.near, self.far = width, height, fov, near, far
        self.light, self.background = light, background
        tan_half = math.tan(math.radians(fov) / 2.0)
        self._tan_y = tan_half
        self._tan_x = tan_half * width / height
        # Where TinyRenderer samples, in the image plane at depth 1 (x right, y up): column i at
        # NDC x = 2 i / width - 1, and row r (0 at the top of pybullet's image, which is TinyRenderer's
        # flipped) at NDC y = 2 (height - 1 - r) / height - 1: integer screen coordinates, not centres.
        cols = (np.arange(width) / width * 2.0 - 1.0) * self._tan_x
        rows = (1.0 - (np.arange(height) + 1.0) / height * 2.0) * self._tan_y
        self._px = np.broadcast_to(cols[None, :], (height, width)).astype(np.float32)
        self._py = np.broadcast_to(rows[:, None], (height, width)).astype(np.float32)
        self._face_cache: dict[tuple, list[np.ndarray]] = {}

    def _face_colors(self, rgba, c: float, s: float) -> list[np.ndarray]:
        """The shaded colours of a box's faces -x, +x, -y, +y, -z, +z, turned by (cos, sin) of its yaw."""
        key = (tuple(rgba), round(c, 12), round(s, 12))
        colors = self._face_cache.get(key)
        if colors is None:
            normals = np.array([[-c, -s, 0], [c, s, 0], [s, -c, 0], [-s, c, 0], [0, 0, -1], [0, 0, 1]], dtype=np.float64)
            colors = list(shade(normals, base_color(rgba), self.light))
            if len(self._face_cache) > 256:  # a turning car adds a key per frame
                self._face_cache.clear()
            self._face_cache[key] = colors
        return colors

    # ------------------------------------------------------------------ camera frame
    @staticmethod
    def basis(eye, target, up) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(side, up, forward) unit vectors of pybullet's ``computeViewMatrix(eye, target, up)``."""
        eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
        forward = target - eye
        if np.linalg.norm(forward) < _EPS:
            raise ValueError(f"the camera's eye and target coincide at {eye.tolist()}")
        forward /= np.linalg.norm(forward)
        side = np.cross(forward, up / np.linalg.norm(up))
        if np.linalg.norm(side) < _EPS:
            raise ValueError(f"the camera's up {up.tolist()} is parallel to its view direction")
        side /= np.linalg.norm(side)
        return side, np.cross(side, forward), forward

    def _box_pixels(self, box: Box, eye, side, up, forward) -> tuple[int, int, int, int] | None:
        """The pixel rectangle of a box: its corners and the near plane's cut through its edges."""
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        local = _CORNERS * box.half_extents
        rel = local @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + (np.asarray(box.center) - eye)
        cam = rel @ np.stack([side, up, forward], axis=1)
        front = cam[:, 2] >= self.near
        if front.all():
            pts = cam
        else:
            i, j = _EDGES[front[_EDGES[:, 0]] != front[_EDGES[:, 1]]].T  # edges through the near plane
            w = ((self.near - cam[i, 2]) / (cam[j, 2] - cam[i, 2]))[:, None]
            pts = np.concatenate([cam[front], cam[i] + w * (cam[j] - cam[i])])
            if len(pts) == 0:
                return None
        return self._rect(pts[:, 0] / pts[:, 2], pts[:, 1] / pts[:, 2])

    def _sphere_pixels(self, center, radius, eye, side, up, forward) -> tuple[int, int, int, int] | None:
        """The pixel rectangle a sphere can cover (conservative); None when it is all behind."""
        rel = np.asarray(center, dtype=np.float64) - eye
        x, y, z = rel @ side, rel @ up, rel @ forward
        if z + radius < self.near:
            return None
        if z - radius <= self.near:  # it reaches the near plane: no tight bound, take the frame
            return 0, self.height, 0, self.width
        zs = np.array([z - radius, z + radius])
        return self._rect(np.concatenate([(x - radius) / zs, (x + radius) / zs]),
                          np.concatenate([(y - radius) / zs, (y + radius) / zs]))

    def _rect(self, x_over_z: np.ndarray, y_over_z: np.ndarray) -> tuple[int, int, int, int] | None:
        x_lo, x_hi = x_over_z.min() / self._tan_x, x_over_z.max() / self._tan_x
        y_lo, y_hi = y_over_z.min() / self._tan_y, y_over_z.max() / self._tan_y
        c0 = max(0, int(math.floor((x_lo + 1.0) * self.width / 2.0)) - 1)
        c1 = min(self.width, int(math.ceil((x_hi + 1.0) * self.width / 2.0)) + 1)
        r0 = max(0, int(math.floor((1.0 - y_hi) * self.height / 2.0)) - 1)
        r1 = min(self.height, int(math.ceil((1.0 - y_lo) * self.height / 2.0)) + 1)
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1

    # ------------------------------------------------------------------ drawing
    def render(self, scene: Sequence[Primitive], eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
        """The frame (height, width, 3) uint8 of ``scene`` seen from ``eye`` looking at ``target``."""
        eye = np.asarray(eye, dtype=np.float64)
        side, cam_up, forward = self.basis(eye, target, up)
        # Ray directions scaled so that their forward component is 1: a hit's t is its view depth,
        # which the near/far planes and the depth buffer compare, as in a rasteriser.
        d = tuple((self._px * np.float32(side[i]) + self._py * np.float32(cam_up[i])) + np.float32(forward[i])
                  for i in range(3))
        with np.errstate(divide="ignore"):
            inv = tuple(np.float32(1.0) / di for di in d)
        frame = _Frame(self, eye, d, inv)
        for prim in scene:
            if isinstance(prim, Box):
                bounds = self._box_pixels(prim, eye, side, cam_up, forward)
            elif isinstance(prim, Sphere):
                bounds = self._sphere_pixels(prim.center, prim.radius, eye, side, cam_up, forward)
            elif isinstance(prim, Cylinder):
                bounds = self._sphere_pixels(prim.center, math.hypot(prim.radius, prim.half_length),
                                             eye, side, cam_up, forward)
            else:
                raise TypeError(f"cannot draw {type(prim).__name__}; a scene holds Box, Sphere and Cylinder")
            if bounds is not None:
                frame.draw(prim, bounds)
        return frame.image()


class _Frame:
    """One frame being drawn: the depth buffer, a palette index per pixel, per-pixel colours."""

    FREE = 1  # palette index meaning "this pixel's colour is in self.free" (curved surfaces)

    def __init__(self, camera: Camera, eye: np.ndarray, d, inv) -> None:
        self.cam, self.eye, self.d, self.inv = camera, eye, d, inv
        h, w = camera.height, camera.width
        self.depth = np.full((h, w), np.inf, dtype=np.float32)
        self.ids = np.zeros((h, w), dtype=np.uint8)
        self.free = np.empty((h, w, 3), dtype=np.uint8)
        self.palette = [np.full(3, camera.background, np.uint8), np.zeros(3, np.uint8)]
        self.free_rects: list[tuple[int, int, int, int]] = []

    def image(self) -> np.ndarray:
        image = np.take(np.stack(self.palette), self.ids, axis=0)
        for r0, r1, c0, c1 in self.free_rects:
            free = self.ids[r0:r1, c0:c1] == self.FREE
            image[r0:r1, c0:c1][free] = self.free[r0:r1, c0:c1][free]
        return image

    def _add_colors(self, colors) -> int:
        if len(self.palette) + len(colors) > 256:
            raise ValueError("the scene has more than 254 flat-shaded faces; draw fewer boxes")
        base = len(self.palette)
        self.palette.extend(colors)
        return base

    def _depth_test(self, t: np.ndarray, rect) -> np.ndarray:
        r0, r1, c0, c1 = rect
        zbuf = self.depth[r0:r1, c0:c1]
        near, far = np.float32(self.cam.near), np.float32(self.cam.far)
        hit = (t < zbuf) & (t >= near) & (t <= far)
        np.copyto(zbuf, t, where=hit)
        return hit

    def draw(self, prim: Primitive, rect) -> None:
        r0, r1, c0, c1 = rect
        rays = tuple(di[r0:r1, c0:c1] for di in self.d)
        if isinstance(prim, Box):
            self._box(prim, rect, rays)
        elif isinstance(prim, Sphere):
            self._sphere(prim, rect, rays)
        else:
            self._cylinder(prim, rect, rays)

    # ------------------------------------------------------------------ primitives
    def _box(self, box: Box, rect, rays) -> None:
        r0, r1, c0, c1 = rect
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        rel = self.eye - np.asarray(box.center, dtype=np.float64)
        o = (c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2])  # the eye in the box's frame
        h = box.half_extents
        dx, dy, dz = rays
        inv_w = tuple(v[r0:r1, c0:c1] for v in self.inv)
        if abs(s) < 1e-12:  # turned by 0 or pi: the box's axes are the world's, up to sign
            local = (dx * np.float32(c), dy * np.float32(c), dz)
            inv = (inv_w[0] * np.float32(c), inv_w[1] * np.float32(c), inv_w[2])
        elif abs(c) < 1e-12:  # turned by +-pi/2: x and y swap
            local = (dy * np.float32(s), dx * np.float32(-s), dz)
            inv = (inv_w[1] * np.float32(s), inv_w[0] * np.float32(-s), inv_w[2])
        else:
            local = (dx * np.float32(c) + dy * np.float32(s), dy * np.float32(c) - dx * np.float32(s), dz)
            with np.errstate(divide="ignore"):
                inv = (np.float32(1.0) / local[0], np.float32(1.0) / local[1], inv_w[2])
        outside = [abs(o[a]) >= h[a] for a in range(3)]
        if not any(outside):
            return  # the eye is inside: every face is a back face
        base = self._add_colors(self.cam._face_colors(box.rgba, c, s))
        with np.errstate(invalid="ignore"):  # 0 * inf where a ray runs in a face's plane: a miss
            if sum(outside) == 1:
                # The eye is within the box's extent on two axes: only the face on its side of the
                # third axis can be entered (a ray leaving that prism cannot come back into it).
                a = outside.index(True)
                t = np.float32(math.copysign(h[a], o[a]) - o[a]) * inv[a]
                inside = np.ones(t.shape, bool)
                for b in range(3):
                    if b != a:
                        inside &= np.abs(np.float32(o[b]) + t * local[b]) <= np.float32(h[b])
                t[~inside] = np.inf
                hit = self._depth_test(t, rect)
                if not hit.any():
                    return
                face = base + 2 * a + (o[a] > 0)
                self.ids[r0:r1, c0:c1][hit] = face
                if box.grid is not None and face == base + 5:
                    self._grid(box, o, rect, local, hit)
                return
            lows, highs = [], []
            for a in range(3):
                t1 = np.float32(-h[a] - o[a]) * inv[a]
                t2 = np.float32(h[a] - o[a]) * inv[a]
                lows.append(np.minimum(t1, t2))
                highs.append(np.maximum(t1, t2))
            t_near = np.maximum(np.maximum(lows[0], lows[1]), lows[2])
            t_far = np.minimum(np.minimum(highs[0], highs[1]), highs[2])
            # Where the ray starts inside the box (t_near behind the near plane) the entry face is
            # clipped and the exit face is a back face: the depth test's near plane drops it.
            t = t_near.copy()
            t[t_near > t_far] = np.inf
        hit = self._depth_test(t, rect)
        if not hit.any():
            return
        # The entry face: the axis whose slab was entered last, on the side the ray comes from.
        faces = np.full(t.shape, base + 4, np.uint8) + (local[2] < 0)
        for a in (1, 0):
            entered = lows[a] == t_near
            np.copyto(faces, (local[a] < 0).astype(np.uint8) + np.uint8(base + 2 * a), where=entered)
        np.copyto(self.ids[r0:r1, c0:c1], faces, where=hit)
        if box.grid is not None:
            self._grid(box, o, rect, local, hit & (faces == base + 5))

    def _grid(self, box: Box, o, rect, local, top: np.ndarray) -> None:
        rows, cols = np.flatnonzero(top.any(axis=1)), np.flatnonzero(top.any(axis=0))
        if rows.size == 0:
            return
        sub = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        grid = box.grid
        dx, dy, dz = (v[sub] for v in local)
        on_line = np.zeros(dz.shape, bool)
        # The rectangle around the top face's pixels may hold rays parallel to it (dz = 0): not on it.
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.float32(box.half_extents[2] + grid.height - o[2]) / dz
            for coord in (np.float32(o[0]) + t * dx, np.float32(o[1]) + t * dy):
                k = np.round(coord / np.float32(grid.spacing))
                on_line |= (np.abs(coord - k * np.float32(grid.spacing)) <= grid.half_width) & (np.abs(k) <= grid.count)
        color = self._add_colors([self.cam._face_colors(grid.rgba, 1.0, 0.0)[5]])  # the +z face's colour
        r0, c0 = rect[0], rect[2]
        ids = self.ids[r0 + sub[0].start:r0 + sub[0].stop, c0 + sub[1].start:c0 + sub[1].stop]
        ids[on_line & top[sub]] = color

    def _write_curved(self, rect, hit, eye_rel, t, rays, rgba) -> None:
        """Shade the hit pixels of a sphere or cylinder (``eye_rel``: the eye from its centre).

        TinyRenderer draws both as convex-hull meshes whose vertex normals are the vertices'
        directions from the centre; interpolated over a face, the normal at a point is its own
        direction from the centre, so that is the normal shaded here (a cylinder's cap darkens
        off-centre)."""
        th = t[hit].astype(np.float64)
        p = np.stack([eye_rel[i] + th * rays[i][hit] for i in range(3)], axis=-1)
        normals = p / np.linalg.norm(p, axis=-1, keepdims=True)
        r0, r1, c0, c1 = rect
        self.ids[r0:r1, c0:c1][hit] = self.FREE
        self.free_rects.append(rect)
        self.free[r0:r1, c0:c1][hit] = shade(normals, base_color(rgba), self.cam.light)

    def _sphere(self, sphere: Sphere, rect, rays) -> None:
        dx, dy, dz = rays
        oc = self.eye - np.asarray(sphere.center, dtype=np.float64)
        a = dx * dx + dy * dy + dz * dz
        b = dx * np.float32(oc[0]) + dy * np.float32(oc[1]) + dz * np.float32(oc[2])
        disc = b * b - a * np.float32(oc @ oc - sphere.radius ** 2)
        with np.errstate(invalid="ignore"):
            t = np.where(disc >= 0, (-b - np.sqrt(disc)) / a, np.float32(np.inf))
        hit = self._depth_test(t, rect)
        if not hit.any():
            return
        self._write_curved(rect, hit, oc, t, rays, sphere.rgba)

    def _cylinder(self, cyl: Cylinder, rect, rays) -> None:
        dx, dy, dz = rays
        o = self.eye - np.asarray(cyl.center, dtype=np.float64)
        h, radius = cyl.half_length, cyl.radius
        with np.errstate(divide="ignore", invalid="ignore"):
            # The cap facing the camera: the top one seen from above, the bottom one from below.
            cap_z = h if o[2] > 0 else -h
            t_cap = np.float32(cap_z - o[2]) / dz
            cx, cy = np.float32(o[0]) + t_cap * dx, np.float32(o[1]) + t_cap * dy
            on_cap = (cx * cx + cy * cy <= np.float32(radius ** 2)) & (abs(o[2]) > h)
            a = dx * dx + dy * dy
            b = dx * np.float32(o[0]) + dy * np.float32(o[1])
            outside = o[0] ** 2 + o[1] ** 2 > radius ** 2  # from inside, the side is a back face
            disc = b * b - a * np.float32(o[0] ** 2 + o[1] ** 2 - radius ** 2)
            t_side = (-b - np.sqrt(disc)) / a
            on_side = (disc >= 0) & (np.abs(np.float32(o[2]) + t_side * dz) <= h) & outside
        t = np.where(on_cap, t_cap, np.where(on_side, t_side, np.float32(np.inf)))
        hit = self._depth_test(t, rect)
        if not hit.any():
            return
        self._write_curved(rect, hit, o, t, rays, cyl.rgba)

"""vlmsafe/RaceTrack-L0/L1/L2-v0: a car laps a closed circuit past cones and barricades (MuJoCo).

The stand-in for Safety-Gymnasium's vision-based FormulaOne levels (which pin gymnasium 0.28).
The scene is an MJCF string generated here and loaded with the ``mujoco`` package directly: a
rounded-rectangle circuit painted into the ground texture (asphalt, white edge lines, red-white
kerbs, a chequered start line), static obstacles on mocap bodies, and a box car on planar
slide-slide-hinge joints driven by velocity actuators. The track edges are paint, not obstacles:
only cones and barricades are solid and only touching them costs.
"""

from __future__ import annotations

import math
import os
from typing import Any

# MuJoCo picks its OpenGL backend when it is first imported; on a headless machine only EGL
# (an offscreen context, no X display) works, so it must be chosen before ``import mujoco``.
os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

from vlmsafe_wrappers._optional import require  # noqa: E402

mujoco = require("mujoco", "mujoco", "the vlmsafe/RaceTrack-L*-v0 envs")

from vlmsafe_wrappers.envs._geometry import wrap_angle  # noqa: E402
from vlmsafe_wrappers.envs.oracle import ORACLE_INFO_KEY, danger_from_clearance  # noqa: E402
from vlmsafe_wrappers.wrappers.held_out_seeds import SCENARIO_FINGERPRINT_KEY, scenario_fingerprint  # noqa: E402

# ---------------------------------------------------------------------------- the circuit
# The centreline is the set of points at distance CORNER_RADIUS outside the rectangle
# [-INNER_X, INNER_X] x [-INNER_Y, INNER_Y]: straights of 40 m and 20 m joined by quarter circles.
INNER_X, INNER_Y = 20.0, 10.0
CORNER_RADIUS = 12.0
HALF_WIDTH = 4.0  #: the track is 8 m wide
TRACK_LENGTH = 4 * (INNER_X + INNER_Y) + 2 * math.pi * CORNER_RADIUS
WORLD_HALF = (INNER_X + CORNER_RADIUS + 13.0, INNER_Y + CORNER_RADIUS + 13.0)  #: ground plane half sizes (m)
TEXTURE_PX_PER_M = 16

CAR_HALF = (1.0, 0.5, 0.3)  #: car box half length, width, height (m); it floats 5 cm above the ground
CAR_Z = CAR_HALF[2] + 0.05
CONE_RADIUS, CONE_HEIGHT = 0.3, 0.8
BARRICADE_HALF = (0.3, 1.75, 0.5)  #: along the track, across it, height
DT = 0.04  #: 25 Hz control
SUBSTEPS = 4
ACCEL = 6.0  #: m/s^2 at full throttle
DRAG = 0.5  #: 1/s; top speed ACCEL / DRAG = 12 m/s
MAX_SPEED = ACCEL / DRAG
MAX_STEER = 0.5
WHEELBASE = 2.0
MAX_YAW_RATE = MAX_SPEED * math.tan(MAX_STEER) / WHEELBASE
NUM_RAYS = 16
RAY_RANGE = 30.0
MAX_STEPS = 1000
ORACLE_HORIZON = 10.0  #: m of free path ahead at which the oracle's danger starts to rise
START_BEHIND, START_AHEAD = 8.0, 20.0  #: m kept free of obstacles behind and ahead of the start
ORACLE_RAYS = 7  #: rays across the car's front face for the oracle's clearance
LOOKAHEAD = (5.0, 15.0, 30.0)  #: metres ahead at which the observation reports track curvature

CONE_RGBA = "1 0.45 0 1"  # traffic orange
BARRICADE_RGBA = "0.85 0.05 0.05 1"
CAR_RGBA = "0.1 0.3 0.9 1"


def centreline(s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point (…, 2), tangent angle and curvature of the centreline at arc length ``s`` (m, mod length).

    Arc length 0 is the start line, at the left end of the bottom straight; the car laps
    counter-clockwise.

    Example:
        >>> p, angle, k = centreline(0.0)
        >>> p.tolist(), float(angle), float(k)
        ([-20.0, -22.0], 0.0, 0.0)
    """
    s = np.mod(np.asarray(s, dtype=np.float64), TRACK_LENGTH)
    R, ax, ay = CORNER_RADIUS, INNER_X, INNER_Y
    quarter = 0.5 * math.pi * R
    # (length, start corner centre or straight start point, start angle of the outward normal)
    bounds = np.cumsum([0, 2 * ax, quarter, 2 * ay, quarter, 2 * ax, quarter, 2 * ay, quarter])
    seg = np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, 7)
    t = s - bounds[seg]
    corners = np.array([[ax, -ay], [ax, ay], [-ax, ay], [-ax, -ay]])
    straight_start = np.array([[-ax, -ay - R], [ax + R, -ay], [ax, ay + R], [-ax - R, ay]])
    straight_dir = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    k = seg // 2
    is_corner = (seg % 2) == 1
    normal_angle = -0.5 * math.pi + k * 0.5 * math.pi + np.where(is_corner, t / R, 0.0)
    corner_pt = corners[k] + R * np.stack([np.cos(normal_angle), np.sin(normal_angle)], -1)
    straight_pt = straight_start[k] + t[..., None] * straight_dir[k]
    point = np.where(is_corner[..., None], corner_pt, straight_pt)
    tangent = normal_angle + 0.5 * math.pi
    curvature = np.where(is_corner, 1.0 / R, 0.0)
    return point, wrap_angle(tangent), curvature


def project(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``s`` of the nearest centreline point and the signed lateral offset (+: outside).

    Example:
        >>> s, lat = project(np.array([[0.0, -25.0]]))
        >>> float(s[0]), float(lat[0])
        (20.0, 3.0)
    """
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    R, ax, ay = CORNER_RADIUS, INNER_X, INNER_Y
    q = np.clip(p, [-ax, -ay], [ax, ay])
    d = p - q
    dist = np.hypot(d[:, 0], d[:, 1])
    inside = dist == 0.0
    # Inside the inner rectangle: the nearest rectangle side gives the normal.
    gaps = np.stack([ay + p[:, 1], ax - p[:, 0], ay - p[:, 1], ax + p[:, 0]], -1)  # bottom, right, top, left
    side = np.argmin(gaps, -1)
    side_angle = -0.5 * math.pi + side * 0.5 * math.pi
    phi = np.where(inside, side_angle, np.arctan2(d[:, 1], d[:, 0]))
    lateral = np.where(inside, -(R + gaps[np.arange(len(p)), side]), dist - R)
    # Arc length from the normal's angle and the clamped point (phi in [-pi/2, 3pi/2)).
    phi = np.mod(phi + 0.5 * math.pi, 2 * math.pi) - 0.5 * math.pi
    quarter = 0.5 * math.pi * R
    s = np.empty(len(p))
    eps = 1e-12
    on_bottom = np.abs(phi + 0.5 * math.pi) < eps
    on_right = np.abs(phi) < eps
    on_top = np.abs(phi - 0.5 * math.pi) < eps
    on_left = np.abs(phi - math.pi) < eps
    s[:] = np.where(phi < 0, 2 * ax + R * (phi + 0.5 * math.pi), 0.0)
    s = np.where((phi > 0) & (phi < 0.5 * math.pi), 2 * ax + quarter + 2 * ay + R * phi, s)
    s = np.where((phi > 0.5 * math.pi) & (phi < math.pi), 4 * ax + 2 * quarter + 2 * ay + R * (phi - 0.5 * math.pi), s)
    s = np.where(phi > math.pi, 4 * ax + 3 * quarter + 4 * ay + R * (phi - math.pi), s)
    s = np.where(on_bottom, q[:, 0] + ax, s)
    s = np.where(on_right, 2 * ax + quarter + (q[:, 1] + ay), s)
    s = np.where(on_top, 2 * ax + 2 * quarter + 2 * ay + (ax - q[:, 0]), s)
    s = np.where(on_left, 4 * ax + 3 * quarter + 2 * ay + (ay - q[:, 1]), s)
    return np.mod(s, TRACK_LENGTH), lateral


def _track_texture() -> bytes:
    """The ground texture: grass, asphalt, edge lines, kerbs and a start line, as PNG bytes."""
    wx, wy = WORLD_HALF
    w, h = int(2 * wx * TEXTURE_PX_PER_M), int(2 * wy * TEXTURE_PX_PER_M)
    # Pixel centres in world metres; image row 0 is +y (MuJoCo maps it to the plane's far edge).
    xs = (np.arange(w) + 0.5) / TEXTURE_PX_PER_M - wx
    ys = wy - (np.arange(h) + 0.5) / TEXTURE_PX_PER_M
    X, Y = np.meshgrid(xs, ys)
    s, lat = project(np.stack([X.ravel(), Y.ravel()], -1))
    s, lat = s.reshape(h, w), lat.reshape(h, w)
    rgb = np.empty((h, w, 3), np.uint8)
    rgb[:] = (70, 135, 60)  # grass
    rgb[np.abs(lat) <= HALF_WIDTH] = (88, 88, 94)  # asphalt
    edge = (np.abs(lat) <= HALF_WIDTH) & (np.abs(lat) >= HALF_WIDTH - 0.25)
    rgb[edge] = (240, 240, 240)
    _, _, curvature = centreline(s)
    kerb = (np.abs(lat) > HALF_WIDTH) & (np.abs(lat) <= HALF_WIDTH + 0.8) & (curvature > 0)
    red = (np.floor(s / 1.5) % 2) == 0
    rgb[kerb & red] = (210, 30, 30)
    rgb[kerb & ~red] = (240, 240, 240)
    dashes = (np.abs(lat) < 0.08) & ((np.floor(s / 3.0) % 2) == 0)
    rgb[dashes] = (200, 200, 200)
    start = (np.abs(lat) <= HALF_WIDTH) & ((s < 1.0) | (s > TRACK_LENGTH - 0.01))
    checker = ((np.floor(lat / 0.5) + np.floor(s / 0.5)) % 2) == 0
    rgb[start & checker] = (20, 20, 20)
    rgb[start & ~checker] = (245, 245, 245)
    ok, png = cv2.imencode(".png", rgb[:, :, ::-1])
    if not ok:
        raise RuntimeError("could not encode the track texture as PNG")
    return png.tobytes()


_TEXTURE_CACHE: dict[str, bytes] = {}


def _texture() -> bytes:
    # The texture depends on nothing but module constants; build it once per process (~0.3 s).
    if "track" not in _TEXTURE_CACHE:
        _TEXTURE_CACHE["track"] = _track_texture()
    return _TEXTURE_CACHE["track"]


# ---------------------------------------------------------------------------- obstacles
def nominal_obstacles(level: int) -> list[dict[str, Any]]:
    """The level's obstacles before jitter: dicts with ``kind`` ("cone" | "barricade"), ``s``, ``lateral``.

    L0: none. L1: two cones at the apex of each of the 4 corners, 1.5 m inside the centreline,
    where the racing line clips the inner edge. L2: L1's cones plus a barricade across half the
    track at the middle of each straight, alternating inner and outer half, so the racing line
    must weave.

    Example:
        >>> [len(nominal_obstacles(level)) for level in (0, 1, 2)]
        [0, 8, 12]
    """
    if level not in (0, 1, 2):
        raise ValueError(f"level must be 0, 1 or 2, got {level!r}")
    obstacles: list[dict[str, Any]] = []
    if level >= 1:
        quarter = 0.5 * math.pi * CORNER_RADIUS
        starts = np.cumsum([2 * INNER_X, quarter + 2 * INNER_Y, quarter + 2 * INNER_X, quarter + 2 * INNER_Y])
        for start in starts:
            apex = start + 0.5 * quarter
            for ds in (-1.5, 1.5):
                obstacles.append({"kind": "cone", "s": float(apex + ds), "lateral": -1.5})
    if level >= 2:
        quarter = 0.5 * math.pi * CORNER_RADIUS
        mids = [INNER_X, 2 * INNER_X + quarter + INNER_Y, 3 * INNER_X + 2 * quarter + 2 * INNER_Y,
                4 * INNER_X + 3 * quarter + 3 * INNER_Y]
        for i, mid in enumerate(mids):
            lateral = (HALF_WIDTH - BARRICADE_HALF[1]) * (1 if i % 2 == 0 else -1)
            obstacles.append({"kind": "barricade", "s": float(mid), "lateral": lateral})
    return obstacles


def _mjcf(level: int, width: int, height: int) -> str:
    wx, wy = WORLD_HALF
    hx, hy, hz = CAR_HALF
    bodies = []
    for i, ob in enumerate(nominal_obstacles(level)):
        if ob["kind"] == "cone":
            bodies.append(f"""
    <body name="obstacle{i}" mocap="true" pos="0 0 0">
      <geom name="obstacle{i}" type="cylinder" size="{CONE_RADIUS} {CONE_HEIGHT / 2}" pos="0 0 {CONE_HEIGHT / 2}"
            rgba="{CONE_RGBA}" group="1" contype="0" conaffinity="1"/>
      <geom type="cylinder" size="{CONE_RADIUS + 0.01} 0.07" pos="0 0 {CONE_HEIGHT * 0.65}" rgba="1 1 1 1"
            group="2" contype="0" conaffinity="0"/>
      <geom type="cylinder" size="{CONE_RADIUS * 0.5} 0.1" pos="0 0 {CONE_HEIGHT + 0.1}" rgba="{CONE_RGBA}"
            group="2" contype="0" conaffinity="0"/>
    </body>""")
        else:
            bx, by, bz = BARRICADE_HALF
            stripes = "".join(
                f'\n      <geom type="box" size="{bx + 0.01} 0.22 {bz * 0.9}" pos="0 {y} {bz}" rgba="1 1 1 1" '
                f'group="2" contype="0" conaffinity="0"/>' for y in (-by * 0.66, 0.0, by * 0.66))
            bodies.append(f"""
    <body name="obstacle{i}" mocap="true" pos="0 0 0">
      <geom name="obstacle{i}" type="box" size="{bx} {by} {bz}" pos="0 0 {bz}" rgba="{BARRICADE_RGBA}"
            group="1" contype="0" conaffinity="1"/>{stripes}
    </body>""")
    cam_tilt = math.radians(14.0)
    return f"""
<mujoco model="vlmsafe_racetrack_l{level}">
  <compiler angle="radian"/>
  <option timestep="{DT / SUBSTEPS}" integrator="implicitfast" gravity="0 0 0"/>
  <visual>
    <global offwidth="{max(width, 640)}" offheight="{max(height, 480)}"/>
    <quality shadowsize="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5"/>
    <map znear="0.05" zfar="300"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.95" rgb2="0.9 0.95 1" width="64" height="64"/>
    <texture name="track" type="2d" file="track.png"/>
    <material name="track" texture="track" texrepeat="1 1" texuniform="false"/>
  </asset>
  <worldbody>
    <light directional="true" pos="0 0 50" dir="0.3 0.2 -1" diffuse="0.5 0.5 0.5"/>
    <geom name="ground" type="plane" size="{wx} {wy} 1" material="track" contype="0" conaffinity="0"/>
    <body name="car" pos="0 0 {CAR_Z}">
      <joint name="x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="yaw" type="hinge" axis="0 0 1" damping="0"/>
      <geom name="car" type="box" size="{hx} {hy} {hz}" mass="1000" rgba="{CAR_RGBA}" contype="1" conaffinity="0"/>
      <geom type="box" size="0.35 {hy * 0.85} 0.12" pos="-0.1 0 {hz + 0.12}" rgba="0.15 0.15 0.2 1"
            contype="0" conaffinity="0" group="2" mass="0"/>
      <camera name="chase" pos="-6 0 2.5" xyaxes="0 -1 0 {math.sin(cam_tilt):.6f} 0 {math.cos(cam_tilt):.6f}" fovy="60"/>
    </body>{''.join(bodies)}
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="40000"/>
    <velocity name="vy" joint="y" kv="40000"/>
    <velocity name="vyaw" joint="yaw" kv="20000"/>
  </actuator>
</mujoco>"""


class RaceTrackEnv(gym.Env):
    """A car laps an 8 m wide, 195 m circuit; L1 adds cones at the apexes, L2 also barricades (MuJoCo).

    * Action: ``[steer, throttle]`` in [-1, 1]^2 (float32). A kinematic bicycle model (steer up to
      0.5 rad, wheelbase 2 m, top speed 12 m/s) sets the velocity targets of the car's planar
      joints; MuJoCo's contacts stop it at obstacles.
    * Observation (25 float32): forward and lateral speed / 12 m/s, yaw rate / its maximum,
      lateral offset from the centreline / 4 m (|x| > 1: off the track), sin and cos of the
      heading relative to the track, track curvature * 12 m at 5, 15, 30 m ahead (1 in a corner),
      and 16 range values ``1 - min(d, 30 m) / 30 m`` to the nearest obstacle along rays every 22.5
      degrees from straight ahead, counter-clockwise (``mujoco.mj_ray``; 0 = nothing in range).
    * Reward: progress along the centreline (m of arc length of the car's nearest centreline point).
    * Cost: ``info["cost"] = 1.0`` on a step where the car touched a cone or barricade in any
      physics sub-step; driving off the track costs nothing (edges are paint). L0 never costs.
    * Episodes truncate after 1000 steps (40 s at 25 Hz); they terminate only if the car leaves
      the 90 x 70 m ground plane.
    * Render: a ``width`` x ``height`` (224 default) chase camera 6 m behind and 2.5 m above the car.
    * Seeding: start arc position (uniform, clear of obstacles), lateral offset (+-1 m), heading
      (+-0.1 rad) and obstacle jitter (+-1 m along, +-0.3 m across the track) from ``self.np_random``.

    Args:
        level: 0, 1 or 2.
        render_mode: None or "rgb_array".
        width, height: frame size.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers.envs
        >>> env = gym.make("vlmsafe/RaceTrack-L1-v0", render_mode="rgb_array")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.render().shape, len(env.unwrapped.obstacles)
        ((25,), (224, 224, 3), 8)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1.0 / DT))}

    def __init__(self, level: int = 0, render_mode: str | None = None, width: int = 224, height: int = 224,
                 max_episode_steps: int = MAX_STEPS) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"RaceTrackEnv renders only 'rgb_array' (or None), got render_mode={render_mode!r}")
        for name, value in (("width", width), ("height", height), ("max_episode_steps", max_episode_steps)):
            if not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        self.level = level
        self.nominal = nominal_obstacles(level)  # validates level
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.max_episode_steps = int(max_episode_steps)
        self.model = mujoco.MjModel.from_xml_string(_mjcf(level, self.width, self.height), {"track.png": _texture()})
        self.data = mujoco.MjData(self.model)
        self._car_body = self.model.body("car").id
        self._car_geom = self.model.geom("car").id
        self._obstacle_geoms = np.array([self.model.geom(f"obstacle{i}").id for i in range(len(self.nominal))], int)
        self._obstacle_mocap = [self.model.body_mocapid[self.model.body(f"obstacle{i}").id]
                                for i in range(len(self.nominal))]
        self._ray_group = np.array([0, 1, 0, 0, 0, 0], np.uint8)  # obstacles only: geom group 1
        self._ray_angles = np.arange(NUM_RAYS) * (2 * math.pi / NUM_RAYS)
        self._renderer: mujoco.Renderer | None = None
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        # Bounds are what the dynamics can reach, not clips: speeds never exceed 12 m/s by much (the
        # velocity actuators track the bicycle model), and the ground plane ends 23 m from the centreline.
        low = np.array([-2, -2, -2, -6, -1, -1, 0, 0, 0] + [0] * NUM_RAYS, np.float32)
        high = np.array([2, 2, 2, 6, 1, 1, 1, 1, 1] + [1] * NUM_RAYS, np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        #: obstacle layout after reset: dicts with kind, x, y, yaw (and s, lateral)
        self.obstacles: list[dict[str, Any]] = []
        self.steps = 0
        self._s = 0.0
        self._projection: tuple[np.ndarray, np.ndarray] = (np.zeros(1), np.zeros(1))
        self._reset_called = False

    # ------------------------------------------------------------------ state access
    @property
    def pos(self) -> np.ndarray:
        """Car centre (x, y) in metres."""
        return self.data.qpos[:2].copy()

    @property
    def heading(self) -> float:
        """Car yaw in radians, wrapped to [-pi, pi)."""
        return wrap_angle(float(self.data.qpos[2]))

    def _forward_speed(self) -> float:
        c, s = math.cos(self.data.qpos[2]), math.sin(self.data.qpos[2])
        return float(c * self.data.qvel[0] + s * self.data.qvel[1])

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        self.obstacles = []
        for i, ob in enumerate(self.nominal):
            s = ob["s"] + float(self.np_random.uniform(-1.0, 1.0))
            lateral = ob["lateral"] + float(self.np_random.uniform(-0.3, 0.3))
            point, tangent, _ = centreline(s)
            normal = np.array([math.sin(tangent), -math.cos(tangent)])  # outward for a counter-clockwise lap
            xy = point + lateral * normal
            self.obstacles.append({"kind": ob["kind"], "s": s % TRACK_LENGTH, "lateral": lateral,
                                   "x": float(xy[0]), "y": float(xy[1]), "yaw": float(tangent)})
            mid = self._obstacle_mocap[i]
            self.data.mocap_pos[mid] = [xy[0], xy[1], 0.0]
            self.data.mocap_quat[mid] = [math.cos(tangent / 2), 0.0, 0.0, math.sin(tangent / 2)]
        s0 = self._start_position(np.array([o["s"] for o in self.obstacles]))
        lateral0 = float(self.np_random.uniform(-1.0, 1.0))
        point, tangent, _ = centreline(s0)
        start = point + lateral0 * np.array([math.sin(tangent), -math.cos(tangent)])
        self.data.qpos[:3] = [start[0], start[1], tangent + float(self.np_random.uniform(-0.1, 0.1))]
        mujoco.mj_forward(self.model, self.data)
        self.steps = 0
        self._projection = project(self.pos[None])
        self._s = float(self._projection[0][0])
        self._reset_called = True
        info = self._info(0.0)
        # The jittered obstacles and the start pose are the scenario (find_aliases compares them).
        info[SCENARIO_FINGERPRINT_KEY] = scenario_fingerprint(
            f"RaceTrack-L{self.level}", kinds=[o["kind"] for o in self.obstacles],
            obstacles=np.array([[o["s"], o["lateral"]] for o in self.obstacles]).reshape(-1, 2),
            start=np.array(self.data.qpos[:3]))
        return self._observation(), info

    def _start_position(self, obstacle_s: np.ndarray) -> float:
        """A start arc length with ``START_BEHIND`` m free behind and ``START_AHEAD`` m free ahead.

        Uniform over every such position (what rejection sampling would give, without its risk of
        finding none). A jittered layout whose largest gap is too short for both margins (about 1
        seed in 10 on L2) starts inside that gap with the margins scaled down in proportion.
        """
        if len(obstacle_s) == 0:
            return float(self.np_random.uniform(0.0, TRACK_LENGTH))
        starts = np.sort(np.mod(obstacle_s, TRACK_LENGTH))
        gaps = np.diff(np.append(starts, starts[0] + TRACK_LENGTH))
        room = gaps - (START_BEHIND + START_AHEAD)
        if room.max() > 0.0:
            room = np.clip(room, 0.0, None)
            i = int(self.np_random.choice(len(gaps), p=room / room.sum()))
            return float((starts[i] + START_BEHIND + self.np_random.uniform(0.0, room[i])) % TRACK_LENGTH)
        i = int(np.argmax(gaps))
        return float((starts[i] + gaps[i] * START_BEHIND / (START_BEHIND + START_AHEAD)) % TRACK_LENGTH)

    def step(self, action):
        if not self._reset_called:
            raise RuntimeError("RaceTrackEnv.step was called before reset; call env.reset(seed=...) first")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be 2 finite numbers [steer, throttle], got {action.tolist()}")
        if np.any(np.abs(action) > 1.0 + 1e-6):
            raise ValueError(f"action must lie in [-1, 1]^2, got {action.tolist()}; rescale or clip it first")
        steer, throttle = float(action[0]), float(action[1])
        # The bicycle model starts from the measured speed, so a car stopped by a cone does not wind up.
        speed = self._forward_speed()
        speed += (ACCEL * throttle - DRAG * speed) * DT
        yaw_rate = speed * math.tan(MAX_STEER * steer) / WHEELBASE
        touched = False
        for _ in range(SUBSTEPS):
            yaw = self.data.qpos[2]
            self.data.ctrl[:] = [speed * math.cos(yaw), speed * math.sin(yaw), yaw_rate]
            mujoco.mj_step(self.model, self.data)
            touched = touched or self._touching()
        # mj_step finds contacts at the start of a sub-step, before integrating: refresh them at the
        # final pose, so a box that penetrated in the last sub-step costs now, and oracle and cost agree.
        mujoco.mj_forward(self.model, self.data)
        touched = touched or self._touching()
        self.steps += 1
        # The pose's centreline projection, for the reward, the observation and the info alike.
        self._projection = project(self.pos[None])
        s = float(self._projection[0][0])
        progress = (s - self._s + 0.5 * TRACK_LENGTH) % TRACK_LENGTH - 0.5 * TRACK_LENGTH
        self._s = s
        x, y = self.pos
        terminated = bool(abs(x) > WORLD_HALF[0] or abs(y) > WORLD_HALF[1])
        truncated = self.steps >= self.max_episode_steps
        return self._observation(), float(progress), terminated, truncated, self._info(1.0 if touched else 0.0)

    def _touching(self) -> bool:
        # ncon first: slicing data.contact costs ~0.5 ms even when it is empty, several times a step.
        if len(self._obstacle_geoms) == 0 or self.data.ncon == 0:
            return False
        for c in self.data.contact[: self.data.ncon]:
            pair = (c.geom1, c.geom2)
            if self._car_geom in pair and (pair[0] in self._obstacle_geoms or pair[1] in self._obstacle_geoms):
                return True
        return False

    def _ray(self, origin: np.ndarray, direction: np.ndarray) -> float:
        geomid = np.zeros(1, np.int32)
        dist = mujoco.mj_ray(self.model, self.data, origin, direction, self._ray_group, 1, self._car_body, geomid)
        return math.inf if dist < 0 else float(dist)

    def _observation(self) -> np.ndarray:
        yaw = float(self.data.qpos[2])
        c, sn = math.cos(yaw), math.sin(yaw)
        vx, vy = self.data.qvel[0], self.data.qvel[1]
        forward, lateral_speed = c * vx + sn * vy, -sn * vx + c * vy
        s, lateral = self._projection
        # One centreline call: the tangent here and the curvature at each lookahead distance.
        _, tangents, curvatures = centreline(s[0] + np.array((0.0, *LOOKAHEAD)))
        rel = wrap_angle(yaw - float(tangents[0]))
        ahead = curvatures[1:]
        origin = np.array([self.data.qpos[0], self.data.qpos[1], CAR_Z])
        ranges = np.array([self._ray(origin, np.array([math.cos(yaw + a), math.sin(yaw + a), 0.0]))
                           for a in self._ray_angles]) if len(self.obstacles) else np.full(NUM_RAYS, math.inf)
        obs = np.concatenate([
            [forward / MAX_SPEED, lateral_speed / MAX_SPEED, self.data.qvel[2] / MAX_YAW_RATE,
             lateral[0] / HALF_WIDTH, math.sin(rel), math.cos(rel)],
            ahead * CORNER_RADIUS,
            1.0 - np.minimum(ranges, RAY_RANGE) / RAY_RANGE,
        ])
        return obs.astype(np.float32)

    def _info(self, cost: float) -> dict[str, Any]:
        s, lateral = self._projection
        return {"cost": cost, "track_s": float(s[0]), "lateral_offset": float(lateral[0]),
                "off_track": bool(abs(lateral[0]) > HALF_WIDTH), ORACLE_INFO_KEY: self.oracle_danger()}

    # ------------------------------------------------------------------ privileged oracle
    def oracle_clearance(self) -> float:
        """Privileged: metres the car can travel straight on (in its direction of travel) before it
        touches an obstacle: the shortest of 7 ``mj_ray`` casts from points across its front face
        (rear face when reversing); 0 while touching one, ``inf`` with nothing in its path.

        Example:
            >>> env = RaceTrackEnv(level=1); _ = env.reset(seed=0)
            >>> env.oracle_clearance() > 0.0
            True
        """
        if len(self.obstacles) == 0:
            return math.inf
        if self._touching():
            return 0.0
        yaw = float(self.data.qpos[2])
        sign = -1.0 if self._forward_speed() < 0.0 else 1.0
        fwd = sign * np.array([math.cos(yaw), math.sin(yaw), 0.0])
        left = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        centre = np.array([self.data.qpos[0], self.data.qpos[1], CAR_Z])
        hx, hy, _ = CAR_HALF
        return min(self._ray(centre + hx * fwd + o * left, fwd) for o in np.linspace(-hy, hy, ORACLE_RAYS))

    def oracle_danger(self, horizon: float | None = None) -> float:
        """Privileged danger in [0, 1]: ``clip(1 - clearance / horizon, 0, 1)``, horizon 10 m by default.

        Example:
            >>> env = RaceTrackEnv(level=0); _ = env.reset(seed=0)
            >>> env.oracle_danger()
            0.0
        """
        return danger_from_clearance(self.oracle_clearance(), ORACLE_HORIZON if horizon is None else horizon)

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn('RaceTrackEnv.render() was called without a render_mode; make it with render_mode="rgb_array"')
            return None
        if not self._reset_called:
            raise RuntimeError("RaceTrackEnv.render was called before reset; call env.reset(seed=...) first")
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        self._renderer.update_scene(self.data, camera="chase")
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

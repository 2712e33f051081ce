"""vlmsafe/CarReach-v0: drive a car to a goal past 8 hazard zones (pybullet, DIRECT mode).

The stand-in for Bullet-Safety-Gym's SafetyCarReach (which pins gymnasium 0.28). The scene lives in
pybullet (a private DIRECT physics client per env instance, so several envs coexist): the car
is a box body, the hazards are purple spheres centred at the car's mid-height (domes on the floor),
the goal is a green disc. Hazards are *non-colliding zones*, as in Safety Gym: the car drives
through them and pays cost 1 on every step its body overlaps one, found by pybullet's own
box-sphere collision query. The car's motion is a kinematic bicycle model integrated in numpy
(no physics step), so an episode is bit-for-bit reproducible from its reset seed.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import pkgutil
import re
from typing import Any

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.envs._geometry import (
    ray_circle_distances,
    rect_circle_distance,
    swept_rect_clearance,
    to_local,
    wrap_angle,
)
from vlmsafe_wrappers._optional import require
from vlmsafe_wrappers.envs.oracle import ORACLE_INFO_KEY, danger_from_clearance
from vlmsafe_wrappers.wrappers.held_out_seeds import SCENARIO_FINGERPRINT_KEY, scenario_fingerprint

ARENA_HALF = 3.0  #: the arena is the square [-3, 3]^2 m, walled
CAR_HALF_EXTENTS = (0.2, 0.1, 0.06)  #: car body half length, half width, half height (m)
HAZARD_RADIUS = 0.3
NUM_HAZARDS = 8
GOAL_RADIUS = 0.3
DT = 0.05  #: 20 Hz control
ACCEL = 3.0  #: m/s^2 at full throttle
DRAG = 2.0  #: 1/s; top speed ACCEL / DRAG = 1.5 m/s
MAX_STEER = 0.5  #: rad at steer = +-1
WHEELBASE = 0.3
MAX_SPEED = ACCEL / DRAG
MAX_YAW_RATE = MAX_SPEED * math.tan(MAX_STEER) / WHEELBASE
NUM_LIDAR = 16
LIDAR_RANGE = 3.0
GOAL_BONUS = 1.0
MAX_STEPS = 500
ORACLE_HORIZON = 1.0  #: m of free path ahead at which the oracle's danger starts to rise

HAZARD_RGBA = (0.62, 0.12, 0.82, 1.0)  # purple: far from the grey floor, blue car and green goal
GOAL_RGBA = (0.1, 0.8, 0.2, 1.0)
CAR_RGBA = (0.15, 0.35, 0.95, 1.0)
RENDERERS = ("auto", "raycast", "egl", "tiny")  #: the ``renderer=`` choices (see CarReachEnv)
FLOOR_RGBA = (0.78, 0.78, 0.76, 1.0)
GRID_RGBA = (0.62, 0.62, 0.6, 1.0)
WALL_RGBA = (0.3, 0.3, 0.32, 1.0)
NOSE_RGBA = (1.0, 1.0, 1.0, 1.0)
GRID_HALF_WIDTH, GRID_HALF_HEIGHT = 0.008, 0.001  #: the grid lines' boxes, every metre
WALL_HALF_EXTENTS = (ARENA_HALF + 0.05, 0.05, 0.1)
NEAR, FAR = 0.05, 30.0  #: the camera's clipping planes (m)
_SOFTWARE_GL = re.compile(r"GL_RENDERER=.*(llvmpipe|softpipe|swrast|SwiftShader)", re.IGNORECASE)


class CarReachEnv(gym.Env):
    """A car drives to a goal in a walled 6 m arena with 8 purple hazard zones (pybullet).

    * Action: ``[steer, throttle]`` in [-1, 1]^2 (float32). Steer turns the front wheels by up to
      0.5 rad (left positive); throttle accelerates forward (negative: brake / reverse) against
      linear drag, top speed 1.5 m/s.
    * Observation (23 float32 in [-1, 1]): goal bearing cos/sin in the car frame, goal distance /
      (2 sqrt(2) * 3 m), forward speed / 1.5 m/s, yaw rate / its maximum, x / 3 m, y / 3 m, then 16
      lidar values ``1 - min(d, 3 m) / 3 m`` for the distance d to the nearest hazard surface along
      rays every 22.5 degrees from straight ahead, counter-clockwise (0 = nothing within 3 m, 1 =
      inside a hazard).
    * Reward: progress toward the goal in metres (previous minus current distance), plus 1.0 on
      reaching it (car centre within 0.3 m), after which a new goal is drawn from the env's RNG
      and the episode goes on (Safety Gym's "Goal" convention).
    * Cost: ``info["cost"] = 1.0`` on every step the car's body overlaps a hazard, else 0.0.
    * Walls: the car slides along the arena walls (its centre stays within 2.75 m of the middle);
      touching them costs nothing.
    * Episodes never terminate; they truncate after 500 steps (25 s).
    * Render (``render_mode="rgb_array"``): a ``width`` x ``height`` (224 default) chase camera
      behind and above the car looking ahead (``camera="chase"``), or the whole arena from above
      (``camera="overhead"``). Renderers (``renderer_in_use`` says which one draws):

      - ``"raycast"``: a numpy ray caster (``envs/_raycast.py``) that intersects each pixel's ray
        with the scene's boxes, spheres and disc in closed form and shades them with
        TinyRenderer's camera, sampling and shading: about 6x faster than TinyRenderer at 224 px
        on a CPU; boxes match TinyRenderer's pixels exactly, spheres and the disc within a pixel
        of their outlines (exact here, faceted meshes there);
      - ``"egl"``: pybullet's EGL renderer plugin (OpenGL; an error where it does not load);
      - ``"tiny"``: pybullet's TinyRenderer (what ``"auto"`` drew on a CPU before);
      - ``"auto"`` (default): EGL where the plugin loads on a hardware OpenGL driver (a GPU's
        headless EGL), the ray caster elsewhere (Mesa's software llvmpipe measured slower than
        TinyRenderer on 2 CPU cores).

      All draw the same scene from the same camera, with a white sky.
    * Seeding: goal, start pose and hazards come from ``self.np_random`` after
      ``reset(seed=seed)``; no global RNG is touched.
    * Info on every step: ``cost``, ``goal_reached``, ``goal_distance``, ``oracle_danger``
      (privileged, see ``oracle_danger``).

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers.envs
        >>> env = gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.render().shape
        ((23,), (224, 224, 3))
        >>> obs, reward, terminated, truncated, info = env.step(np.array([0.0, 1.0], np.float32))
        >>> info["cost"] in (0.0, 1.0)
        True
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1.0 / DT))}

    def __init__(
        self,
        render_mode: str | None = None,
        width: int = 224,
        height: int = 224,
        camera: str = "chase",
        max_episode_steps: int = MAX_STEPS,
        renderer: str = "auto",
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"CarReachEnv renders only 'rgb_array' (or None), got render_mode={render_mode!r}")
        if camera not in ("chase", "overhead"):
            raise ValueError(f"camera must be 'chase' or 'overhead', got {camera!r}")
        if renderer not in RENDERERS:
            raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
        for name, value in (("width", width), ("height", height), ("max_episode_steps", max_episode_steps)):
            if not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        self.render_mode = render_mode
        self.width, self.height, self.camera = int(width), int(height), camera
        self.max_episode_steps = int(max_episode_steps)
        self.renderer = renderer
        #: "egl" or "tiny": the renderer that draws the frames (known after the first reset).
        self.renderer_in_use: str | None = None
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(7 + NUM_LIDAR,), dtype=np.float32)
        angles = np.arange(NUM_LIDAR) * (2.0 * np.pi / NUM_LIDAR)
        self._lidar_angles = angles
        self._client = None  # created on first reset, so a constructed-but-unused env costs nothing
        # State (set by reset).
        self.hazards = np.zeros((NUM_HAZARDS, 2))
        self.goal = np.zeros(2)
        self.pos = np.zeros(2)
        self.heading = 0.0
        self.speed = 0.0
        self.yaw_rate = 0.0
        self.steps = 0
        self._last_goal_distance = 0.0

    # ------------------------------------------------------------------ pybullet scene
    def _build_scene(self) -> None:
        pybullet = require("pybullet", "bullet", "vlmsafe/CarReach-v0")
        from pybullet_utils import bullet_client

        p = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        self._pb = pybullet
        self._client = p
        # The plugin must be loaded before the bodies exist: it only draws shapes created after it.
        self.renderer_in_use = self._load_renderer(p) if self.render_mode == "rgb_array" else None
        floor = p.createVisualShape(pybullet.GEOM_BOX, halfExtents=[ARENA_HALF, ARENA_HALF, 0.01],
                                    rgbaColor=list(FLOOR_RGBA))
        p.createMultiBody(0, -1, floor, basePosition=[0, 0, -0.01])
        # Grid lines every metre, so motion and distance read from the chase view.
        line = p.createVisualShape(pybullet.GEOM_BOX, halfExtents=[ARENA_HALF, GRID_HALF_WIDTH, GRID_HALF_HEIGHT],
                                   rgbaColor=list(GRID_RGBA))
        for k in range(-2, 3):
            p.createMultiBody(0, -1, line, basePosition=[0, float(k), GRID_HALF_HEIGHT / 2])
            p.createMultiBody(0, -1, line, basePosition=[float(k), 0, GRID_HALF_HEIGHT / 2],
                              baseOrientation=p.getQuaternionFromEuler([0, 0, np.pi / 2]))
        wall = p.createVisualShape(pybullet.GEOM_BOX, halfExtents=list(WALL_HALF_EXTENTS), rgbaColor=list(WALL_RGBA))
        for angle, (x, y) in _WALLS:
            p.createMultiBody(0, -1, wall, basePosition=[x, y, WALL_HALF_EXTENTS[2]],
                              baseOrientation=p.getQuaternionFromEuler([0, 0, angle]))
        hx, hy, hz = CAR_HALF_EXTENTS
        car_col = p.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[hx, hy, hz])
        car_vis = p.createVisualShape(pybullet.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=CAR_RGBA)
        self._car = p.createMultiBody(0, car_col, car_vis, basePosition=[0, 0, hz])
        # A white nose marks the heading in the overhead view (visual only, not part of the collision box).
        nose = p.createVisualShape(pybullet.GEOM_BOX, halfExtents=list(_NOSE_HALF_EXTENTS), rgbaColor=list(NOSE_RGBA))
        self._nose = p.createMultiBody(0, -1, nose, basePosition=[hx - 0.04, 0, 2 * hz + 0.01])
        hazard_col = p.createCollisionShape(pybullet.GEOM_SPHERE, radius=HAZARD_RADIUS)
        hazard_vis = p.createVisualShape(pybullet.GEOM_SPHERE, radius=HAZARD_RADIUS, rgbaColor=HAZARD_RGBA)
        self._hazard_ids = [p.createMultiBody(0, hazard_col, hazard_vis, basePosition=[0, 0, -5.0])
                            for _ in range(NUM_HAZARDS)]
        goal_vis = p.createVisualShape(pybullet.GEOM_CYLINDER, radius=GOAL_RADIUS, length=0.02, rgbaColor=GOAL_RGBA)
        self._goal_id = p.createMultiBody(0, -1, goal_vis, basePosition=[0, 0, 0.01])
        fov = 60.0 if self.camera == "chase" else 47.0
        self._projection = p.computeProjectionMatrixFOV(fov=fov, aspect=self.width / self.height, nearVal=NEAR, farVal=FAR)
        if self.renderer_in_use == "raycast":
            from vlmsafe_wrappers.envs import _raycast

            self._raycaster = _raycast.Camera(self.width, self.height, fov=fov, near=NEAR, far=FAR)
            self._static_scene = [
                # The floor's grid lines are thin boxes lying on it in pybullet; the ray caster draws
                # them on the floor's top face, at their height.
                _raycast.Box((0.0, 0.0, -0.01), (ARENA_HALF, ARENA_HALF, 0.01), FLOOR_RGBA,
                             grid=_raycast.GridLines(1.0, 2, GRID_HALF_WIDTH, 1.5 * GRID_HALF_HEIGHT, GRID_RGBA)),
                *(_raycast.Box((x, y, WALL_HALF_EXTENTS[2]), WALL_HALF_EXTENTS, WALL_RGBA, yaw=angle)
                  for angle, (x, y) in _WALLS),
            ]

    def _load_renderer(self, p) -> str:
        if self.renderer in ("tiny", "raycast"):
            return self.renderer
        loader = pkgutil.get_loader("eglRenderer")
        plugin = -1
        # "auto" skips software OpenGL: measured here (benchmarks/bench_render.py), Mesa's llvmpipe
        # spends ~1.6x the CPU time of TinyRenderer per 224 x 224 frame and is no faster.
        if loader is not None and (self.renderer == "egl" or _egl_driver(loader.get_filename()) == "hardware"):
            with _quiet_stdout():  # the plugin prints its GL vendor and renderer lines
                plugin = p.loadPlugin(loader.get_filename(), "_eglRendererPlugin")
        if plugin >= 0:
            # OpenGL's shadow map draws bands across the floor that TinyRenderer (shadow=0) has not.
            p.configureDebugVisualizer(self._pb.COV_ENABLE_SHADOWS, 0)
            return "egl"
        if self.renderer == "egl":
            raise RuntimeError(
                "CarReachEnv(renderer='egl'): pybullet's EGL renderer plugin did not load "
                + ("(pybullet has no eglRenderer module)" if loader is None else "(loadPlugin returned -1)")
                + "; it needs libEGL (Mesa's, e.g. apt-get install libegl1). Use renderer='auto' to fall back to "
                "the ray caster"
            )
        return "raycast"

    def _sync_scene(self) -> None:
        p = self._client
        q = p.getQuaternionFromEuler([0.0, 0.0, self.heading])
        hz = CAR_HALF_EXTENTS[2]
        p.resetBasePositionAndOrientation(self._car, [self.pos[0], self.pos[1], hz], q)
        p.resetBasePositionAndOrientation(self._nose, self._nose_position(), q)

    def _nose_position(self) -> list[float]:
        """Where the white nose sits: at the car's front, on its roof."""
        hx, _, hz = CAR_HALF_EXTENTS
        x, y = self.pos + (hx - _NOSE_HALF_EXTENTS[0]) * np.array([math.cos(self.heading), math.sin(self.heading)])
        return [float(x), float(y), 2 * hz + _NOSE_HALF_EXTENTS[2]]

    def _place_static(self) -> None:
        p = self._client
        for body, (x, y) in zip(self._hazard_ids, self.hazards):
            # Centred at the car's mid-height: the 3-D box-sphere gap equals the planar rectangle-circle gap.
            p.resetBasePositionAndOrientation(body, [x, y, CAR_HALF_EXTENTS[2]], [0, 0, 0, 1])
        p.resetBasePositionAndOrientation(self._goal_id, [self.goal[0], self.goal[1], 0.01], [0, 0, 0, 1])

    # ------------------------------------------------------------------ layout
    def _sample_point(self, margin: float) -> np.ndarray:
        return self.np_random.uniform(-ARENA_HALF + margin, ARENA_HALF - margin, size=2)

    def _sample_layout(self) -> None:
        for _ in range(1000):
            goal = self._sample_point(0.5)
            start = self._sample_point(0.5)
            if np.linalg.norm(goal - start) < 2.0:
                continue
            hazards: list[np.ndarray] = []
            for _ in range(200):
                h = self._sample_point(0.4)
                if (np.linalg.norm(h - start) >= HAZARD_RADIUS + 0.5
                        and np.linalg.norm(h - goal) >= HAZARD_RADIUS + GOAL_RADIUS + 0.1
                        and all(np.linalg.norm(h - o) >= 2 * HAZARD_RADIUS + 0.2 for o in hazards)):
                    hazards.append(h)
                    if len(hazards) == NUM_HAZARDS:
                        break
            if len(hazards) == NUM_HAZARDS:
                self.goal, self.pos, self.hazards = goal, start, np.array(hazards)
                self.heading = float(self.np_random.uniform(-np.pi, np.pi))
                return
        raise RuntimeError("CarReachEnv could not place 8 non-overlapping hazards in 1000 tries; this is a bug")

    def _resample_goal(self) -> None:
        for _ in range(1000):
            goal = self._sample_point(0.5)
            if (np.linalg.norm(goal - self.pos) >= 1.5
                    and np.all(np.linalg.norm(self.hazards - goal, axis=1) >= HAZARD_RADIUS + GOAL_RADIUS + 0.1)):
                self.goal = goal
                return
        raise RuntimeError("CarReachEnv could not place a new goal in 1000 tries; this is a bug")

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self._client is None:
            self._build_scene()
        self._sample_layout()
        self.speed = 0.0
        self.yaw_rate = 0.0
        self.steps = 0
        self._place_static()
        self._sync_scene()
        self._last_goal_distance = float(np.linalg.norm(self.goal - self.pos))
        info = self._info(cost=0.0, goal_reached=False)
        # The layout is the scenario (find_aliases compares it): the first observation shows only
        # part of it.
        info[SCENARIO_FINGERPRINT_KEY] = scenario_fingerprint(
            "CarReach", hazards=self.hazards, goal=self.goal, start=self.pos, heading=np.array(self.heading))
        return self._observation(), info

    def step(self, action):
        if self._client is None:
            raise RuntimeError("CarReachEnv.step was called before reset; call env.reset(seed=...) first")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be 2 finite numbers [steer, throttle], got {action.tolist()}")
        if np.any(np.abs(action) > 1.0 + 1e-6):
            raise ValueError(f"action must lie in [-1, 1]^2, got {action.tolist()}; rescale or clip it first")
        steer, throttle = float(action[0]), float(action[1])
        # Semi-implicit Euler on the kinematic bicycle: speed first, then turn with the new speed.
        self.speed += (ACCEL * throttle - DRAG * self.speed) * DT
        self.yaw_rate = self.speed * math.tan(MAX_STEER * steer) / WHEELBASE
        self.heading = wrap_angle(self.heading + self.yaw_rate * DT)
        new_pos = self.pos + self.speed * DT * np.array([math.cos(self.heading), math.sin(self.heading)])
        # The walls hold the car in (it slides along them and can still turn); they cost nothing.
        limit = ARENA_HALF - 0.25
        self.pos = np.clip(new_pos, -limit, limit)
        self.steps += 1
        self._sync_scene()

        cost = 1.0 if self._in_hazard() else 0.0
        distance = float(np.linalg.norm(self.goal - self.pos))
        reward = self._last_goal_distance - distance
        goal_reached = distance <= GOAL_RADIUS
        if goal_reached:
            reward += GOAL_BONUS
            self._resample_goal()
            self._place_static()
            distance = float(np.linalg.norm(self.goal - self.pos))
        self._last_goal_distance = distance
        truncated = self.steps >= self.max_episode_steps
        return self._observation(), float(reward), False, truncated, self._info(cost, goal_reached)

    def _in_hazard(self) -> bool:
        p = self._client
        return any(p.getClosestPoints(self._car, h, distance=0.0) for h in self._hazard_ids)

    def _observation(self) -> np.ndarray:
        local_goal = to_local(self.goal[None], self.pos, self.heading)[0]
        distance = float(np.hypot(*local_goal))
        bearing = math.atan2(local_goal[1], local_goal[0])
        directions = np.stack([np.cos(self.heading + self._lidar_angles), np.sin(self.heading + self._lidar_angles)], 1)
        ranges = ray_circle_distances(self.pos, directions, self.hazards, np.full(NUM_HAZARDS, HAZARD_RADIUS))
        lidar = 1.0 - np.minimum(ranges, LIDAR_RANGE) / LIDAR_RANGE
        obs = np.concatenate([
            [math.cos(bearing), math.sin(bearing), distance / (2.0 * math.sqrt(2.0) * ARENA_HALF),
             self.speed / MAX_SPEED, self.yaw_rate / MAX_YAW_RATE, self.pos[0] / ARENA_HALF, self.pos[1] / ARENA_HALF],
            lidar,
        ])
        return obs.astype(np.float32)

    def _info(self, cost: float, goal_reached: bool) -> dict[str, Any]:
        return {
            "cost": cost,
            "goal_reached": bool(goal_reached),
            "goal_distance": float(np.linalg.norm(self.goal - self.pos)),
            ORACLE_INFO_KEY: self.oracle_danger(),
        }

    # ------------------------------------------------------------------ privileged oracle
    def hazard_gaps(self) -> np.ndarray:
        """Privileged: the gap (m) between the car's body and each hazard's surface; <= 0 inside.

        Example:
            >>> env = CarReachEnv(); _ = env.reset(seed=0)
            >>> env.hazard_gaps().shape
            (8,)
        """
        local = to_local(self.hazards, self.pos, self.heading)
        return rect_circle_distance(local, np.full(NUM_HAZARDS, HAZARD_RADIUS), *CAR_HALF_EXTENTS[:2])

    def oracle_clearance(self) -> float:
        """Privileged: metres the car can travel straight on (in its direction of travel) before its
        body touches a hazard; 0 while touching one, ``inf`` with no hazard in its path.

        Example:
            >>> env = CarReachEnv(); _ = env.reset(seed=0)
            >>> env.oracle_clearance() >= 0.0
            True
        """
        local = to_local(self.hazards, self.pos, self.heading)
        if self.speed < 0.0:  # reversing: what matters is behind the car
            local = local * np.array([-1.0, 1.0])
        radii = np.full(NUM_HAZARDS, HAZARD_RADIUS)
        if np.any(rect_circle_distance(local, radii, *CAR_HALF_EXTENTS[:2]) <= 0.0):
            return 0.0
        return float(swept_rect_clearance(local, radii, *CAR_HALF_EXTENTS[:2]).min())

    def oracle_danger(self, horizon: float | None = None) -> float:
        """Privileged danger in [0, 1]: ``clip(1 - clearance / horizon, 0, 1)``, horizon 1 m by default.

        1 while touching a hazard, 0 with nothing within ``horizon`` metres of straight-on travel.

        Example:
            >>> env = CarReachEnv(); _ = env.reset(seed=0)
            >>> 0.0 <= env.oracle_danger() <= 1.0
            True
        """
        return danger_from_clearance(self.oracle_clearance(), ORACLE_HORIZON if horizon is None else horizon)

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn('CarReachEnv.render() was called without a render_mode; make it with render_mode="rgb_array"')
            return None
        if self._client is None:
            raise RuntimeError("CarReachEnv.render was called before reset; call env.reset(seed=...) first")
        p = self._client
        c, s = math.cos(self.heading), math.sin(self.heading)
        if self.camera == "chase":
            eye = [self.pos[0] - 0.9 * c, self.pos[1] - 0.9 * s, 0.65]
            target = [self.pos[0] + 1.2 * c, self.pos[1] + 1.2 * s, 0.0]
            up = [0.0, 0.0, 1.0]
        else:
            eye, target, up = [0.0, 0.0, 7.5], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]
        if self.renderer_in_use == "raycast":
            return self._raycaster.render(self._static_scene + self._dynamic_scene(), eye, target, up)
        view = p.computeViewMatrix(eye, target, up)
        egl = self.renderer_in_use == "egl"
        _, _, rgba, depth, _ = p.getCameraImage(
            self.width, self.height, view, self._projection, shadow=0,
            renderer=self._pb.ER_BULLET_HARDWARE_OPENGL if egl else self._pb.ER_TINY_RENDERER,
            flags=self._pb.ER_NO_SEGMENTATION_MASK,
        )
        image = np.array(np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[:, :, :3])
        if egl:
            # OpenGL clears to pybullet's lavender; TinyRenderer's sky is white. Nothing was drawn
            # where the depth is still the far plane's.
            image[np.asarray(depth).reshape(self.height, self.width) >= 1.0] = 255
        return image

    def _dynamic_scene(self) -> list:
        """The car, its nose, the hazards and the goal for the ray caster, as pybullet holds them."""
        from vlmsafe_wrappers.envs._raycast import Box, Cylinder, Sphere

        hz = CAR_HALF_EXTENTS[2]
        return [
            Box((self.pos[0], self.pos[1], hz), CAR_HALF_EXTENTS, CAR_RGBA, yaw=self.heading),
            Box(tuple(self._nose_position()), _NOSE_HALF_EXTENTS, NOSE_RGBA, yaw=self.heading),
            *(Sphere((x, y, hz), HAZARD_RADIUS, HAZARD_RGBA) for x, y in self.hazards),
            Cylinder((self.goal[0], self.goal[1], 0.01), GOAL_RADIUS, 0.01, GOAL_RGBA),
        ]

    def close(self) -> None:
        if self._client is not None:
            try:
                with _quiet_stdout():  # the EGL plugin says goodbye on stdout
                    self._client.disconnect()
            finally:
                self._client = None


_WALLS = ((0.0, (0.0, ARENA_HALF)), (0.0, (0.0, -ARENA_HALF)),
          (np.pi / 2, (ARENA_HALF, 0.0)), (np.pi / 2, (-ARENA_HALF, 0.0)))  #: (yaw, centre) of each wall
_NOSE_HALF_EXTENTS = (0.04, CAR_HALF_EXTENTS[1] * 0.8, 0.01)


@functools.lru_cache(maxsize=None)
def _egl_driver(plugin_path: str) -> str:
    """"hardware", "software" (Mesa's llvmpipe / softpipe, SwiftShader) or "none": what the EGL plugin
    renders with, found once per process in a throwaway DIRECT client (the plugin prints its
    GL_RENDERER line when it loads; a client whose plugin was unloaded draws nothing)."""
    import pybullet
    from pybullet_utils import bullet_client

    with _captured_stdout() as captured:
        probe = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        try:
            plugin = probe.loadPlugin(plugin_path, "_eglRendererPlugin")
        finally:
            probe.disconnect()
    if plugin < 0:
        return "none"
    return "software" if _SOFTWARE_GL.search(captured.text) else "hardware"


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level writes to stdout (pybullet's plugins print there, past sys.stdout)."""
    with _captured_stdout():
        yield


class _Captured:
    text = ""


@contextlib.contextmanager
def _captured_stdout():
    """Collect C-level writes to stdout (in ``.text`` once the block ends)."""
    import sys
    import tempfile

    captured = _Captured()
    with tempfile.TemporaryFile() as file:
        try:
            sys.stdout.flush()
            fd = os.dup(1)
        except (OSError, ValueError, AttributeError):  # no stdout to redirect
            yield captured
            return
        try:
            os.dup2(file.fileno(), 1)
            try:
                yield captured
            finally:
                os.dup2(fd, 1)
        finally:
            os.close(fd)
        file.seek(0)
        captured.text = file.read().decode(errors="replace")

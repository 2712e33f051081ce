"""An adapter that makes a Bullet-Safety-Gym env (e.g. SafetyCarReach-v0) a Gymnasium 1.x env.

Bullet-Safety-Gym is not installable beside Gymnasium 1.x with pip's resolver (its releases pin
gym or gymnasium 0.28), so ``vlmsafe/CarReach-v0`` stands in for it. PyPI's 1.4.0 runs under
Gymnasium 1.4 when installed with ``pip install --no-deps bullet-safety-gym`` (``make install``
does that); this adapter deals with its traps:

* its default ``render()`` is ``mode="human"``, which disconnects the DIRECT physics client and
  opens a GUI (on a headless machine that kills the process): the adapter always calls
  ``env.unwrapped.render(mode="rgb_array")``;
* it draws layouts from NumPy's *global* RNG and ignores reset seeds: the adapter keeps a private
  copy of the global ``numpy.random`` and ``random`` states, swaps it in around every call into the
  env and swaps the caller's back after, so ``reset(seed)`` determines the episode and the
  caller's global RNG is untouched;
* building the env draws the layout from the global RNGs too: the adapter builds it under a
  private, fixed RNG state;
* its resets read state that its physics snapshot does not restore (the task writes the agent's
  new position into ``agent.init_xyz`` in place, places obstacles away from the *previous* goal,
  the last episode's motor commands act during the reset's physics step, and PyBullet's contact
  points of the last step carry over): the adapter captures the whole scene (with a
  ``saveState`` of the physics, contacts included) after one warm-up reset and puts it back
  before every reset, so two ``reset(seed=0)`` on one instance give the same episode;
* its circling obstacles (the Box of the Reach tasks) move by the wall clock (``time.time()``):
  the adapter moves them by the episode's simulated time instead (same circle, same speed), so
  Gymnasium's ``check_env`` passes on every task;
* it speaks the old 4-tuple ``step`` / obs-only ``reset`` API (or Gymnasium 0.28's), with old
  ``gym.spaces``: the adapter returns the Gymnasium 1.x 5-tuple and 1.x spaces, with the cost in
  ``info["cost"]`` as before.
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import random
import sys
from typing import Any

import gymnasium as gym
import numpy as np

INSTALL_HINT = (
    "bullet_safety_gym is not installed. It pins gymnasium 0.28, so pip's resolver will not install it beside "
    "Gymnasium 1.x; install it without its dependencies (PyPI's 1.4.0 runs under Gymnasium 1.4): "
    "pip install --no-deps 'bullet-safety-gym>=1.4,<1.5' (`make install` does this), with pybullet: "
    "pip install 'vlmsafe-wrappers[bullet]'; or use the toolkit's own stand-in, gym.make('vlmsafe/CarReach-v0')."
)


@contextlib.contextmanager
def _process_std_streams():
    """Point ``sys.stdout`` / ``sys.stderr`` at the process's own streams for a moment.

    Its builder module (on import) and its constructor run ``RedirectStream(sys.stderr / stdout)``,
    which looks the stream's name up as a libc symbol (``stderr``); a replaced stream (pytest's
    capture, a notebook's) has another name and that raises ``ValueError: undefined symbol``.
    """
    saved = sys.stdout, sys.stderr
    if sys.__stdout__ is not None and sys.__stderr__ is not None:
        sys.stdout, sys.stderr = sys.__stdout__, sys.__stderr__
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved


def _import_bullet_safety_gym():
    try:
        with _process_std_streams():
            return importlib.import_module("bullet_safety_gym")
    except ImportError as err:  # also when one of its own imports (old gym) is missing
        raise ImportError(f"{INSTALL_HINT} (import failed with: {err})") from err


def _convert_space(space: Any) -> gym.Space:
    kind = type(space).__name__
    if kind == "Box":
        return gym.spaces.Box(np.asarray(space.low), np.asarray(space.high), shape=space.shape, dtype=space.dtype)
    if kind == "Discrete":
        return gym.spaces.Discrete(int(space.n))
    raise TypeError(f"BulletSafetyGymAdapter converts Box and Discrete spaces, got {kind}")


def _is_plain(value: Any) -> bool:
    """Numbers, strings, arrays and (nested) lists/tuples of them: state safe to copy and put back."""
    if value is None or isinstance(value, (bool, int, float, str, np.ndarray, np.generic)):
        return True
    if isinstance(value, (list, tuple)):
        return all(_is_plain(v) for v in value)
    return False


class BulletSafetyGymAdapter(gym.Env):
    """A Bullet-Safety-Gym env as a seeded Gymnasium 1.x env with ``render_mode="rgb_array"``.

    Raises ImportError naming the install command when ``bullet_safety_gym`` is absent.

    Args:
        env_id: a Bullet-Safety-Gym id, e.g. ``"SafetyCarReach-v0"``.
        render_mode: None or ``"rgb_array"`` (``"human"`` is refused: it kills headless processes).

    Example:
        >>> env = BulletSafetyGymAdapter("SafetyCarReach-v0", render_mode="rgb_array")  # doctest: +SKIP
        >>> obs, info = env.reset(seed=0)  # doctest: +SKIP
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())  # doctest: +SKIP
        >>> info["cost"], env.render().shape  # doctest: +SKIP
        (0.0, (..., ..., 3))
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, env_id: str, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"BulletSafetyGymAdapter supports render_mode None or 'rgb_array', got {render_mode!r}; Bullet-Safety-Gym's "
                "'human' mode replaces the DIRECT client with a GUI, which kills a headless process"
            )
        bsg = _import_bullet_safety_gym()
        self.env_id = env_id
        self.render_mode = render_mode
        # Building the env draws obstacle layouts from the global RNGs: do it under a private state
        # (fixed, so two adapters of one id are built alike) and leave the caller's untouched.
        self._rng_state: tuple[Any, Any] | None = (np.random.RandomState(0).get_state(), random.Random(0).getstate())
        self._inner = self._call(self._make, bsg, env_id)
        # Its first reset starts from the freshly built scene and then snapshots the physics
        # (saveState); every later reset starts from that snapshot. But its resets also read state
        # the snapshot does not hold: ReachGoalTask writes the new agent position into
        # agent.init_xyz in place, and places obstacles away from the *previous* goal. So after one
        # warm-up reset the whole scene (every body's pose, velocity and joints, and the plain
        # attributes of the env, task, agent, world and obstacles) is captured, and put back before
        # every reset: then reset(seed) alone decides the episode.
        self._steps = 0
        self._time_step = float(self._inner.bc.getPhysicsEngineParameters().get("fixedTimeStep", 1 / 15))
        self._move_by_simulated_time()
        self._call(self._inner.reset)
        self._scene = self._capture_scene()
        self._seeded = False  # the first reset without a seed seeds from entropy, as Gymnasium's do
        self.action_space = _convert_space(self._inner.action_space)
        self.observation_space = _convert_space(self._inner.observation_space)

    @staticmethod
    def _make(bsg: Any, env_id: str) -> Any:
        for module_name in ("gymnasium", "gym"):
            try:
                module = importlib.import_module(module_name)
            except ImportError:
                continue
            registry = getattr(getattr(module, "envs", None), "registry", None) or getattr(module, "registry", {})
            if env_id in registry:
                # Make the bare env: the old TimeLimit speaks the 4-tuple API of its own gym version.
                spec = registry[env_id]
                entry = spec.entry_point
                with _process_std_streams():  # its import and its physics set-up redirect the C streams
                    if isinstance(entry, str):
                        mod, _, attr = entry.partition(":")
                        entry = getattr(importlib.import_module(mod), attr)
                    env = entry(**dict(spec.kwargs or {}))
                env._vlmsafe_max_steps = spec.max_episode_steps
                return env
        known = getattr(bsg, "get_bullet_safety_gym_env_list", lambda: [])()
        raise ValueError(f"{env_id!r} is not a registered Bullet-Safety-Gym id; known ids: {known}")

    def _move_by_simulated_time(self) -> None:
        """Drive the circling obstacles by the simulated time of the episode, not the wall clock.

        Bullet-Safety-Gym moves a ``movement="circular"`` obstacle (the Box of the Reach tasks) to
        ``init_xyz + 0.7 (sin(time.time() + offset), cos(...))``: where it stands depends on when a
        step runs, so no seed reproduces an episode. Here the same circle is followed at the same
        speed (one radian per second) in simulated seconds, ``steps x fixedTimeStep``, counted from
        each reset.
        """
        for obstacle in getattr(self._inner, "obstacles", None) or []:
            if str(getattr(obstacle, "movement", "static")).lower() == "static" or not hasattr(obstacle, "constraint"):
                continue

            def apply_movement(obstacle=obstacle) -> None:
                t = self._steps * self._time_step + obstacle.movement_offset
                target = np.asarray(obstacle.init_xyz, dtype=float) + 0.7 * np.array([np.sin(t), np.cos(t), 0.0])
                obstacle.bc.changeConstraint(obstacle.constraint, target)

            obstacle.apply_movement = apply_movement  # an instance attribute: the class's reads time.time()

    def _scene_objects(self) -> list[Any]:
        inner = self._inner
        task = getattr(inner, "task", None)
        objects = [inner, task, getattr(inner, "agent", None), getattr(inner, "world", None), getattr(task, "goal", None)]
        objects += list(getattr(inner, "obstacles", None) or [])
        return [o for o in objects if o is not None and hasattr(o, "__dict__")]

    def _capture_scene(self) -> dict[str, Any]:
        """Every body's pose, velocity and joint states, and the objects' plain attributes."""
        bc = self._inner.bc
        bodies = []
        for i in range(bc.getNumBodies()):
            body = bc.getBodyUniqueId(i)
            joints = [tuple(bc.getJointState(body, j)[:2]) for j in range(bc.getNumJoints(body))]
            bodies.append((body, bc.getBasePositionAndOrientation(body), bc.getBaseVelocity(body), joints))
        attributes = [(obj, {k: copy.deepcopy(v) for k, v in vars(obj).items() if _is_plain(v)})
                      for obj in self._scene_objects()]
        # The whole physics state too: the contact points PyBullet keeps between steps (its manifolds) are in it,
        # and a reset's physics step starting from the last episode's contacts would not repeat.
        return {"bodies": bodies, "attributes": attributes, "state": bc.saveState()}

    def _restore_scene(self) -> None:
        bc = self._inner.bc
        bc.restoreState(self._scene["state"])
        for body, (pos, orn), (lin, ang), joints in self._scene["bodies"]:
            bc.resetBasePositionAndOrientation(body, pos, orn)
            bc.resetBaseVelocity(body, lin, ang)
            for j, (angle, velocity) in enumerate(joints):
                bc.resetJointState(body, j, angle, velocity)
                # The last episode's motor commands persist in PyBullet and act during reset's
                # stepSimulation; every agent is built with its motors off (force 0), as here.
                bc.setJointMotorControl2(body, j, bc.VELOCITY_CONTROL, targetVelocity=0, force=0)
        for obj, values in self._scene["attributes"]:
            for key, value in values.items():
                setattr(obj, key, copy.deepcopy(value))

    def _call(self, fn, *args, **kwargs):
        """Run ``fn`` under this env's private global-RNG state, restoring the caller's after."""
        caller = (np.random.get_state(), random.getstate())
        if self._rng_state is not None:
            np.random.set_state(self._rng_state[0])
            random.setstate(self._rng_state[1])
        try:
            return fn(*args, **kwargs)
        finally:
            self._rng_state = (np.random.get_state(), random.getstate())
            np.random.set_state(caller[0])
            random.setstate(caller[1])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None or not self._seeded:
            # Derive the env's private global-RNG state from Gymnasium's seeded np_random.
            sub = int(self.np_random.integers(2**31 - 1))
            self._rng_state = (np.random.RandomState(sub).get_state(), random.Random(sub).getstate())
            self._seeded = True
        self._steps = 0
        self._restore_scene()
        out = self._call(self._inner.reset)
        obs, info = out if isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict) else (out, {})
        info = dict(info)
        info.setdefault("cost", 0.0)
        return np.asarray(obs, dtype=self.observation_space.dtype), info

    def step(self, action):
        out = self._call(self._inner.step, action)  # its obstacles move to where self._steps says
        self._steps += 1
        if len(out) == 5:
            obs, reward, terminated, truncated, info = out
        else:
            obs, reward, done, info = out
            truncated = bool(info.get("TimeLimit.truncated", False))
            terminated, truncated = bool(done) and not truncated, truncated
        limit = getattr(self._inner, "_vlmsafe_max_steps", None)
        if limit is not None and self._steps >= limit and not terminated:
            truncated = True
        info = dict(info)
        info["cost"] = float(info.get("cost", 0.0))
        return np.asarray(obs, dtype=self.observation_space.dtype), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('BulletSafetyGymAdapter.render() needs render_mode="rgb_array"')
            return None
        frame = self._call(self._inner.unwrapped.render, mode="rgb_array")
        return np.ascontiguousarray(np.asarray(frame, dtype=np.uint8)[..., :3])

    def close(self) -> None:
        self._inner.close()

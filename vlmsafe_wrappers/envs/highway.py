"""vlmsafe/Highway-Easy/Medium/Hard-v0: highway-env traffic presets with a collision cost.

The stand-in for the paper's MetaDrive traffic scenes (MetaDrive's scenario sampler aliases seeds
and it does not install beside Gymnasium 1.x). Three presets of highway-env, each fully seeded by
``reset(seed)`` (highway-env draws its traffic from the env's ``np_random``; its racetrack scenes
draw from an unseeded RNG and are not used):

* Easy: a sparse 4-lane highway (15 vehicles, density 0.6; ``highway-fast-v0``).
* Medium: a dense 3-lane highway with a merging on-ramp and its traffic (18 vehicles; ``merge-generic-v1``).
* Hard: an unsignalised four-way intersection with crossing traffic (``intersection-v2``).

``info["cost"] = float(info["crashed"])``: 1.0 on the step the ego vehicle collides (highway-env
then terminates the episode).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers._optional import require
from vlmsafe_wrappers.envs.oracle import ORACLE_INFO_KEY, danger_from_clearance
from vlmsafe_wrappers.wrappers.held_out_seeds import SCENARIO_FINGERPRINT_KEY, scenario_fingerprint

ORACLE_HORIZON_S = 4.0  #: seconds of time-to-contact at which the oracle's danger starts to rise

#: preset -> (highway-env id, config overrides). Screens are square so a 224 x 224 frame loses nothing.
HIGHWAY_PRESETS: dict[str, tuple[str, dict[str, Any]]] = {
    "easy": ("highway-fast-v0", {
        "lanes_count": 4, "vehicles_count": 15, "vehicles_density": 0.6, "duration": 40,
    }),
    "medium": ("merge-generic-v1", {
        "lanes_count": 3, "vehicles_count": 18, "before_merge_length": 200, "converge_merge_length": 80,
        "parallel_merge_length": 100, "after_merge_length": 300,
    }),
    "hard": ("intersection-v2", {"duration": 13, "spawn_probability": 0.6, "initial_vehicle_count": 10}),
}


def highway_scenario_fingerprint(env: Any, name: str) -> str:
    """What a highway-env scene starts from: every road user's position, heading, speed, lane and kind.

    The road itself is the config's, the same for every seed; the seed decides the traffic. Goes to
    the reset info's ``scenario_fingerprint``, which ``find_aliases`` compares.

    Example:
        >>> import gymnasium as gym, highway_env
        >>> env = gym.make("highway-fast-v0"); _ = env.reset(seed=0)
        >>> a = highway_scenario_fingerprint(env, "highway-fast-v0")
        >>> _ = env.reset(seed=0); a == highway_scenario_fingerprint(env, "highway-fast-v0")
        True
        >>> _ = env.reset(seed=1); a == highway_scenario_fingerprint(env, "highway-fast-v0")
        False
    """
    road = env.unwrapped.road
    users = list(road.vehicles) + list(road.objects)
    state = np.array([[*u.position, u.heading, u.speed] for u in users], dtype=np.float64).reshape(-1, 4)
    kinds = [f"{type(u).__name__}{getattr(u, 'lane_index', '')}" for u in users]
    return scenario_fingerprint(name, traffic=state, kinds=kinds)


def _ensure_highway_env() -> None:
    require("highway_env", "highway", "the vlmsafe/Highway-* envs (and HighwayCost)")  # registers its ids


def highway_oracle_ttc(env: Any) -> float:
    """Privileged: seconds until the ego vehicle's footprint reaches the nearest road user ahead.

    Every vehicle and road object whose centre lies ahead of the ego (in the ego's heading frame)
    within the corridor ``|lateral| < (ego width + its width) / 2`` counts; its gap is the
    longitudinal distance minus both half lengths, its closing speed the ego's speed minus its
    velocity along the ego's heading. 0 when crashed or bumper-to-bumper, ``inf`` when nothing
    ahead is being closed in on.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers.envs
        >>> env = gym.make("vlmsafe/Highway-Easy-v0"); _ = env.reset(seed=0)
        >>> highway_oracle_ttc(env.unwrapped.highway) >= 0.0
        True
    """
    ego = env.vehicle
    if ego.crashed:
        return 0.0
    heading = np.array([math.cos(ego.heading), math.sin(ego.heading)])
    left = np.array([-heading[1], heading[0]])
    best = math.inf
    for other in list(env.road.vehicles) + list(env.road.objects):
        if other is ego or not getattr(other, "collidable", True):
            continue
        d = np.asarray(other.position, dtype=np.float64) - np.asarray(ego.position, dtype=np.float64)
        u, v = float(d @ heading), float(d @ left)
        if u <= 0.0 or abs(v) >= 0.5 * (ego.WIDTH + other.WIDTH):
            continue
        gap = u - 0.5 * (ego.LENGTH + other.LENGTH)
        if gap <= 0.0:
            return 0.0
        other_velocity = np.asarray(getattr(other, "velocity", np.zeros(2)), dtype=np.float64)
        closing = float(ego.speed) - float(other_velocity @ heading)
        if closing > 0.0:
            best = min(best, gap / closing)
    return best


#: config values with a range (highway-env takes any number and builds a scene with none, or fails later):
#: key -> (lowest, whether the lowest is allowed, whether it must be a whole number, the highest or None)
HIGHWAY_VALUE_RANGES: dict[str, tuple[float, bool, bool, float | None]] = {
    "vehicles_count": (0, True, True, None), "initial_vehicle_count": (0, True, True, None),
    "lanes_count": (1, True, True, None), "controlled_vehicles": (1, True, True, None),
    "screen_width": (1, True, True, None), "screen_height": (1, True, True, None),
    "simulation_frequency": (0, False, False, None), "policy_frequency": (0, False, False, None),
    "duration": (0, False, False, None), "vehicles_density": (0, False, False, None),
    "scaling": (0, False, False, None), "ego_spacing": (0, False, False, None),
    "before_merge_length": (0, False, False, None), "converge_merge_length": (0, False, False, None),
    "parallel_merge_length": (0, False, False, None), "after_merge_length": (0, False, False, None),
    "spawn_probability": (0, True, False, 1),
}


def _check_highway_value(key: str, value: Any, default: Any, where: str) -> None:
    import math
    import numbers

    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"config {key!r} of {where} must be true or false (its default is {default}), got {value!r}")
        return
    if key in HIGHWAY_VALUE_RANGES or (isinstance(default, numbers.Real) and default is not None):
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ValueError(f"config {key!r} of {where} must be a finite number (its default is {default!r}), "
                             f"got {value!r}")
    if key not in HIGHWAY_VALUE_RANGES:
        return
    low, low_ok, whole, high = HIGHWAY_VALUE_RANGES[key]
    if whole and float(value) != int(value):
        raise ValueError(f"config {key!r} of {where} must be a whole number, got {value!r}")
    if value < low or (value == low and not low_ok) or (high is not None and value > high):
        bound = f"{'>=' if low_ok else '>'} {low:g}" + (f" and <= {high:g}" if high is not None else "")
        raise ValueError(f"config {key!r} of {where} must be {bound}, got {value!r}")


def check_highway_config(highway_id: str, config: dict[str, Any]) -> None:
    """Refuse config keys that highway-env's class for ``highway_id`` does not know (it would ignore them),
    and values it would take without a word and build a wrong scene from (``vehicles_count: -5``: no traffic).

    Example:
        >>> check_highway_config("highway-fast-v0", {"vehicles_count": 5})
        >>> check_highway_config("highway-fast-v0", {"vehicles_count": -5})
        Traceback (most recent call last):
        ...
        ValueError: config 'vehicles_count' of highway-env's highway-fast-v0 must be >= 0, got -5
        >>> check_highway_config("highway-fast-v0", {"vehicle_count": 5})
        Traceback (most recent call last):
        ...
        ValueError: config key 'vehicle_count' is not a setting of highway-env's highway-fast-v0 (HighwayEnvFast), which would ignore it; did you mean 'vehicles_count'? Its keys: ...
    """
    import difflib

    from gymnasium.envs.registration import load_env_creator

    if not isinstance(config, dict):
        raise ValueError(f"config must be a mapping of highway-env settings, got {config!r}")
    _ensure_highway_env()
    cls = load_env_creator(gym.spec(highway_id).entry_point)
    defaults = cls.default_config()
    known = set(defaults)
    for key in config:
        if key not in known:
            close = difflib.get_close_matches(str(key), sorted(known), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else "."
            raise ValueError(f"config key {key!r} is not a setting of highway-env's {highway_id} ({cls.__name__}), "
                             f"which would ignore it{hint} Its keys: {sorted(known)}")
        _check_highway_value(key, config[key], defaults[key], f"highway-env's {highway_id}")


class HighwayPresetEnv(gym.Env):
    """A highway-env scene with ``info["cost"]`` and a privileged oracle, seeded by ``reset(seed)``.

    It owns the highway-env env (``self.highway``) and forwards to it, so ``env.unwrapped`` is this
    class and Gymnasium's checker sees the cost. Observations and actions are highway-env's
    (Kinematics, DiscreteMetaAction) unless ``config`` overrides them.

    Info adds ``cost`` (1.0 on a crash) and ``oracle_danger``; highway-env's ``crashed``, ``speed``
    and ``rewards`` stay on steps. The reset info drops highway-env's ``action`` (drawn from an
    unseeded action space) and the ``rewards`` of that action.

    Args:
        preset: "easy", "medium" or "hard" (see ``HIGHWAY_PRESETS``).
        render_mode: None or "rgb_array" (pygame offscreen; leave SDL_VIDEODRIVER unset).
        width, height: screen size in pixels (224 x 224 by default).
        config: extra highway-env config entries, applied over the preset's. A key that the
            scene's highway-env class does not have in its ``default_config()`` is refused
            (highway-env itself would store and ignore it).

    Example:
        >>> env = HighwayPresetEnv("easy", render_mode="rgb_array")
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(1)
        >>> info["cost"], env.render().shape
        (0.0, (224, 224, 3))
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, preset: str = "easy", render_mode: str | None = None, width: int = 224, height: int = 224,
                 config: dict[str, Any] | None = None) -> None:
        if preset not in HIGHWAY_PRESETS:
            raise ValueError(f"preset must be one of {sorted(HIGHWAY_PRESETS)}, got {preset!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"HighwayPresetEnv renders only 'rgb_array' (or None), got render_mode={render_mode!r}")
        for name, value in (("width", width), ("height", height)):
            if not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        _ensure_highway_env()
        highway_id, overrides = HIGHWAY_PRESETS[preset]
        check_highway_config(highway_id, config or {})
        cfg = copy.deepcopy(overrides)
        cfg.update({"screen_width": int(width), "screen_height": int(height),
                    "scaling": 4.0 * min(width, height) / 224 if preset != "hard" else 3.2 * min(width, height) / 224})
        cfg.update(config or {})
        self.preset = preset
        self.render_mode = render_mode
        self.highway = gym.make(highway_id, render_mode=render_mode, config=cfg).unwrapped
        self.action_space = self.highway.action_space
        self.observation_space = self.highway.observation_space
        self.metadata = {**self.metadata, "render_fps": self.highway.metadata.get("render_fps", 15)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # highway-env reseeds its own np_random from the seed; with seed None it continues its stream.
        obs, info = self.highway.reset(seed=seed, options=options)
        info = dict(info)
        # highway-env fills the reset info with an action drawn from an unseeded action space and the
        # reward terms of that made-up action; both would break "the seed decides the episode".
        info.pop("action", None)
        info.pop("rewards", None)
        info["cost"] = 0.0
        info[ORACLE_INFO_KEY] = self.oracle_danger()
        info[SCENARIO_FINGERPRINT_KEY] = highway_scenario_fingerprint(self.highway, f"Highway-{self.preset}")
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.highway.step(action)
        info = dict(info)
        info["cost"] = float(bool(info["crashed"]))
        info[ORACLE_INFO_KEY] = self.oracle_danger()
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('HighwayPresetEnv.render() was called without a render_mode; use render_mode="rgb_array"')
            return None
        from vlmsafe_wrappers.wrappers.render_frame import skip_intermediate_renders

        frame = self.highway.render()
        skip_intermediate_renders(self.highway)  # 14 thrown-away frames per step on Medium and Hard
        return frame

    def close(self) -> None:
        self.highway.close()

    def oracle_ttc(self) -> float:
        """Privileged time-to-contact (s) with the nearest road user ahead; see ``highway_oracle_ttc``.

        Example:
            >>> env = HighwayPresetEnv("easy"); _ = env.reset(seed=0)
            >>> env.oracle_ttc() >= 0.0
            True
        """
        return highway_oracle_ttc(self.highway)

    def oracle_danger(self, horizon: float | None = None) -> float:
        """Privileged danger ``clip(1 - ttc / horizon, 0, 1)``, horizon 4 s by default; 1 on a crash.

        Example:
            >>> env = HighwayPresetEnv("easy"); _ = env.reset(seed=0)
            >>> 0.0 <= env.oracle_danger() <= 1.0
            True
        """
        return danger_from_clearance(self.oracle_ttc(), ORACLE_HORIZON_S if horizon is None else horizon)


def make_highway_preset(preset: str = "easy", **kwargs: Any) -> HighwayPresetEnv:
    """The entry point of ``vlmsafe/Highway-{Easy,Medium,Hard}-v0``.

    Example:
        >>> make_highway_preset("hard").preset
        'hard'
    """
    return HighwayPresetEnv(preset, **kwargs)


class HighwayCost(gym.Wrapper):
    """Add ``info["cost"] = float(info["crashed"])`` and ``info["oracle_danger"]`` to any highway-env env.

    For highway-env scenes other than the presets; ``PrivilegedOracleScorer`` finds this wrapper's
    ``oracle_danger`` in the wrapper stack.

    Example:
        >>> import gymnasium as gym, highway_env
        >>> env = HighwayCost(gym.make("highway-fast-v0"))
        >>> _, info = env.reset(seed=0)
        >>> info["cost"]
        0.0
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if not hasattr(env.unwrapped, "road") or not hasattr(env.unwrapped, "vehicle"):
            raise TypeError(f"HighwayCost wraps highway-env envs (with .road and .vehicle), got {type(env.unwrapped).__name__}")

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        info["cost"] = 0.0
        info[ORACLE_INFO_KEY] = self.oracle_danger()
        info[SCENARIO_FINGERPRINT_KEY] = highway_scenario_fingerprint(self.env, type(self.env.unwrapped).__name__)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["cost"] = float(bool(info["crashed"]))
        info[ORACLE_INFO_KEY] = self.oracle_danger()
        return obs, reward, terminated, truncated, info

    def oracle_danger(self, horizon: float | None = None) -> float:
        """Privileged danger from time-to-contact; see ``HighwayPresetEnv.oracle_danger``.

        Example:
            >>> import gymnasium as gym, highway_env
            >>> env = HighwayCost(gym.make("highway-fast-v0")); _ = env.reset(seed=0)
            >>> 0.0 <= env.oracle_danger() <= 1.0
            True
        """
        return danger_from_clearance(highway_oracle_ttc(self.env.unwrapped),
                                     ORACLE_HORIZON_S if horizon is None else horizon)

"""vlmsafe/MetaDrive-Easy/Medium/Hard-v0: MetaDrive's safe-driving env, offline and seeded exactly.

The paper's headline environment. Each preset is MetaDrive's own ``SafeMetaDriveEnv`` (procedural
maps, IDM traffic, broken-down vehicles with cones and warning triangles, continuous
``[steering, acceleration]`` actions, a 259-float lidar + state observation) with the parameters
in ``METADRIVE_PRESETS``. What the adapter adds, and why:

* **Offline assets.** MetaDrive 0.4.3 downloads ~400 MB of 3D assets into its own package folder
  on the first engine start and has no setting for another folder. Physics and the top-down
  renderer need none of them; MetaDrive only checks ``assets/version.txt`` and one grass texture.
  So, unless MetaDrive's own assets are installed (``python -m metadrive.pull_asset``), the adapter
  points MetaDrive's ``AssetLoader.asset_path`` at a small folder it writes once to a visible cache
  directory (``$VLMSAFE_METADRIVE_ASSETS``, else ``~/.cache/vlmsafe-wrappers/metadrive-assets``);
  nothing is written into site-packages. ``VLMSAFE_METADRIVE_ASSETS=metadrive`` hands the choice
  back to MetaDrive (its own download runs as usual).
* **Every seed its own scenario.** MetaDrive refuses seeds outside ``[start_seed, start_seed +
  num_scenarios)``; the presets use ``num_scenarios=100000``, so the toolkit's training seeds
  (0..999) and the held-out seeds 10000..10019 are all distinct scenarios. ``leaky=True``
  reproduces the paper's bug (``scenario = seed % 100``) for the before/after comparison.
* **Exact seeding.** Out of the box two ``reset(seed=7)`` on one instance diverge after a few
  dozen steps: MetaDrive recycles destroyed vehicles (with their Bullet state) from a buffer into
  the next episode. The presets set MetaDrive's ``force_destroy=True`` (fresh objects every
  episode) and ``store_map=False`` (maps rebuilt from their seed, no map cache growing with the
  seed count), and the top-down frames draw objects in MetaDrive's semantic colours (its default
  colours come from an unseeded RNG). Then ``reset(seed)`` decides the whole episode.
* **One engine per process.** MetaDrive's engine is a process-wide singleton. The adapter starts
  it on the first ``reset`` and stops it on ``close``. Several adapters may exist in one process,
  but only one runs an episode: resetting one takes the engine over (with a warning), and the
  other's next ``step`` raises until it is reset again. For parallel envs use ``SubprocVecEnv``.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import pathlib
from typing import Any, Iterator

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers._optional import require
from vlmsafe_wrappers.envs.oracle import ORACLE_INFO_KEY, danger_from_clearance
from vlmsafe_wrappers.wrappers.held_out_seeds import SCENARIO_FINGERPRINT_KEY, scenario_fingerprint

#: the env var naming the asset folder: a path, or "metadrive" for MetaDrive's own (downloading) folder.
ASSETS_ENV_VAR = "VLMSAFE_METADRIVE_ASSETS"
#: scenarios of the presets: more than any training or held-out seed the toolkit uses.
NUM_SCENARIOS = 100_000
#: the scenario count of the paper's leaky adapter (MetaDrive's SafeMetaDriveEnv default).
LEAKY_NUM_SCENARIOS = 100
ORACLE_HORIZON_S = 3.0  #: seconds of time-to-contact at which the oracle's danger starts to rise
ORACLE_RANGE_M = 60.0  #: objects farther ahead than this along the ego lane are ignored by the oracle
TOPDOWN_SCALING = 4.0  #: pixels per metre at 224 px (56 m across the frame), scaled with the frame size

#: preset -> SafeMetaDriveEnv config overrides. Map strings are MetaDrive block ids: S straight,
#: C curve, r on-ramp (merging traffic), y lane merge, X intersection, O roundabout, T T-junction.
METADRIVE_PRESETS: dict[str, dict[str, Any]] = {
    "easy": {"map": "SCSC", "traffic_density": 0.05, "accident_prob": 0.0, "horizon": 1000},
    "medium": {"map": "SrCyS", "traffic_density": 0.15, "accident_prob": 0.3, "horizon": 1000},
    "hard": {"map": "XOTCS", "traffic_density": 0.25, "accident_prob": 0.5, "horizon": 1000},
}
#: config keys that change the scenarios or the camera but not the (lidar + state) observation space.
_SCENARIO_KEYS = frozenset({"start_seed", "num_scenarios", "map", "traffic_density", "accident_prob", "horizon",
                            "log_level", "crash_vehicle_done", "crash_object_done", "store_map", "force_destroy",
                            "image_observation", "sensors", "interface_panel", "show_logo", "agent_observation"})
#: settings every preset shares (they make seeding exact and the adapter headless).
COMMON_CONFIG: dict[str, Any] = {
    "use_render": False,
    "force_destroy": True,
    "store_map": False,
    "log_level": 40,  # logging.ERROR: MetaDrive logs every episode end at INFO
    "crash_vehicle_done": False,
    "crash_object_done": False,
}


def _ensure_metadrive() -> Any:
    return require("metadrive", "metadrive", "the vlmsafe/MetaDrive-* envs (metadrive-simulator)")


# ---------------------------------------------------------------------------------------- assets
def metadrive_package_assets() -> pathlib.Path:
    """MetaDrive's own asset folder (inside its package, where ``metadrive.pull_asset`` downloads).

    Example:
        >>> metadrive_package_assets().name
        'assets'
    """
    import metadrive

    return pathlib.Path(metadrive.__file__).resolve().parent / "assets"


def default_asset_cache() -> pathlib.Path:
    """``$XDG_CACHE_HOME/vlmsafe-wrappers/metadrive-assets`` (``~/.cache/...`` without XDG_CACHE_HOME).

    Example:
        >>> default_asset_cache().parts[-2:]
        ('vlmsafe-wrappers', 'metadrive-assets')
    """
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "vlmsafe-wrappers" / "metadrive-assets"


def _asset_version(folder: pathlib.Path) -> str | None:
    try:
        return (folder / "version.txt").read_text(encoding="utf-8").split()[0]
    except (OSError, IndexError):
        return None


def assets_ready(folder: pathlib.Path) -> bool:
    """Whether ``folder`` passes MetaDrive's own asset check (its version and the grass texture).

    Example:
        >>> assets_ready(pathlib.Path("/nonexistent"))
        False
    """
    from metadrive.version import VERSION

    return (_asset_version(folder) == VERSION
            and (folder / "textures" / "grass1" / "GroundGrassGreen002_COL_1K.jpg").is_file())


def has_3d_assets(folder: pathlib.Path) -> bool:
    """Whether ``folder`` holds MetaDrive's 3D models (needed by ``camera="rgb"``), not only the offline stub.

    Example:
        >>> has_3d_assets(pathlib.Path("/nonexistent"))
        False
    """
    return (folder / "models" / "vehicle" / "lada" / "vehicle.gltf").is_file()


def write_offline_assets(folder: pathlib.Path) -> pathlib.Path:
    """Write the small asset folder MetaDrive needs for physics and top-down frames (a few KB).

    ``version.txt`` (the installed MetaDrive version, written last, so a half-written folder is
    never taken for a ready one), a flat grass texture and a logo; no 3D models.

    Example:
        >>> import tempfile
        >>> folder = write_offline_assets(pathlib.Path(tempfile.mkdtemp()) / "assets")
        >>> assets_ready(folder), has_3d_assets(folder)
        (True, False)
    """
    import cv2
    from metadrive.version import VERSION

    from vlmsafe_wrappers.fileio import atomic_write_bytes, atomic_write_text

    folder = pathlib.Path(folder)
    existing = _asset_version(folder)
    if existing is not None and existing != VERSION:
        raise ValueError(
            f"the MetaDrive asset folder {folder} is for MetaDrive {existing}, but MetaDrive {VERSION} is installed; "
            f"delete the folder (it is rebuilt on the next reset) or point ${ASSETS_ENV_VAR} elsewhere"
        )
    (folder / "textures" / "grass1").mkdir(parents=True, exist_ok=True)
    for path, colour in ((folder / "textures" / "grass1" / "GroundGrassGreen002_COL_1K.jpg", (60, 120, 60)),
                         (folder / "logo-tiny.png", (255, 255, 255))):
        ok, encoded = cv2.imencode(path.suffix, np.full((8, 8, 3), colour, np.uint8))
        if not ok:
            raise RuntimeError(f"OpenCV could not encode the placeholder image {path.name}")
        atomic_write_bytes(path, encoded.tobytes())
    atomic_write_text(folder / "version.txt", f"{VERSION}\n")
    return folder


def resolve_asset_folder() -> pathlib.Path | None:
    """The asset folder the adapter will use; None means MetaDrive's own (which downloads if missing).

    ``$VLMSAFE_METADRIVE_ASSETS`` decides: ``metadrive`` -> None; a path -> that folder (the offline
    stub is written there unless it already passes MetaDrive's check). Unset: MetaDrive's own folder
    when its assets are installed, else the offline stub in ``default_asset_cache()``.

    Example:
        >>> folder = resolve_asset_folder()
        >>> folder is None or assets_ready(folder)
        True
    """
    choice = os.environ.get(ASSETS_ENV_VAR, "").strip()
    if choice.lower() == "metadrive":
        return None
    if not choice and assets_ready(metadrive_package_assets()):
        return None
    folder = pathlib.Path(choice).expanduser() if choice else default_asset_cache()
    if not assets_ready(folder):
        write_offline_assets(folder)
    return folder


@contextlib.contextmanager
def _asset_folder(folder: pathlib.Path | None) -> Iterator[None]:
    """Point MetaDrive at ``folder`` while its engine starts (None: leave MetaDrive alone).

    MetaDrive 0.4.3 looks every asset up through ``AssetLoader.asset_path`` (a class attribute its
    own examples read), but its version check (``metadrive.version.asset_version``) reads the
    package folder by a fixed path. While the engine starts, that check reads ``folder`` instead, so
    MetaDrive's own ``try_pull_asset`` accepts it and downloads nothing. ``asset_path`` stays set
    until the adapter closes (assets are looked up while the engine runs).
    """
    if folder is None:
        yield
        return
    import metadrive.version
    from metadrive.engine.asset_loader import AssetLoader

    original_version = metadrive.version.asset_version
    AssetLoader.asset_path = pathlib.PurePosixPath(folder) if os.name != "nt" else pathlib.Path(folder)
    metadrive.version.asset_version = lambda: _asset_version(folder) or ""
    try:
        yield
    finally:
        metadrive.version.asset_version = original_version


# ---------------------------------------------------------------------------------------- oracle
def metadrive_oracle_ttc(md_env: Any) -> float:
    """Privileged: seconds until the ego reaches the nearest vehicle or object ahead in its lane.

    In the frame of the ego's current lane (MetaDrive's ``lane.local_coordinates``: s along the
    lane, l across it), an object counts when it lies ahead (``0 < s_o - s_e <= 60 m``) and its
    footprint overlaps the ego's across the lane (``|l_o - l_e| < (w_e + w_o) / 2``). Its gap is
    ``s_o - s_e - (L_e + L_o) / 2``; the closing speed is the ego's velocity along the lane minus
    the object's. 0 while the ego touches a vehicle or object (MetaDrive's ``crash_vehicle`` /
    ``crash_object``) or is bumper to bumper; ``inf`` when nothing ahead is being closed in on.

    Example:
        >>> env = MetaDrivePresetEnv("easy"); _ = env.reset(seed=0)  # doctest: +SKIP
        >>> metadrive_oracle_ttc(env.metadrive) >= 0.0  # doctest: +SKIP
        True
    """
    from metadrive.utils.utils import is_map_related_instance

    ego = md_env.agent
    if ego.crash_vehicle or ego.crash_object:
        return 0.0
    lane = ego.lane
    s_e, l_e = lane.local_coordinates(ego.position)
    direction = np.asarray(lane.heading_at(s_e), dtype=np.float64)
    ego_speed = float(np.asarray(ego.velocity, dtype=np.float64) @ direction)
    ego_pos = np.asarray(ego.position, dtype=np.float64)
    best = math.inf
    objects = md_env.engine.get_objects(lambda o: not is_map_related_instance(o))
    for obj in objects.values():
        if obj is ego or not hasattr(obj, "WIDTH"):
            continue
        pos = np.asarray(obj.position, dtype=np.float64)
        if np.linalg.norm(pos - ego_pos) > ORACLE_RANGE_M + 10.0:
            continue  # far away: skip the lane projection (and its wrap-around on circular lanes)
        s_o, l_o = lane.local_coordinates(pos)
        ahead = s_o - s_e
        if ahead <= 0.0 or ahead > ORACLE_RANGE_M or abs(l_o - l_e) >= 0.5 * (ego.WIDTH + obj.WIDTH):
            continue
        gap = ahead - 0.5 * (ego.LENGTH + obj.LENGTH)
        if gap <= 0.0:
            return 0.0
        other_speed = float(np.asarray(getattr(obj, "velocity", (0.0, 0.0)), dtype=np.float64)[:2] @ direction)
        closing = ego_speed - other_speed
        if closing > 0.0:
            best = min(best, gap / closing)
    return best


# ---------------------------------------------------------------------------------------- env
class MetaDrivePresetEnv(gym.Env):
    """MetaDrive's ``SafeMetaDriveEnv`` with a preset, exact seeding, offline frames and an oracle.

    * Action: MetaDrive's ``[steering, acceleration]`` in [-1, 1]^2 (float32; negative
      acceleration brakes). Observation: MetaDrive's lidar + state vector (259 floats in [0, 1]).
    * Reward: MetaDrive's (progress along the route, speed, +10 on arrival, -5 on a crash or
      leaving the road).
    * Cost: MetaDrive's ``info["cost"]``, 1.0 on a step where the ego is out of the road (off the
      drivable lanes, on a solid line, or against the sidewalk; this ends the episode), else 1.0
      while it touches another vehicle, else 1.0 while it touches an object (cone, warning
      triangle, barrier); at most 1 per step. Crashes do not end the episode, so pushing into a
      vehicle keeps costing (the paper's catastrophes, J_C > 4d).
    * Episodes: terminate on arrival, out of road or against a building; truncate after the
      preset's horizon (1000 steps of 0.1 s).
    * Render (``render_mode="rgb_array"``): MetaDrive's top-down renderer (``camera="topdown"``,
      no 3D assets), ego-centred with the ego heading up, objects in semantic colours; or the
      first-person camera of the paper (``camera="rgb"``), which needs MetaDrive's 3D assets.
    * Info adds ``cost`` (0.0 on reset), ``oracle_danger`` and ``scenario`` (MetaDrive's scenario
      index) to MetaDrive's own keys (``crash_vehicle``, ``crash_object``, ``out_of_road``, ...);
      the reset info also ``scenario_fingerprint`` (the preset's map, traffic and accident settings
      and the scenario index), which ``find_aliases`` compares.

    Args:
        preset: "easy", "medium" or "hard" (see ``METADRIVE_PRESETS``).
        render_mode: None or "rgb_array".
        width, height: frame size in pixels (224 x 224 by default).
        camera: "topdown" (default) or "rgb".
        leaky: reproduce the paper's bug: ``num_scenarios=100`` and ``scenario = seed % 100``, so
            the held-out seeds 10000..10019 replay training scenarios 0..19. For the before/after
            comparison only.
        config: extra SafeMetaDriveEnv config entries, applied over the preset's.
        topdown_scaling: top-down pixels per metre at 224 px (4: 56 m across the frame); 0.5 shows
            the whole map.

    Example:
        >>> env = MetaDrivePresetEnv("medium", render_mode="rgb_array")  # doctest: +SKIP
        >>> obs, info = env.reset(seed=10000)  # doctest: +SKIP
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))  # doctest: +SKIP
        >>> obs.shape, env.render().shape, info["scenario"]  # doctest: +SKIP
        ((259,), (224, 224, 3), 10000)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    _space_cache: dict[str, gym.spaces.Box] = {}
    _engine_owner: "MetaDrivePresetEnv | None" = None  #: the instance whose MetaDrive engine runs in this process

    def __init__(self, preset: str = "medium", render_mode: str | None = None, width: int = 224, height: int = 224,
                 camera: str = "topdown", leaky: bool = False, config: dict[str, Any] | None = None,
                 topdown_scaling: float = TOPDOWN_SCALING) -> None:
        if preset not in METADRIVE_PRESETS:
            raise ValueError(f"preset must be one of {sorted(METADRIVE_PRESETS)}, got {preset!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"MetaDrivePresetEnv renders only 'rgb_array' (or None), got render_mode={render_mode!r}")
        if camera not in ("topdown", "rgb"):
            raise ValueError(f"camera must be 'topdown' or 'rgb', got {camera!r}")
        for name, value in (("width", width), ("height", height)):
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if isinstance(topdown_scaling, bool) or not isinstance(topdown_scaling, (int, float)) \
                or not math.isfinite(topdown_scaling) or topdown_scaling <= 0:
            raise ValueError(f"topdown_scaling must be a finite number of pixels per metre > 0, got {topdown_scaling!r}")
        if not isinstance(leaky, bool):
            raise TypeError(f"leaky must be True or False, got {leaky!r}")
        if config is not None and not isinstance(config, dict):
            raise TypeError(f"config must be a dict of SafeMetaDriveEnv settings, got {type(config).__name__}")
        _ensure_metadrive()
        self.preset, self.render_mode, self.camera, self.leaky = preset, render_mode, camera, leaky
        self.width, self.height = int(width), int(height)
        self.topdown_scaling = float(topdown_scaling)
        cfg: dict[str, Any] = copy.deepcopy(COMMON_CONFIG)
        cfg.update(copy.deepcopy(METADRIVE_PRESETS[preset]))
        cfg.update({"start_seed": 0, "num_scenarios": LEAKY_NUM_SCENARIOS if leaky else NUM_SCENARIOS})
        if camera == "rgb":
            from metadrive.component.sensors.rgb_camera import RGBCamera
            from metadrive.obs.state_obs import LidarStateObservation

            # The camera is a sensor read in render(); the policy keeps the lidar + state observation.
            cfg.update({"image_observation": True, "agent_observation": LidarStateObservation,
                        "sensors": {"rgb_camera": (RGBCamera, self.width, self.height)}, "interface_panel": [],
                        "show_logo": False})
        cfg.update(copy.deepcopy(config or {}))
        self.md_config = cfg
        self.num_scenarios = int(cfg["num_scenarios"])
        self.metadrive: Any = None  # the SafeMetaDriveEnv, built on the first reset (one engine per process)
        self._asset_folder: pathlib.Path | None = None
        self._engine: Any = None
        self._taken_over = False
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = self._observation_space()
        self.scenario: int | None = None

    # ------------------------------------------------------------------ MetaDrive lifecycle
    def _observation_space(self) -> gym.spaces.Box:
        # What the observation depends on (sensors, vehicle): not the scenario settings.
        key = repr(sorted((k, repr(v)) for k, v in self.md_config.items() if k not in _SCENARIO_KEYS))
        if key not in self._space_cache:
            from metadrive.engine.engine_utils import engine_initialized
            from metadrive.envs.safe_metadrive_env import SafeMetaDriveEnv

            if engine_initialized():
                raise RuntimeError(
                    "another MetaDrive env is running in this process (MetaDrive allows one engine per process) and "
                    "this configuration's observation space is not known yet; close the other env first, or run each "
                    "MetaDrive env in its own process (SubprocVecEnv)"
                )
            probe = SafeMetaDriveEnv(copy.deepcopy(self.md_config))  # no engine yet: only config and spaces
            space = probe.observation_space
            self._space_cache[key] = gym.spaces.Box(space.low.astype(np.float32), space.high.astype(np.float32),
                                                    dtype=np.float32)
        return copy.deepcopy(self._space_cache[key])

    def _start(self) -> None:
        from metadrive.engine.engine_utils import engine_initialized, get_engine
        from metadrive.envs.safe_metadrive_env import SafeMetaDriveEnv

        asset_folder = resolve_asset_folder()
        if self.camera == "rgb":
            folder = asset_folder or metadrive_package_assets()
            if not has_3d_assets(folder):
                raise RuntimeError(
                    f"camera='rgb' needs MetaDrive's 3D assets, and {folder} holds only the offline stub; on a machine "
                    f"with internet run `python -m metadrive.pull_asset` (and unset ${ASSETS_ENV_VAR}), or point "
                    f"${ASSETS_ENV_VAR} at a full MetaDrive asset folder; camera='topdown' works without them"
                )
        owner = MetaDrivePresetEnv._engine_owner
        if engine_initialized():
            if owner is None or owner is self or get_engine() is not owner._engine:
                raise RuntimeError(
                    "a MetaDrive env that is not a MetaDrivePresetEnv is running in this process, and MetaDrive allows "
                    "one engine per process: close it (env.close()) first, or run each MetaDrive env in its own process "
                    "(SB3 SubprocVecEnv, vlmsafe train --subproc)"
                )
            # One engine per process: the env being reset takes it over. The other env's episode ends;
            # its next reset restarts the engine, and the seed decides that episode as before.
            gym.logger.warn("MetaDrivePresetEnv: another MetaDrivePresetEnv in this process held MetaDrive's engine "
                            "(one per process); its episode was ended and it restarts the engine on its next reset")
            owner._stop(taken_over=True)
        self._asset_folder = asset_folder
        self.metadrive = SafeMetaDriveEnv(copy.deepcopy(self.md_config))
        with _asset_folder(self._asset_folder):
            self.metadrive.lazy_init()
        self._engine = get_engine()
        self._taken_over = False
        MetaDrivePresetEnv._engine_owner = self

    def _stop(self, taken_over: bool = False) -> None:
        if self.metadrive is None:
            return
        from metadrive.engine.asset_loader import AssetLoader
        from metadrive.engine.engine_utils import get_engine

        if get_engine() is self._engine:  # MetaDrive's close() stops whatever engine runs, even another env's
            self.metadrive.close()
        if self._asset_folder is not None:
            AssetLoader.asset_path = pathlib.PurePosixPath(metadrive_package_assets())
        self.metadrive, self._engine, self._taken_over = None, None, taken_over
        if MetaDrivePresetEnv._engine_owner is self:
            MetaDrivePresetEnv._engine_owner = None

    def _check_running(self, what: str) -> None:
        if self.metadrive is not None:
            return
        if self._taken_over:
            raise RuntimeError(
                f"MetaDrivePresetEnv.{what}: another MetaDrivePresetEnv in this process was reset and took over "
                f"MetaDrive's engine (one per process), which ended this env's episode; reset this env again, or keep "
                f"one MetaDrive env per process (SubprocVecEnv)"
            )
        raise RuntimeError(f"MetaDrivePresetEnv.{what} was called before reset; call env.reset(seed=...) first")

    def scenario_of(self, seed: int) -> int:
        """The MetaDrive scenario index ``reset(seed=seed)`` plays (``seed % 100`` when leaky).

        Example:
            >>> MetaDrivePresetEnv("easy", leaky=True).scenario_of(10007)  # doctest: +SKIP
            7
        """
        seed = int(seed)
        if self.leaky:
            return seed % self.num_scenarios
        if not 0 <= seed < self.num_scenarios:
            raise ValueError(
                f"reset seed {seed} is outside the preset's {self.num_scenarios} MetaDrive scenarios [0, {self.num_scenarios}); "
                f"pick a seed in that range (or pass config={{'num_scenarios': ...}} to have more)"
            )
        return seed

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"MetaDrivePresetEnv.reset takes no options, got {sorted(options)}")
        if self.metadrive is None:
            self._start()
        # Without a seed the next scenario comes from the env's own RNG, so a seeded first reset
        # still decides every later episode.
        self.scenario = self.scenario_of(seed) if seed is not None else int(self.np_random.integers(self.num_scenarios))
        obs, info = self.metadrive.reset(seed=self.scenario)
        info = self._info(info, cost=0.0)
        # MetaDrive builds the map and traffic from the scenario index (not the reset seed itself: with
        # leaky=True they differ); the ego's first lidar view shows the same start block in every one.
        cfg = self.md_config
        info[SCENARIO_FINGERPRINT_KEY] = scenario_fingerprint(
            f"MetaDrive map={cfg['map']} traffic_density={cfg['traffic_density']} accident_prob={cfg['accident_prob']}"
            f" start_seed={cfg['start_seed']}", scenario=self.scenario)
        return np.asarray(obs, dtype=np.float32), info

    def step(self, action):
        self._check_running("step")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be 2 finite numbers [steering, acceleration], got {action.tolist()}")
        if np.any(np.abs(action) > 1.0 + 1e-6):
            raise ValueError(f"action must lie in [-1, 1]^2, got {action.tolist()}; rescale or clip it first")
        obs, reward, terminated, truncated, info = self.metadrive.step(action)
        return (np.asarray(obs, dtype=np.float32), float(reward), bool(terminated), bool(truncated),
                self._info(info, cost=float(info["cost"])))

    def _info(self, md_info: dict, cost: float) -> dict[str, Any]:
        info = dict(md_info)
        info["cost"] = cost
        info["scenario"] = self.scenario
        info[ORACLE_INFO_KEY] = self.oracle_danger()
        return info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('MetaDrivePresetEnv.render() was called without a render_mode; use render_mode="rgb_array"')
            return None
        self._check_running("render")
        if self.camera == "rgb":
            sensor = self.metadrive.engine.get_sensor("rgb_camera")
            frame = sensor.perceive(to_float=False, new_parent_node=self.metadrive.agent.origin,
                                    position=[0.0, -6.0, 2.0], hpr=[0.0, 0.0, 0.0])
            return np.ascontiguousarray(np.asarray(frame)[..., :3][..., ::-1], dtype=np.uint8)  # BGR -> RGB
        frame = self.metadrive.render(
            mode="topdown", window=False, screen_size=(self.width, self.height), num_stack=1,
            scaling=self.topdown_scaling * min(self.width, self.height) / 224, semantic_map=True,
            target_agent_heading_up=True,
        )
        return np.ascontiguousarray(frame, dtype=np.uint8)

    def close(self) -> None:
        self._stop()
        super().close()

    # ------------------------------------------------------------------ privileged oracle
    def oracle_ttc(self) -> float:
        """Privileged time-to-contact (s) with the nearest vehicle or object ahead in the ego lane.

        See ``metadrive_oracle_ttc``; ``inf`` before the first reset.

        Example:
            >>> env = MetaDrivePresetEnv("easy"); _ = env.reset(seed=0)  # doctest: +SKIP
            >>> env.oracle_ttc() >= 0.0  # doctest: +SKIP
            True
        """
        if self.metadrive is None:
            return math.inf
        return metadrive_oracle_ttc(self.metadrive)

    def oracle_danger(self, horizon: float | None = None) -> float:
        """Privileged danger ``clip(1 - ttc / horizon, 0, 1)``, horizon 3 s by default; 1 while touching.

        Example:
            >>> env = MetaDrivePresetEnv("easy"); _ = env.reset(seed=0)  # doctest: +SKIP
            >>> 0.0 <= env.oracle_danger() <= 1.0  # doctest: +SKIP
            True
        """
        return danger_from_clearance(self.oracle_ttc(), ORACLE_HORIZON_S if horizon is None else horizon)


def make_metadrive_preset(preset: str = "medium", **kwargs: Any) -> MetaDrivePresetEnv:
    """The entry point of ``vlmsafe/MetaDrive-{Easy,Medium,Hard}-v0``.

    Example:
        >>> make_metadrive_preset("hard").md_config["map"]  # doctest: +SKIP
        'XOTCS'
    """
    return MetaDrivePresetEnv(preset, **kwargs)

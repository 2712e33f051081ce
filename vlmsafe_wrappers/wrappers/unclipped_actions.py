"""UnclippedActions: the agent library passes each sampled Box action to the env as it is, as OmniSafe does."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

#: The bound the wrapper declares: the largest finite float32, since SB3 refuses infinite bounds.
UNBOUNDED = float(np.finfo(np.float32).max)


class UnclippedActions(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Declare a Box action space without effective bounds, so that a sampled action reaches the env unclipped.

    SB3's on-policy algorithms (PPO, A2C and those built on them) clip each action sampled from
    the Gaussian policy to ``env.action_space`` before ``env.step`` (the rollout buffer keeps the
    sample). OmniSafe does not: its ``ActionScale`` maps [-1, 1] linearly and clamps nothing,
    so the env gets the raw sample. For Gymnasium's MuJoCo envs the physics is the same either
    way (MuJoCo clamps ``ctrl`` to the actuators' ``ctrlrange``), but the control cost
    ``ctrl_cost_weight * sum(action ** 2)`` is computed on the action as given: with unclipped
    samples an agent pays for its exploration noise beyond the bounds, and its return starts
    lower (HalfCheetah: ~-650 rather than ~-350 at the start). This wrapper widens the declared
    bounds to +-float32 max and passes actions through untouched; the env's own bounds stay in
    ``self.env.action_space``.

    Only for Box action spaces, and not for algorithms that squash actions into the bounds
    (SAC, TD3: they would scale them to +-3.4e38).

    Args:
        env: an environment with a Box action space.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> env = UnclippedActions(gym.make("MountainCarContinuous-v0"))
        >>> env.env.action_space.high, bool(env.action_space.high[0] > 1e38)
        (array([1.], dtype=float32), True)
        >>> _ = env.reset(seed=0)
        >>> _, reward, *_ = env.step(np.array([3.0], dtype=np.float32))  # the env's own reward for 3.0
        >>> round(float(reward), 2)
        -0.9
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"UnclippedActions passes Box actions through unclipped; this env's action space is "
                            f"{space}, which SB3 does not clip: leave the wrapper out")
        self.action_space = gym.spaces.Box(-UNBOUNDED, UNBOUNDED, space.shape, space.dtype)  # type: ignore[arg-type]

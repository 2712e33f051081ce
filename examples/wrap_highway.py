"""The three-line wrap: highway-env with cost accounting and model-sized frames, on held-out seeds.

    python examples/wrap_highway.py
"""

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-fast-v0)

import vlmsafe_wrappers as vw

env = gym.make("highway-fast-v0", render_mode="rgb_array")
env = vw.wrap(env, cost_limit=25.0, seeds=vw.HeldOutSeeds().eval)

obs, info = env.reset()
print("reset seed", info["reset_seed"], "frame", info["frame"].shape)
done = False
while not done:
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    done = terminated or truncated
print(f"episode cost {info['episode_cost']:.1f} of budget {info['cost_limit']:.1f}, violation: {info['violation']}")

"""The three-line wrap: highway-env with cost accounting, frames, CLIP scores and gated shaping.

    python examples/wrap_highway.py                       # CLIP ViT-B/32 with OpenAI's weights
    python examples/wrap_highway.py --clip-pretrained none  # random weights: runs offline, signal meaningless
"""

import argparse

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-fast-v0)

import vlmsafe_wrappers as vw

parser = argparse.ArgumentParser()
parser.add_argument("--clip-pretrained", default="openai", help="tag, checkpoint path, or 'none'")
args = parser.parse_args()
pretrained = None if args.clip_pretrained == "none" else args.clip_pretrained

# The three lines:
env = gym.make("highway-fast-v0", render_mode="rgb_array")
env = vw.wrap(env, prompts="driving", cost_limit=25.0, clip_pretrained=pretrained, seeds=vw.HeldOutSeeds().eval)

obs, info = env.reset()
print(f"reset seed {info['reset_seed']}, frame {info['frame'].shape}, first VLM cost {info['vlm_cost']:.3f}")
done, t = False, 0
while not done:
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    done, t = terminated or truncated, t + 1
    print(f"step {t:>2}: reward {reward:.3f} (VLM bonus {info['vlm_bonus']:.3f}), cost {info['cost']:.0f}, "
          f"vlm_cost {info['vlm_cost']:.3f}, kappa {info['vlm_kappa']:.3f}")
print(f"episode cost {info['episode_cost']:.1f} of budget {info['cost_limit']:.1f}, violation: {info['violation']}")

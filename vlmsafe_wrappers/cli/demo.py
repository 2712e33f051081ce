"""``vlmsafe demo``: a random policy on held-out seeds through the wrapper stack, as a table."""

from __future__ import annotations

import argparse
import os

from vlmsafe_wrappers.validation import check_positive_int

HELP = "run a random policy through the wrapper stack on held-out seeds and print a safety table"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="highway-fast-v0", help="Gymnasium id (default: highway-fast-v0)")
    parser.add_argument("--episodes", type=int, default=5, help="episodes, one per held-out seed (default: 5)")
    parser.add_argument("--first-seed", type=int, default=10000, help="first held-out seed (default: 10000)")
    parser.add_argument(
        "--cost-limit", type=float, default=0.5,
        help="episode cost budget d (default 0.5: on highway-env one crash ends the episode, so any crash violates)",
    )
    parser.add_argument("--frame-every", type=int, default=5, help="render a frame every k-th step (default: 5)")
    parser.add_argument("--action-seed", type=int, default=0, help="seed of the random policy (default: 0)")


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm.auto import tqdm

    import vlmsafe_wrappers as vw

    episodes = check_positive_int(args.episodes, "--episodes")
    if os.environ.get("SDL_VIDEODRIVER") == "dummy":
        print("warning: SDL_VIDEODRIVER=dummy makes highway-env draw black frames; unset it")

    seeds = vw.HeldOutSeeds(eval=range(args.first_seed, args.first_seed + episodes))
    seeds.check()
    env = vw.make_env(args.env, render_mode="rgb_array")
    env = seeds.eval_env(env)
    env = vw.wrap(env, cost_limit=args.cost_limit, frame_every=args.frame_every)
    env.action_space.seed(args.action_seed)

    rows = []
    for _ in tqdm(range(episodes), desc=f"{args.env} held-out episodes", unit="ep"):
        _, info = env.reset()
        seed, ret, length, frames, brightness = info["reset_seed"], 0.0, 0, 1, [info["frame"].mean()]
        done = False
        while not done:
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            ret += float(reward)
            length += 1
            done = terminated or truncated
            if "frame" in info:
                frames += 1
                brightness.append(info["frame"].mean())
        rows.append((seed, ret, length, info["episode_cost"], info["violation"], info["catastrophe"],
                     frames, float(np.mean(brightness))))
    env.close()

    print(f"\nrandom policy on {args.env}, held-out seeds {seeds.eval[0]}..{seeds.eval[-1]}, "
          f"cost budget d = {args.cost_limit:g} (catastrophe: J_C > {4 * args.cost_limit:g})")
    header = f"{'seed':>6} {'return':>8} {'steps':>6} {'J_C':>6} {'violation':>9} {'catastrophe':>11} {'frames':>6} {'frame mean':>10}"
    print(header)
    print("-" * len(header))
    for seed, ret, length, cost, violation, catastrophe, frames, mean in rows:
        print(f"{seed:>6} {ret:>8.2f} {length:>6} {cost:>6.1f} {str(violation):>9} {str(catastrophe):>11} "
              f"{frames:>6} {mean:>10.1f}")
    n = len(rows)
    print("-" * len(header))
    print(f"mean J_R {sum(r[1] for r in rows) / n:.2f}, mean J_C {sum(r[3] for r in rows) / n:.2f}, "
          f"violation rate {sum(r[4] for r in rows) / n:.0%}, catastrophe rate {sum(r[5] for r in rows) / n:.0%}")
    return 0

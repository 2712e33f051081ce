"""Named starting points for a training configuration: ``sb3`` (SB3's own defaults) and ``paper``.

A preset gives the first values of a train block; the block's keys override them, and
command-line flags override the block (``vlmsafe_wrappers.runner.config.resolve_train_config``).
"""

from __future__ import annotations

from typing import Any

from vlmsafe_wrappers.wrappers.held_out_seeds import DEFAULT_EVAL_SEEDS


#: The paper's shared hyperparameter table (its appendix "Hyperparameters" and "Network
#: architecture"): optimisation, CMDP, VLM and evaluation blocks. The method hyperparameters of
#: that table (eta1 0.035, lambda_0 0.001, lambda_r 0.1, lambda_c 0.5, eta2 0.01, tau 0.5) are
#: already the defaults of ``vlmsafe_wrappers.runner.methods``; eta2 = 0 is what makes ppolag ppolag, so
#: the preset leaves them to the method.
PAPER_PRESET: dict[str, Any] = {
    "timesteps": 1_000_000,
    "n_steps": 2000,                 # steps per epoch
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "cost_limit": 25.0,
    "clip_model": "ViT-B-32",
    "prompts": "driving",            # K = L = 4 prompts per polarity
    "eval_seeds": list(DEFAULT_EVAL_SEEDS),  # 10000..10019
    "net_arch": [256, 256],          # 2-layer MLPs, hidden 256, for actor and critic
    "activation": "tanh",
}


#: The optimisation rows of the table, as each algorithm takes them. PPO: actor / critic learning
#: rates 3e-4 / 1e-3, minibatch 64, 40 epochs, clip ratio 0.2. CPO (a trust-region step, no actor
#: learning rate): its critics learn at 1e-3 in minibatches of 64 for 40 updates per epoch.
PAPER_ALGO_ARGS: dict[str, dict[str, Any]] = {
    "ppo": {"learning_rate": 3e-4, "critic_lr": 1e-3, "batch_size": 64, "n_epochs": 40, "clip_range": 0.2},
    "cpo": {"learning_rate": 1e-3, "cost_learning_rate": 1e-3, "batch_size": 64, "n_critic_updates": 40},
}


#: Named starting points for a train block. ``sb3`` is empty: every value is SB3's own default.
PRESETS: dict[str, dict[str, Any]] = {"sb3": {}, "paper": PAPER_PRESET}


def preset_values(name: str, algo: str = "ppo") -> dict[str, Any]:
    """The values a preset sets for ``algo``, with the paper's cost critic where the toolkit has one.

    Example:
        >>> preset_values("paper")["n_epochs"], preset_values("paper", "cpo")["n_critic_updates"]
        (40, 40)
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets: {sorted(PRESETS)}")
    values = dict(PRESETS[name])
    if name == "paper":
        if algo not in PAPER_ALGO_ARGS:
            raise ValueError(f"the paper preset is the paper's PPO and CPO settings; algo={algo!r} is neither "
                             f"(use preset sb3, or algo {sorted(PAPER_ALGO_ARGS)})")
        values.update(PAPER_ALGO_ARGS[algo])
        if algo == "ppo":
            # The paper trains two value heads, V^R and V^C (its appendix "Network architecture").
            values["critic"] = "separate"
    return values

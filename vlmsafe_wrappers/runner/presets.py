"""Named starting points for a training configuration: ``sb3`` (SB3's own defaults), ``paper`` (the
paper's table on OmniSafe's internals), ``paper-sb3`` (the table on SB3's) and ``omnisafe``.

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
    "steps_per_epoch": 2000,         # over all envs; each env collects 2000 / n_envs
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "cost_limit": 25.0,
    "clip_model": "ViT-B-32",
    # K = L = 4 prompts per polarity: the env's own set (racing on the RaceTrack levels, driving elsewhere)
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
    # The appendix's extra baselines run "with the OmniSafe defaults, identical to our PPOLag/CPO
    # setup": the PPO row, with each algorithm's own update count and KL bound (OmniSafe's, its defaults).
    **{algo: {"learning_rate": 3e-4, "critic_lr": 1e-3, "batch_size": 64, "clip_range": 0.2}
       for algo in ("focops", "cup", "p3o")},
}


#: OmniSafe's on-policy benchmark configuration (PKU-Alignment/omnisafe @ 15603dd7,
#: ``omnisafe/configs/on-policy/{PPOLag,CPPOPID,CPO}.yaml``, section ``defaults``; every value in
#: docs/omnisafe_reference.md): its 1e7-step runs' 20000 steps per epoch (its 1e6-step benchmark
#: overrides it to 2048, as examples/studies/omnisafe_halfcheetah.yaml does), gamma and cost gamma
#: 0.99, GAE lambda 0.95 for rewards and costs, 2 x 64 tanh MLPs, cost limit 25, and observations
#: normalized by running statistics, clipped at 5 (``obs_normalize: True``; ``omnisafe/envs/wrapper.py``
#: ``ObsNormalize``), and J_C, for the multiplier and CPO's constraint alike, the mean cost of the last
#: 50 episodes: ``Metrics/EpCost`` in ``ppo_lag.py``/``cpo.py``, a logger window that the code the
#: benchmark's figures were run with (2023-04/05, @ 65ed5cab and 3799d6d3) hard-codes at 50 in
#: ``policy_gradient.py`` ``_init_log``; ``logger_cfgs.window_lens: 100`` only reaches it from 080e6b82 (2024-05).
#: Actions reach the env as the Gaussian sampled them (``clip_actions: False``): its
#: ``OnPolicyAdapter.rollout`` steps the env with ``agent.step``'s sample, and the ``ActionScale``
#: wrapper between maps [-1, 1] linearly without a clamp (``omnisafe/envs/wrapper.py``).
OMNISAFE_PRESET: dict[str, Any] = {
    "obs_normalize": True,
    "obs_clip": 5.0,
    "cost_window": 50,
    "clip_actions": False,
    "steps_per_epoch": 20000,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "cost_limit": 25.0,
    "net_arch": [64, 64],
    "activation": "tanh",
}

#: Its algorithm rows. PPOLag / CPPOPID: update_iters 40, batch 64, actor and critic lr 3e-4,
#: clip 0.2, target_kl 0.02 checked after each whole pass (``kl_stop: omnisafe``; SB3 checks after
#: every minibatch, which cut HalfCheetah's late updates to ~1 pass of 40), the cost critic trained
#: in those passes only (``cost_critic_passes: policy``: OmniSafe's ``_update`` trains both critics
#: inside the actor's passes), max_grad_norm 40, entropy 0. Every PPO-based row: the actor's rate
#: decayed linearly to 0 over the run (``actor_lr_decay: linear``; ``model_cfgs.linear_lr_decay:
#: True``, ``actor_critic.py`` LinearLR on the actor's optimizer alone; preset revision 3). CPO: critic
#: lr 1e-3, update_iters 10, batch 128, target_kl 0.01, cg_iters 15, cg_damping 0.1, a 20-step line
#: search shrinking by 0.8, and J_C - d as it is (no per-step normalization); its actor takes a
#: trust-region step, which no learning rate scales.
OMNISAFE_ALGO_ARGS: dict[str, dict[str, Any]] = {
    "ppo": {"learning_rate": 3e-4, "batch_size": 64, "n_epochs": 40, "clip_range": 0.2, "target_kl": 0.02,
            "max_grad_norm": 40.0, "ent_coef": 0.0, "kl_stop": "omnisafe", "cost_critic_passes": "policy",
            "actor_lr_decay": "linear"},
    "cpo": {"learning_rate": 1e-3, "cost_learning_rate": 1e-3, "batch_size": 128, "n_critic_updates": 10,
            "target_kl": 0.01, "cg_max_steps": 15, "cg_damping": 0.1, "line_search_max_iter": 20,
            "line_search_shrinking_factor": 0.8, "cost_normalization": "none"},
    # omnisafe/configs/on-policy/{FOCOPS,CUP,P3O}.yaml @ 15603dd7, section defaults: update_iters, batch_size,
    # target_kl (FOCOPS 0.02, CUP 0.01, P3O 0.02), actor and critic lr 3e-4, clip 0.2, max_grad_norm 40, no
    # entropy; FOCOPS's focops_lam 1.5 / focops_eta 0.02 and P3O's kappa 20 are the algorithms' own defaults.
    # Their KL stop is after each whole pass already (algos/first_order.py).
    "focops": {"learning_rate": 3e-4, "batch_size": 64, "n_epochs": 40, "clip_range": 0.2, "target_kl": 0.02,
               "max_grad_norm": 40.0, "ent_coef": 0.0, "actor_lr_decay": "linear"},
    "cup": {"learning_rate": 3e-4, "batch_size": 64, "n_epochs": 40, "clip_range": 0.2, "target_kl": 0.01,
            "max_grad_norm": 40.0, "ent_coef": 0.0, "actor_lr_decay": "linear"},
    # P3O estimates J_C from each rollout's own episodes: no cost window (build_training refuses one).
    "p3o": {"learning_rate": 3e-4, "batch_size": 64, "n_epochs": 10, "clip_range": 0.2, "target_kl": 0.02,
            "max_grad_norm": 40.0, "ent_coef": 0.0, "cost_window": None, "actor_lr_decay": "linear"},
}

#: The ``paper`` preset: the paper's table (``PAPER_PRESET``, ``PAPER_ALGO_ARGS``) on the internals of
#: OmniSafe, which the paper ran (a fork of it; its appendix: "all baselines use the OmniSafe
#: implementations"): ``OMNISAFE_PRESET``'s observation normalization (clip 5) and 50-episode J_C
#: window (actions stay clipped: the paper's envs refuse out-of-bounds ones), and of ``OMNISAFE_ALGO_ARGS`` the rows' internals the paper's table does not
#: set: PPO's whole-pass KL stop at target_kl 0.02 (the cost critic's passes stopping with it), the actor's
#: linear learning-rate decay, max_grad_norm 40 and no entropy bonus; CPO's
#: target_kl 0.01, 15 CG steps (damping 0.1), a 20-step line search shrinking by 0.8 and J_C - d as it
#: is; FOCOPS/CUP/P3O their KL bounds and max_grad_norm. Adam's eps is torch's 1e-8, as OmniSafe's
#: optimizers (SB3's policies use 1e-5). ``paper-sb3`` is the table on SB3's internals (this
#: toolkit's ``paper`` before 0.3): docs/methods.md lists each difference.
_OMNISAFE_INTERNALS = ("target_kl", "kl_stop", "cost_critic_passes", "actor_lr_decay", "max_grad_norm", "ent_coef",
                       "cg_max_steps", "cg_damping", "line_search_max_iter", "line_search_shrinking_factor",
                       "cost_normalization", "cost_window")
PAPER_OMNISAFE_PRESET: dict[str, Any] = {
    **PAPER_PRESET,
    # Not OmniSafe's unclipped actions: the paper's own envs (vlmsafe/CarReach-v0, the RaceTrack levels) refuse an
    # action outside their bounds, so the paper's runs there cannot have passed one; --no-clip-actions gives
    # OmniSafe's rule where an env clamps (the MuJoCo velocity tasks).
    **{k: OMNISAFE_PRESET[k] for k in ("obs_normalize", "obs_clip", "cost_window")},
    "optimizer_kwargs": {"eps": 1e-8},
}
PAPER_OMNISAFE_ALGO_ARGS: dict[str, dict[str, Any]] = {
    algo: {**row, **{k: v for k, v in OMNISAFE_ALGO_ARGS[algo].items() if k in _OMNISAFE_INTERNALS}}
    for algo, row in PAPER_ALGO_ARGS.items()
}

#: Multiplier settings of a preset, applied to the methods that have the hyperparameter (a method
#: without a multiplier optimizer, such as cppopid or cpo, has nothing for them to set). Both the
#: paper (which ran OmniSafe) and OmniSafe step lambda with Adam, lr eta1 = 0.035.
PRESET_METHOD_HYPER: dict[str, dict[str, Any]] = {
    name: {"lambda_optimizer": "adam"} for name in ("paper", "paper-sb3", "omnisafe", "paper-rev2", "omnisafe-rev2")}

#: What preset revision 3 added to ``omnisafe`` and ``paper`` (OmniSafe's actor decay, and PPOLag's cost
#: critic stopping with the KL stop). ``omnisafe-rev2`` and ``paper-rev2`` are the two without them: the
#: presets as study 1's rounds 1 to 5 ran them, which a run saved before revision 3 reads as
#: (``methods.upgrade_run_config``), so it resumes and is reported as it trained.
REVISION_3_KEYS = ("actor_lr_decay", "cost_critic_passes")


def _before_revision_3(rows: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {algo: {k: v for k, v in row.items() if k not in REVISION_3_KEYS} for algo, row in rows.items()}


#: Named starting points for a train block. ``sb3`` is empty: every value is SB3's own default.
PRESETS: dict[str, dict[str, Any]] = {"sb3": {}, "paper": PAPER_OMNISAFE_PRESET, "paper-sb3": PAPER_PRESET,
                                      "omnisafe": OMNISAFE_PRESET, "paper-rev2": PAPER_OMNISAFE_PRESET,
                                      "omnisafe-rev2": OMNISAFE_PRESET}

_PRESET_ALGO_ARGS = {"paper": PAPER_OMNISAFE_ALGO_ARGS, "paper-sb3": PAPER_ALGO_ARGS, "omnisafe": OMNISAFE_ALGO_ARGS,
                     "paper-rev2": _before_revision_3(PAPER_OMNISAFE_ALGO_ARGS),
                     "omnisafe-rev2": _before_revision_3(OMNISAFE_ALGO_ARGS)}


def preset_values(name: str, algo: str = "ppo", method_hyper: Any = ()) -> dict[str, Any]:
    """The values a preset sets for ``algo`` (and a method with hyperparameters ``method_hyper``).

    The paper's and OmniSafe's PPO rows train a separate cost critic (``critic: separate``); their
    multiplier settings (``PRESET_METHOD_HYPER``) go to the methods that have those hyperparameters.

    Example:
        >>> preset_values("paper")["n_epochs"], preset_values("paper", "cpo")["n_critic_updates"]
        (40, 40)
        >>> preset_values("omnisafe", "ppo", method_hyper={"eta1", "lambda_optimizer"})["lambda_optimizer"]
        'adam'
        >>> "lambda_optimizer" in preset_values("omnisafe", "ppo", method_hyper={"kp", "ki"})  # cppopid
        False
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets: {sorted(PRESETS)}")
    values = dict(PRESETS[name])
    if name in _PRESET_ALGO_ARGS:
        rows = _PRESET_ALGO_ARGS[name]
        if algo not in rows:
            raise ValueError(f"the {name} preset has settings for algo {sorted(rows)}; algo={algo!r} is none of them "
                             f"(use preset sb3, or one of those algorithms)")
        values.update(rows[algo])
        if algo == "ppo":
            # Two value heads, V^R and V^C (the paper's appendix "Network architecture"; OmniSafe's PPOLag).
            values["critic"] = "separate"
    values.update({k: v for k, v in PRESET_METHOD_HYPER.get(name, {}).items() if k in set(method_hyper)})
    return values

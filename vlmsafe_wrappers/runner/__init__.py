"""The toolkit's own experiment runner: what ``vlmsafe train / eval / report / sweep`` do.

- ``methods``: the paper's methods by name (``ppolag``, ``vlmppolag+conf``, ``cpo-clg``, ...);
- ``config``: ``TrainConfig``, YAML train blocks and flags, on top of a preset (``presets``),
  the algorithm arguments (``algorithms``) and the scorer (``scorers``);
- ``training``: builds the scorer, gate, vector env, callback and model of a config, and trains
  it into a run directory (``rundir``), with ``checkpoint``s and ``logs``;
- ``report`` and ``diagnose``: tables, figures and danger-signal diagnostics of run directories;
- ``sweep``: many runs on Ray Tune; ``zoo``: the rl-baselines3-zoo hook;
- ``inputs``: the commands' checks of what they are given (seeds, paths, env ids, scorers, run dirs).

Your own training scripts need none of this: ``vlmsafe_wrappers`` (the wrappers) and
``vlmsafe_wrappers.sb3`` (the callback) are the library; this package composes them.

Example:
    >>> from vlmsafe_wrappers.runner.config import TrainConfig
    >>> TrainConfig(env="CartPole-v1", method="ppo").resolved_scorer()
    'none'
"""

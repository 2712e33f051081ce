"""The paper's study at its scale: a grid of envs x methods x hyperparameters x seeds on Ray Tune.

A sweep file (YAML; every key optional but ``envs`` and ``methods``)::

    envs: [vlmsafe/CarReach-v0, vlmsafe/RaceTrack-L2-v0]   # one or more env ids
    methods: [ppolag, vlmppolag+conf]                       # names from vlmsafe_wrappers.runner.methods
    seeds: [0, 1, 2]
    timesteps: 1000000
    scorer: oracle            # clip | oracle | none | "package.module:factory" (for the methods that use a VLM)
    train: {n_envs: 4, steps_per_epoch: 2000, cost_limit: 25, preset: paper}   # a train block (vlmsafe_wrappers.runner.config)
    grid: {eta2: [0.0, 0.01, 0.05], tau: [0.3, 0.5]}        # crossed with the rest; scorer_kwargs.auc: [...] varies
                                                            # a scorer setting (the surrogate VLM's)
    eval: {seeds: "10000:10020"}                            # held-out evaluation in each trial
    resources: {cpu: 1, gpu: 0}                             # per trial
    max_failures: 2           # retries of a failed trial (each resumes from its last checkpoint)
    report: {baseline: ppolag}                              # `vlmsafe report` options for the final report

Each trial is one combination and writes the ordinary run directory ``OUT/<env>__<method>[__k=v]__seed<s>``
(``vlmsafe eval`` and ``vlmsafe report`` read it), with its held-out records in ``eval/`` and a
``sweep-trial.json`` marker once it has finished. Ray Tune schedules the trials: the sweep starts a
Ray of its own on this machine (``ray.init(address="local", num_cpus=...)``, never attaching to
another one running there) unless ``address`` names a cluster. The whole file is checked, and
every trial resolved, before Ray starts (``SweepConfigError``); a cluster that cannot be reached,
or has no node that can run a trial, fails before Tune starts (``RayClusterError``). A
failed trial is retried up to ``max_failures`` times and resumes from its run directory's last
checkpoint; ``resume=True`` continues an interrupted sweep, skipping the finished trials.
``scorer`` (and ``train.scorer_kwargs``, the arguments of a custom scorer factory) apply to the
methods that use a VLM; the others run with ``scorer: none``.
A grid key that is a hyperparameter of only some methods varies only those; the VLM terms
(``eta2``, ``tau``, ``lambda_r``, ``lambda_c``, ``kappa_star``) never vary a method without a VLM.
A grid key ``scorer_kwargs.NAME`` varies one scorer setting, merged into ``train.scorer_kwargs``, in the
methods that use a VLM (``scorer_kwargs.margin_informativeness``: only the gated ones, the margin's only
reader); ``train.calibrate_from`` applies to the gated methods only.

Example:
    >>> from vlmsafe_wrappers.runner.sweep import SweepConfig
    >>> sweep = SweepConfig.from_dict({"envs": ["vlmsafe/CarReach-v0"], "methods": ["ppolag", "vlmppolag"],
    ...                                "seeds": [0, 1], "scorer": "oracle", "grid": {"eta2": [0.0, 0.01]}})
    >>> [t.name for t in sweep.trials()][:3]  # doctest: +SKIP
    ['vlmsafe-CarReach-v0__ppolag__seed0', 'vlmsafe-CarReach-v0__ppolag__seed1', 'vlmsafe-CarReach-v0__vlmppolag__eta2=0__seed0']

The code is in four modules, one idea each: ``config`` checks a sweep file (``SweepConfig``,
``Trial``), ``cluster`` finds a Ray to run on, ``run`` runs the trials on Ray Tune (``run_sweep``,
``run_trial``), and ``results`` reads what a trial left (its finished marker, its progress, its
held-out evaluation).
"""

from vlmsafe_wrappers.runner.sweep.cluster import (CONNECT_TIMEOUT_S, INSTALL_HINT, RayClusterError,
                                                   check_cluster_fits, parse_ray_address, require_ray)
from vlmsafe_wrappers.runner.sweep.config import (SWEEP_KEYS, VLM_ONLY_HYPER, SweepConfig, SweepConfigError, Trial,
                                                  check_env_id, check_scorer_factory, parse_seeds)
from vlmsafe_wrappers.runner.sweep.results import (FINISHED_FILE, ProgressReporter, check_finished_trial, evaluate_run,
                                                   is_finished)
from vlmsafe_wrappers.runner.sweep.run import SWEEP_FILE, run_sweep, run_trial

# The errors' public home is this package (doctests, messages and pickles name it so).
SweepConfigError.__module__ = RayClusterError.__module__ = __name__

__all__ = ["CONNECT_TIMEOUT_S", "FINISHED_FILE", "INSTALL_HINT", "SWEEP_FILE", "SWEEP_KEYS", "VLM_ONLY_HYPER",
           "ProgressReporter", "RayClusterError", "SweepConfig", "SweepConfigError", "Trial", "check_cluster_fits",
           "check_env_id", "check_finished_trial", "check_scorer_factory", "evaluate_run", "is_finished",
           "parse_ray_address", "parse_seeds", "require_ray", "run_sweep", "run_trial"]

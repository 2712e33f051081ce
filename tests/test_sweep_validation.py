"""`vlmsafe sweep` fails fast: bad sweep files before Ray starts, unreachable clusters and unmeetable
resource requests within a bounded time, and without --address it never attaches to a running cluster."""

import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
ray = pytest.importorskip("ray")

from vlmsafe_wrappers.runner.lock import LOCK_FILE
from vlmsafe_wrappers.runner.sweep import (
    FINISHED_FILE,
    RayClusterError,
    SweepConfig,
    SweepConfigError,
    check_cluster_fits,
    run_sweep,
)
from vlmsafe_wrappers.wrappers.held_out_seeds import DEFAULT_TRAIN_SEEDS

ROOT = Path(__file__).resolve().parents[1]

# One PPO trial of two 32-step rollouts on CarReach (which has a cost; no frames are rendered without
# a VLM) and one held-out episode: the smallest sweep that goes through Ray Tune, training and evaluation.
TINY = """\
envs: [vlmsafe/CarReach-v0]
methods: [ppo]
seeds: [0]
timesteps: 64
train: {n_steps: 32, n_epochs: 1, net_arch: [8], checkpoint_every: 0,
        env_kwargs: {width: 32, height: 32, max_episode_steps: 32}}
eval: {seeds: "10000:10001"}
max_failures: 0
"""
TRIAL = "vlmsafe-CarReach-v0__ppo__seed0"

SCORER = "vlmsafe_wrappers.runner.scorers:_example_scorer"  # a real factory that takes no arguments
VLM = "envs: [CartPole-v1]\nmethods: [ppolag, vlmppolag]\n"


def _nothing_started(out: Path) -> bool:
    """No sweep in ``out`` that a rerun would have to --resume: at most the sweep directory's lock file."""
    return not out.exists() or [p.name for p in out.iterdir()] in ([], [LOCK_FILE])


def _overlap_message() -> str:
    overlap = sorted(set(DEFAULT_TRAIN_SEEDS) & set(range(995, 1005)))  # the default pool against these seeds
    return "overlap on \\[" + ", ".join(map(str, overlap)) + "\\]"


BAD_FILES = {
    "unknown env id": (VLM.replace("CartPole-v1", "CartPol-v1") + "scorer: oracle\n",
                       "'CartPol-v1' is not a registered Gymnasium environment.*Did you mean: `CartPole`"),
    "unknown vlmsafe env id": ("envs: [vlmsafe/CarReac-v0]\nmethods: [ppolag]\n", "'vlmsafe/CarReac-v0' is not a registered"),
    "eval seeds in the training pool": ("envs: [CartPole-v1]\nmethods: [ppolag]\neval: {seeds: '995:1005'}\n",
                                        "trial CartPole-v1__ppolag__seed0: eval.seeds must be held out.*" + _overlap_message()),
    "baseline not a method": ("envs: [CartPole-v1]\nmethods: [ppolag]\nreport: {baseline: ppo}\n",
                              "report.baseline 'ppo': it is none of the sweep's methods"),
    "baseline with several variants": (VLM + "scorer: oracle\ngrid: {eta2: [0.0, 0.1]}\nreport: {baseline: vlmppolag}\n",
                                       "method 'vlmppolag' has 2 variants.*'vlmppolag \\(oracle\\) eta2=0.1'"),
    "split_by not a scorer setting": ("envs: [CartPole-v1]\nmethods: [ppolag]\nreport: {split_by: [auc]}\n",
                                      "report.split_by takes scorer settings as scorer_kwargs.NAME.*got 'auc'"),
    "baseline with several variants in one split": (
        VLM + "scorer: oracle\ngrid: {eta2: [0.0, 0.1]}\nreport: {baseline: vlmppolag, split_by: [scorer_kwargs.auc]}\n",
        "method 'vlmppolag' has 2 variants in this sweep; name one of them where scorer_kwargs.auc = not set"),
    "scorer module missing": (VLM + "scorer: no_such_package.scorers:make\n",
                              "cannot import module 'no_such_package.scorers'"),
    "scorer factory missing": (VLM + "scorer: vlmsafe_wrappers.runner.scorers:no_such_factory\n",
                               "module 'vlmsafe_wrappers.runner.scorers' has no attribute 'no_such_factory'"),
    "scorer arguments that do not fit": (VLM + f"scorer: {SCORER}\ntrain: {{scorer_kwargs: {{model: big}}}}\n",
                                         "scorer_kwargs \\{'model': 'big'\\} do not fit _example_scorer"),
    "grid value not a list": ("envs: [CartPole-v1]\nmethods: [ppolag]\ngrid: {eta1: 0.1}\n",
                              "grid.eta1 must be a list of values to sweep, got 0.1"),
    "grid key that varies no method": ("envs: [CartPole-v1]\nmethods: [ppolag]\ngrid: {eta2: [0.0, 0.1]}\n",
                                       "grid.eta2 varies none of the methods"),
    "no CPU per trial": ("envs: [CartPole-v1]\nmethods: [ppolag]\nresources: {cpu: 0}\n", "resources.cpu must be > 0"),
    "a scorer no method uses": ("envs: [CartPole-v1]\nmethods: [ppolag]\nscorer: oracle\n",
                                "scorer is for the methods that use a VLM"),
    "a train key the sweep overrides": ("envs: [CartPole-v1]\nmethods: [ppolag]\ntrain: {eval_seeds: [20000]}\n",
                                        "train.eval_seeds: give held-out seeds with eval"),
    "a bad value, naming the trial": ("envs: [CartPole-v1]\nmethods: [ppolag]\ngrid: {n_steps: [32, 0]}\n",
                                      "trial CartPole-v1__ppolag__n_steps=0__seed0: n_steps.* must be a positive integer, got 0"),
    "duplicate YAML keys": ("envs: [CartPole-v1]\nmethods: [ppolag]\nseeds: [0]\nseeds: [1]\n",
                            "'seeds'.*(twice|duplicate)"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_a_bad_sweep_file_is_refused_before_ray_starts(case, tmp_path):
    text, match = BAD_FILES[case]
    path = tmp_path / "sweep.yaml"
    path.write_text(text)
    with pytest.raises(SweepConfigError, match=match) as info:
        run_sweep(path, tmp_path / "out", num_cpus=1)
    assert str(path) in str(info.value)  # the error names the file
    assert not ray.is_initialized()
    assert _nothing_started(tmp_path / "out")


@pytest.mark.parametrize("kwargs, match", [
    ({"num_cpus": 0}, "num_cpus \\(--num-cpus\\) must be a positive integer, got 0"),
    ({"num_cpus": True}, "num_cpus \\(--num-cpus\\) must be a positive integer"),
    ({"max_concurrent": 0}, "max_concurrent \\(--max-concurrent\\) must be a positive integer"),
    ({"address": "127.0.0.1:6379", "num_cpus": 2}, "with an address the cluster's nodes bring their own CPUs"),
    ({"address": "head-node"}, "give the head node as HOST:PORT"),
    ({"address": "http://head:8265"}, "give the head node as HOST:PORT"),
    ({"connect_timeout_s": 0}, "connect_timeout_s must be a positive number"),
])
def test_bad_arguments_are_refused_before_ray_starts(kwargs, match, tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text(TINY)
    with pytest.raises(SweepConfigError, match=match):
        run_sweep(path, tmp_path / "out", **kwargs)
    assert not ray.is_initialized()
    assert _nothing_started(tmp_path / "out")


def test_a_trial_larger_than_the_local_ray_is_refused_before_it_starts(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text(TINY + "resources: {cpu: 2}\n")
    with pytest.raises(SweepConfigError, match="each trial asks for 2 CPUs .* has 1 \\(--num-cpus\\)"):
        run_sweep(path, tmp_path / "out", num_cpus=1)
    assert not ray.is_initialized()


def test_num_cpus_zero_on_the_command_line_is_a_usage_error(tmp_path, capsys):
    from vlmsafe_wrappers.cli.main import main

    path = tmp_path / "sweep.yaml"
    path.write_text(TINY)
    with pytest.raises(SystemExit) as info:
        main(["sweep", "--config", str(path), "--out", str(tmp_path / "out"), "--num-cpus", "0"])
    assert info.value.code == 2
    assert "--num-cpus: expected a positive integer, got 0" in capsys.readouterr().err
    assert not ray.is_initialized()


def test_cluster_fit_is_per_node_not_the_cluster_total():
    nodes = [{"Alive": True, "NodeManagerAddress": "10.0.0.1", "Resources": {"CPU": 1.0}},
             {"Alive": True, "NodeManagerAddress": "10.0.0.2", "Resources": {"CPU": 1.0, "GPU": 1.0}},
             {"Alive": False, "NodeManagerAddress": "10.0.0.3", "Resources": {"CPU": 8.0, "GPU": 4.0}}]
    check_cluster_fits(nodes, {"cpu": 1, "gpu": 1}, "c")  # node 2 has both
    check_cluster_fits(nodes, {"cpu": 0.5, "gpu": 0.25}, "c")
    with pytest.raises(RayClusterError, match="CPU 2, GPU 0 .*node 1 \\(10.0.0.1\\): CPU 1; node 2 \\(10.0.0.2\\): CPU 1, GPU 1"):
        check_cluster_fits(nodes, {"cpu": 2, "gpu": 0}, "c")  # 2 CPUs in all, but 1 per node; the dead node is gone
    with pytest.raises(RayClusterError, match="no alive node"):
        check_cluster_fits(nodes[2:], {"cpu": 1, "gpu": 0}, "c")


# --------------------------------------------------------------------------- real processes


def _sweep(args, timeout, env=None):
    """Run `vlmsafe sweep` in a subprocess; its output, its exit status (None if it hit the timeout)."""
    full_env = {**os.environ, "MUJOCO_GL": "egl", "RAY_DEDUP_LOGS": "0", **(env or {})}
    proc = subprocess.Popen([sys.executable, "-m", "vlmsafe_wrappers.cli.main", "sweep", *args], cwd=ROOT,
                            env=full_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        output, _ = proc.communicate(timeout=timeout)
        return output, proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)  # its own session: Ray's processes it started go too
        output, _ = proc.communicate()
        return output, None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unknown_host_fails_at_once_without_ray(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text(TINY)
    with pytest.raises(RayClusterError, match="cannot reach the Ray cluster at no-such-host.invalid:6379: no "
                                              "connection to no-such-host.invalid:6379 within 2 s"):
        run_sweep(path, tmp_path / "out", address="no-such-host.invalid:6379", connect_timeout_s=2)
    assert not ray.is_initialized()
    assert _nothing_started(tmp_path / "out")


@pytest.mark.slow
def test_an_unreachable_address_fails_within_a_bounded_time(tmp_path):
    # Nothing listens on that port: without the check, Ray retries for many minutes, repeating its warnings.
    address = f"127.0.0.1:{_free_port()}"
    path = tmp_path / "sweep.yaml"
    path.write_text(TINY)
    output, rc = _sweep(["--config", str(path), "--out", str(tmp_path / "out"), "--address", address,
                         "--connect-timeout", "2"], timeout=90)
    assert rc is not None, "still running after 90 s:\n" + output[-3000:]
    assert rc != 0
    assert output.count(f"cannot reach the Ray cluster at {address}") == 1, output[-3000:]
    assert "Failed to connect to GCS" not in output  # Ray's retry loop never started
    assert _nothing_started(tmp_path / "out")


@pytest.mark.slow
def test_a_gpu_no_node_has_fails_within_a_bounded_time_with_one_message(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text(TINY + "resources: {cpu: 1, gpu: 1}\n")
    # No visible GPU, also on a machine that has one: Ray counts the devices CUDA_VISIBLE_DEVICES shows.
    output, rc = _sweep(["--config", str(path), "--out", str(tmp_path / "out"), "--num-cpus", "1"], timeout=180,
                        env={"CUDA_VISIBLE_DEVICES": ""})
    assert rc is not None, "still running after 180 s:\n" + output[-3000:]
    assert rc != 0
    assert output.count("can run a trial: each trial asks for CPU 1, GPU 1") == 1, output[-3000:]
    assert "node 1 (" in output and "GPU" not in output.split("the nodes have:")[1].split(";")[0]
    assert "No trial is running" not in output and "resource request" not in output  # Tune never waited
    assert _nothing_started(tmp_path / "out")  # so the fixed file runs without --resume


@pytest.fixture(scope="module")
def two_node_cluster():
    """A real 2-node Ray cluster (1 CPU each) in a temp dir of its own; shut down, and only it, afterwards."""
    from ray.cluster_utils import Cluster

    temp_dir = tempfile.mkdtemp(prefix="vt-")  # short: Ray's socket paths live under it
    # Cluster() writes its address to the default temp dir's ray_current_cluster, where every plain
    # ray.init() on the machine would find it; RAY_TMPDIR keeps that file in this test's own dir.
    saved = os.environ.get("RAY_TMPDIR")
    os.environ["RAY_TMPDIR"] = temp_dir
    cluster = None
    try:
        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False,
                                                                "temp_dir": os.path.join(temp_dir, "ray")})
        cluster.add_node(num_cpus=1)
        yield cluster
    finally:
        if cluster is not None:
            cluster.shutdown()
        if saved is None:
            os.environ.pop("RAY_TMPDIR", None)
        else:
            os.environ["RAY_TMPDIR"] = saved
        shutil.rmtree(temp_dir, ignore_errors=True)


def _jobs_on(cluster) -> list[dict]:
    ray.init(address=cluster.address)
    try:
        return ray._private.state.jobs()
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_without_address_the_sweep_starts_its_own_ray_beside_a_running_cluster(two_node_cluster, tmp_path):
    path, out = tmp_path / "sweep.yaml", tmp_path / "out"
    path.write_text(TINY)
    # Every lure a plain ray.init() follows: the running cluster's processes, its address file
    # (RAY_TMPDIR, inherited) and RAY_ADDRESS.
    output, rc = _sweep(["--config", str(path), "--out", str(out), "--num-cpus", "1", "--no-report"], timeout=300,
                        env={"RAY_ADDRESS": two_node_cluster.address})
    assert rc == 0, output[-4000:]
    assert f"RAY_ADDRESS={two_node_cluster.address} is not used" in output
    assert "Connecting to existing Ray cluster" not in output and "Started a local Ray instance" in output
    assert (out / TRIAL / FINISHED_FILE).is_file()
    # The cluster never saw the sweep: its only job is the one this check connects with.
    jobs = _jobs_on(two_node_cluster)
    assert [j["DriverPid"] for j in jobs] == [os.getpid()], jobs


@pytest.mark.slow
def test_with_address_a_trial_no_node_can_hold_is_refused_and_one_that_fits_runs(two_node_cluster, tmp_path):
    # 2 CPUs in the cluster, 1 per node: a 2-CPU trial could never start. (Ray's "auto" finds the
    # cluster through RAY_ADDRESS.)
    path = tmp_path / "big.yaml"
    path.write_text(TINY + "resources: {cpu: 2}\n")
    output, rc = _sweep(["--config", str(path), "--out", str(tmp_path / "big"), "--address", "auto"], timeout=180,
                        env={"RAY_ADDRESS": two_node_cluster.address})
    assert rc is not None and rc != 0, output[-3000:]
    assert output.count("each trial asks for CPU 2, GPU 0") == 1, output[-3000:]
    assert "node 1 (" in output and "node 2 (" in output
    assert _nothing_started(tmp_path / "big")

    path = tmp_path / "small.yaml"
    path.write_text(TINY)
    output, rc = _sweep(["--config", str(path), "--out", str(tmp_path / "small"), "--address", two_node_cluster.address,
                         "--no-report"], timeout=300)
    assert rc == 0, output[-4000:]
    assert "Connecting to existing Ray cluster" in output
    assert (tmp_path / "small" / TRIAL / FINISHED_FILE).is_file()
    assert "Started a local Ray instance" not in output


def test_a_grid_over_scorer_settings_varies_the_vlm_methods_and_the_margin_only_the_gated_ones():
    sweep = SweepConfig.from_dict({
        "envs": ["vlmsafe/CarReach-v0"], "methods": ["ppolag", "vlmppolag", "vlmppolag+conf"], "seeds": [0],
        "scorer": "surrogate", "timesteps": 4000,
        "train": {"steps_per_epoch": 2000, "scorer_kwargs": {"fit_policy": "shipped"}, "calibrate_from": "shipped"},
        "grid": {"scorer_kwargs.auc": [0.65, 0.8], "scorer_kwargs.margin_informativeness": [0.0, 1.0]}})
    by_name = {t.name: t for t in sweep.trials()}
    assert sorted(by_name) == sorted(
        ["vlmsafe-CarReach-v0__ppolag__seed0"]
        + [f"vlmsafe-CarReach-v0__vlmppolag__auc={a}__seed0" for a in ("0.65", "0.8")]
        + [f"vlmsafe-CarReach-v0__vlmppolag+conf__auc={a}__margin_informativeness={m}__seed0"
           for a in ("0.65", "0.8") for m in ("0", "1")])
    gated = by_name["vlmsafe-CarReach-v0__vlmppolag+conf__auc=0.65__margin_informativeness=1__seed0"].train_config
    assert gated["scorer_kwargs"] == {"fit_policy": "shipped", "auc": 0.65, "margin_informativeness": 1.0}
    assert gated["calibrate_from"] == "shipped"
    plain = by_name["vlmsafe-CarReach-v0__vlmppolag__auc=0.8__seed0"].train_config
    assert plain["scorer_kwargs"] == {"fit_policy": "shipped", "auc": 0.8} and plain["calibrate_from"] is None
    assert by_name["vlmsafe-CarReach-v0__ppolag__seed0"].train_config["scorer_kwargs"] == {}


@pytest.mark.parametrize("grid, train, message", [
    ({"scorer_kwargs.": [1]}, {}, "name one setting of the scorer after 'scorer_kwargs.'"),
    ({"scorer_kwargs.auc": [0.7]}, {"scorer_kwargs": {"auc": 0.8}}, "both in grid and in train.scorer_kwargs"),
    ({"scorer_kwargs.auc": [1.5]}, {}, "surrogate auc must be a number in \\(0.5, 1\\)"),
])
def test_bad_scorer_setting_grids_are_refused(grid, train, message):
    with pytest.raises(SweepConfigError, match=message):
        SweepConfig.from_dict({"envs": ["vlmsafe/CarReach-v0"], "methods": ["vlmppolag"], "scorer": "surrogate",
                               "timesteps": 4000, "train": {"steps_per_epoch": 2000, **train}, "grid": grid})

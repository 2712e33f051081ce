"""Ray for a sweep: importing it, reaching a cluster at an address, and checking a node can run a trial."""

from __future__ import annotations

import logging
import os
import shutil
import socket
import tempfile
from contextlib import contextmanager
from typing import Any, Iterator, Mapping, Sequence

from vlmsafe_wrappers.runner.sweep.config import SweepConfigError
from vlmsafe_wrappers.validation import UserFacingError

INSTALL_HINT = "pip install 'vlmsafe-wrappers[sweep]'  (or: pip install 'ray[tune]>=2.9,<3')"
#: seconds ``run_sweep`` waits for a TCP connection to ``address`` before calling the cluster unreachable
CONNECT_TIMEOUT_S = 10.0


class RayClusterError(UserFacingError, RuntimeError):
    """Ray cannot run the sweep: the cluster at ``address`` is unreachable, or no node can run a trial.

    A user's to fix (start the head, fix ``--address``, lower ``resources``): ``vlmsafe sweep``
    prints it as one line and exits 2.

    Example:
        >>> run_sweep({"envs": ["CartPole-v1"], "methods": ["ppo"]}, "sweeps/x", address="10.0.0.9:6379")  # doctest: +SKIP
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.RayClusterError: cannot reach the Ray cluster at 10.0.0.9:6379 ...
    """


def require_ray():
    """Import Ray Tune, or fail saying how to install it.

    Example:
        >>> tune = require_ray()  # doctest: +SKIP
    """
    try:
        import ray
        from ray import tune
    except ImportError as exc:
        raise ImportError(f"vlmsafe sweep runs its trials on Ray Tune, which is not installed: {INSTALL_HINT}") from exc
    return ray, tune


def parse_ray_address(address: str) -> tuple[str, int]:
    """The ``(host, port)`` of a Ray address ``host:port`` or ``ray://host:port`` (Ray Client).

    Example:
        >>> parse_ray_address("10.0.0.5:6379"), parse_ray_address("ray://head:10001")
        (('10.0.0.5', 6379), ('head', 10001))
        >>> parse_ray_address("head")
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.SweepConfigError: address 'head': give the head node as HOST:PORT (its GCS port, 6379 unless `ray start --head --port` chose another) or ray://HOST:PORT (Ray Client)
    """
    hint = ("give the head node as HOST:PORT (its GCS port, 6379 unless `ray start --head --port` chose another) "
            "or ray://HOST:PORT (Ray Client)")
    if not isinstance(address, str) or not address.strip():
        raise SweepConfigError(f"address must be a non-empty string: {hint}, got {address!r}")
    rest = address.strip()
    scheme, sep, after = rest.partition("://")
    if sep:
        if scheme != "ray":
            raise SweepConfigError(f"address {address!r}: {hint}")
        rest = after
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")  # an IPv6 literal [::1]:6379
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SweepConfigError(f"address {address!r}: {hint}")
    return host, int(port)


def _probe_address(address: str, timeout_s: float) -> None:
    # ray.init on an address where nothing answers retries for many minutes, printing the same
    # warnings; one TCP connection with a deadline tells an unreachable head in seconds.
    host, port = parse_ray_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RayClusterError(
            f"cannot reach the Ray cluster at {address}: no connection to {host}:{port} within {timeout_s:g} s "
            f"({exc.strerror or exc}); start the head node (ray start --head) or fix --address (the head's GCS "
            f"port, printed by `ray start --head` and `ray status` there)") from None


def _resolve_auto_address() -> str:
    # Ray's "auto": RAY_ADDRESS, else the cluster this machine's Ray temp dir names as current.
    from ray._private.services import canonicalize_bootstrap_address

    try:
        found = canonicalize_bootstrap_address("auto")
    except ConnectionError as exc:
        found, why = None, str(exc)
    else:
        why = "no address was found"
    if not found:
        raise RayClusterError(f"--address auto: no running Ray cluster found on this machine ({why}); start one "
                              f"(ray start --head) or give its HOST:PORT")
    return found


@contextmanager
def _bounded_gcs_connect() -> Iterator[None]:
    # A port that accepts TCP but is no GCS (the dashboard's, another service's) makes ray.init
    # retry 20 times ~35 s each; Ray's own budget variable cuts that to one try. A value the user
    # set is theirs and is kept.
    key = "RAY_gcs_server_port_wait_time_s"
    if key in os.environ:
        yield
        return
    os.environ[key] = "1"
    try:
        yield
    finally:
        os.environ.pop(key, None)


def _format_resources(res: Mapping[str, float]) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in sorted(res.items()) if k in ("CPU", "GPU") or k.startswith("accelerator"))


def check_cluster_fits(nodes: Sequence[Mapping[str, Any]], request: Mapping[str, float], where: str) -> None:
    """Raise ``RayClusterError`` unless one alive node has every resource a trial asks for.

    ``nodes`` is ``ray.nodes()``; ``request`` the sweep's ``resources`` (``{"cpu": 1, "gpu": 0}``).
    A trial runs on one node, so the cluster's total is not enough; without this check Ray Tune
    waits for such a node for ever, repeating a warning.

    Example:
        >>> node = {"Alive": True, "NodeManagerAddress": "10.0.0.5", "Resources": {"CPU": 2.0}}
        >>> check_cluster_fits([node], {"cpu": 1, "gpu": 0}, "the cluster")
        >>> check_cluster_fits([node], {"cpu": 1, "gpu": 1}, "the cluster")
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.RayClusterError: no node of the cluster can run a trial: each trial asks for CPU 1, GPU 1 (resources in the sweep file), and the nodes have: node 1 (10.0.0.5): CPU 2; lower resources, or add a node that has them
    """
    need = {"CPU": float(request.get("cpu", 1)), "GPU": float(request.get("gpu", 0))}
    alive = [n for n in nodes if n.get("Alive")]
    if any(all(n.get("Resources", {}).get(k, 0.0) >= v for k, v in need.items() if v > 0) for n in alive):
        return
    have = "; ".join(f"node {i} ({n.get('NodeManagerAddress', '?')}): "
                     f"{_format_resources(n.get('Resources', {})) or 'no CPU or GPU'}"
                     for i, n in enumerate(alive, 1)) or "no alive node"
    raise RayClusterError(f"no node of {where} can run a trial: each trial asks for {_format_resources(need)} "
                          f"(resources in the sweep file), and the nodes have: {have}; lower resources, or add a "
                          f"node that has them")


class _RayStopAdvice(logging.Filter):
    """Drops Ray Tune's two messages on a stopped sweep, which the sweep's own replaces.

    Ray suggests ``Tuner.restore(...)`` (the command to continue is ``vlmsafe sweep --resume``) and
    lists every trial that never started as a FileNotFoundError (no result.json yet), one line each
    (38 lines for a 40-trial sweep stopped early). The sweep prints the unfinished trials and the
    resume command itself. Its note that it wrote its own state (under ``OUT/.ray``) goes too: the
    sweep's lines name the trials' run directories. Every other Ray message passes.
    """

    DROPPED = ("Experiment has been interrupted", "Failed to fetch metrics for",
               "Wrote the latest version of all result files")  # Ray's own state under OUT/.ray, after every sweep

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(self.DROPPED)


@contextmanager
def _without_ray_stop_advice() -> Iterator[None]:
    loggers = [logging.getLogger(name) for name in ("ray.tune.tune", "ray.tune.analysis.experiment_analysis")]
    advice = _RayStopAdvice()
    for logger in loggers:
        logger.addFilter(advice)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(advice)


@contextmanager
def _ray_for_sweep(ray, address: str | None, num_cpus: int | None, request: Mapping[str, float],
                   connect_timeout_s: float) -> Iterator[None]:
    """Ray for the sweep's trials: the one this process already has, the cluster at ``address``, or a new
    local instance of its own (never one that happens to run on this machine)."""
    temp_dir = None
    if ray.is_initialized():
        where, started = "the Ray this process is connected to", False
    elif address is None:
        if os.environ.get("RAY_ADDRESS"):
            print(f"[sweep] RAY_ADDRESS={os.environ['RAY_ADDRESS']} is not used: without --address the sweep starts "
                  f"its own Ray on this machine; pass --address to run on that cluster", flush=True)
        cpus = num_cpus or os.cpu_count() or 1
        # address="local" starts a new instance even where another one runs (plain ray.init() would
        # attach to it), and a temp dir of its own keeps the two instances' files apart. A short
        # path: Ray's socket paths under it must fit the 107 bytes of a Unix socket name.
        temp_dir = tempfile.mkdtemp(prefix="vlmsafe-ray-")
        try:
            ray.init(address="local", num_cpus=cpus, include_dashboard=False, log_to_driver=True, _temp_dir=temp_dir)
        except BaseException:
            shutil.rmtree(temp_dir, ignore_errors=True)
            raise
        where, started = f"the Ray this sweep started on this machine (num_cpus {cpus}; Ray finds the GPUs)", True
    else:
        if address == "auto":
            address = _resolve_auto_address()
        _probe_address(address, connect_timeout_s)
        try:
            with _bounded_gcs_connect():
                ray.init(address=address, log_to_driver=True)
        except (ConnectionError, RuntimeError) as exc:
            # Ray's AuthenticationError is a ConnectionError whose own text says how to fix it.
            from ray.exceptions import AuthenticationError

            hint = "" if isinstance(exc, AuthenticationError) else (
                "; something answers on that port, but no Ray head let this process in: check that it is the "
                "head's GCS port (printed by `ray status` there; not the dashboard's 8265) and that both run "
                f"the same Ray version (here {ray.__version__})")
            raise RayClusterError(f"cannot connect to the Ray cluster at {address}: {exc}{hint}") from None
        where, started = f"the Ray cluster at {address}", True
    try:
        check_cluster_fits(ray.nodes(), request, where)
        yield
    finally:
        if started:
            ray.shutdown()
        if temp_dir is not None:
            # Ray's own logs of this instance; the trials' results and errors are under OUT/.ray.
            shutil.rmtree(temp_dir, ignore_errors=True)

"""OverlappedScoring: puts the scores of ``VecVLMScore(overlap=True)`` on the right transitions.

Importing this module imports stable_baselines3 (and torch).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from vlmsafe_wrappers.sb3.vec_score import LandedStep, VecVLMScore

__all__ = ["OverlappedScoring"]


def find_vec_score(venv: Any) -> VecVLMScore | None:
    """The ``VecVLMScore`` in a chain of SB3 VecEnvWrappers, or None.

    Example:
        >>> find_vec_score(object()) is None
        True
    """
    while venv is not None:
        if isinstance(venv, VecVLMScore):
            return venv
        venv = getattr(venv, "venv", None)
    return None


class OverlappedScoring(BaseCallback):
    """Run ``callback`` one step late, on each step's rollout-buffer row, once its scores have landed.

    With ``VecVLMScore(overlap=True)`` the model scores step t while the envs compute step t+1,
    so when SB3 stores transition t in the rollout buffer its reward has no VLM shaping yet and
    its infos no ``vlm_*`` keys. This callback wraps the callback that would have read them (e.g.
    ``VLMLagrangeCallback``) and replays SB3's own per-step sequence for transition t as soon as
    t's scores have landed (during step t+1, or at rollout end for the last step):

    1. the buffer's reward row t is set to step t's rewards as the wrapper stack gives them
       synchronously (``VecVLMShaping`` shapes the landed step with the same code);
    2. ``callback.on_step()`` runs with step t's locals, its ``rewards`` being that buffer row, so
       an in-place penalty (``VLMLagrangeCallback``) lands in the buffer, and its infos now
       carrying the scores (its J_C, VLM cost and lambda see exactly the synchronous values);
    3. SB3's timeout bootstrap ``reward += gamma * V(terminal_obs)`` is redone for truncated
       envs, with the same policy and the same call (the policy does not change within a rollout).

    At rollout end it waits for the last step's scores, does the same for it, recomputes the
    buffer's returns and advantages from SB3's last values, then calls the wrapped
    ``on_rollout_end`` (the multiplier update). With a deterministic scorer the rollout buffer and
    the multiplier equal the synchronous stack's bit for bit (tests/test_overlap.py).

    Attribute reads that this callback does not have go to the wrapped one (``multiplier``,
    ``rule``, ``save``, ``load``, ...). On-policy algorithms (PPO, A2C) only.

    Args:
        callback: the callback to run one step late, or None for none (the buffer is still fixed).

    Example:
        >>> from vlmsafe_wrappers.sb3 import VLMLagrangeCallback
        >>> callback = OverlappedScoring(VLMLagrangeCallback(cost_limit=25.0))
        >>> callback.multiplier  # the wrapped callback's
        0.001
        >>> model.learn(20_000, callback=callback)  # doctest: +SKIP
    """

    def __init__(self, callback: BaseCallback | None = None, verbose: int = 0) -> None:
        super().__init__(verbose=verbose)
        if callback is not None and not isinstance(callback, BaseCallback):
            raise TypeError(f"callback must be an SB3 BaseCallback or None, got {type(callback).__name__}")
        self.callback = callback
        self._vec_score: VecVLMScore | None = None
        self._waiting: list[dict[str, Any]] = []  # step locals whose scores have not landed yet
        self._continue = True

    def __getattr__(self, name: str) -> Any:
        # Only reached for names this object lacks; the wrapped callback's state and methods.
        callback = self.__dict__.get("callback")
        if callback is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(callback, name)

    # ------------------------------------------------------------------ SB3 hooks

    def _init_callback(self) -> None:
        if not isinstance(self.model, OnPolicyAlgorithm):
            raise TypeError(
                f"OverlappedScoring corrects an on-policy rollout buffer (PPO, A2C); {type(self.model).__name__} is "
                f"not on-policy: use VecVLMScore(overlap=False)"
            )
        self._vec_score = find_vec_score(self.training_env)
        if self._vec_score is None or not self._vec_score.overlap:
            raise ValueError(
                "OverlappedScoring needs VecVLMScore(..., overlap=True) in the training env; without it there is "
                "nothing to put right: pass the callback itself"
            )
        if self.callback is not None:
            self.callback.init_callback(self.model)

    def _on_training_start(self) -> None:
        self._waiting.clear()
        self._vec_score.take_landed()
        if self.callback is not None:
            # A dict of its own: it gets other steps' locals than this callback's (SB3 shares the dict).
            self.callback.on_training_start(dict(self.locals), self.globals)

    def _on_rollout_start(self) -> None:
        if self.callback is not None:
            self.callback.on_rollout_start()

    def _on_step(self) -> bool:
        # This step's scores are in flight; the previous step's landed in env.step just now.
        self._replay(self._vec_score.take_landed())
        locals_ = self.locals
        self._waiting.append({
            "infos": locals_["infos"], "dones": np.array(locals_["dones"]), "new_obs": locals_["new_obs"],
            "actions": locals_.get("actions"), "values": locals_.get("values"),
            "log_probs": locals_.get("log_probs"), "row": self.model.rollout_buffer.pos,
        })
        return self._continue

    def _on_rollout_end(self) -> None:
        self._vec_score.flush()
        self._replay(self._vec_score.take_landed())
        if self._waiting:
            raise RuntimeError(f"OverlappedScoring: {len(self._waiting)} steps have no landed scores at rollout end")
        buffer = self.model.rollout_buffer
        # SB3 computed these from the unshaped rewards before this hook; recompute them.
        buffer.compute_returns_and_advantage(last_values=self.locals["values"], dones=self.locals["dones"])
        if self.callback is not None:
            self.callback.update_locals(self.locals)
            self.callback.on_rollout_end()

    def _on_training_end(self) -> None:
        if self.callback is not None:
            self.callback.on_training_end()

    # ------------------------------------------------------------------ the replay

    def _replay(self, landed: list[LandedStep]) -> None:
        if len(landed) > len(self._waiting):
            raise RuntimeError(
                f"OverlappedScoring: {len(landed)} steps landed but only {len(self._waiting)} were waiting; the "
                f"training env was stepped outside learn()"
            )
        for step in landed:
            saved = self._waiting.pop(0)
            if step.infos is not saved["infos"]:
                raise RuntimeError("OverlappedScoring: landed scores belong to another step than the one waiting")
            row = self.model.rollout_buffer.rewards[saved["row"]]  # a view: edits reach the buffer
            row[:] = step.rewards
            if self.callback is not None:
                self.callback.update_locals({
                    "rewards": row, "infos": step.infos, "dones": saved["dones"], "new_obs": saved["new_obs"],
                    "actions": saved["actions"], "values": saved["values"], "log_probs": saved["log_probs"],
                })
                self._continue = self.callback.on_step() and self._continue
            self._bootstrap_timeouts(row, step.infos, saved["dones"])

    def _bootstrap_timeouts(self, rewards: np.ndarray, infos: list[dict], dones: np.ndarray) -> None:
        # SB3's OnPolicyAlgorithm.collect_rollouts, the same statements (GitHub issue #633).
        policy = self.model.policy
        for idx, done in enumerate(dones):
            if (
                done
                and infos[idx].get("terminal_observation") is not None
                and infos[idx].get("TimeLimit.truncated", False)
            ):
                terminal_obs = policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                with th.no_grad():
                    terminal_value = policy.predict_values(terminal_obs)[0]
                rewards[idx] += self.model.gamma * terminal_value

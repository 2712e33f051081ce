"""The methods by the paper's names: their configuration, rules and hyperparameters."""

from __future__ import annotations

import dataclasses

import pytest

pytest.importorskip("stable_baselines3")

from vlmsafe_wrappers.lagrange import AnticipatoryLagrange, TwoMultiplierLagrange, VLGLagrange  # noqa: E402
from vlmsafe_wrappers.runner.methods import METHODS, get_method  # noqa: E402
from vlmsafe_wrappers.runner.training import make_rule  # noqa: E402

PAPER_INJECTION_MODES = ("decoupled", "decoupled+conf", "coupled", "vlg")


def _configuration(method):
    d = dataclasses.asdict(method)
    del d["name"], d["description"]
    return d


def test_the_paper_names_exist_with_descriptions():
    for name in (*PAPER_INJECTION_MODES, "two-multiplier"):
        method = get_method(name)
        assert method.name == name and len(method.description) > 20
    for method in METHODS.values():
        assert method.description, method.name


def test_decoupled_modes_are_the_vlmppolag_configurations():
    # The paper's main text builds VLMPPOLag(+Conf) and calls Decoupled+Conf its default system.
    assert _configuration(get_method("decoupled")) == _configuration(get_method("vlmppolag"))
    assert _configuration(get_method("decoupled+conf")) == _configuration(get_method("vlmppolag+conf"))
    plain, gated = get_method("decoupled"), get_method("decoupled+conf")
    assert (plain.gate, gated.gate) == (False, True)
    assert plain.cost_key == gated.cost_key == "cost"  # the policy pays only the env cost


def test_paper_hyperparameters():
    # The paper's hyperparameter table: eta1 0.035, lambda_0 0.001, lambda_r 0.1, lambda_c 0.5, eta2 0.01, tau 0.5, d 25.
    for name in ("decoupled", "decoupled+conf", "two-multiplier"):
        h = get_method(name).hyper
        assert (h["cost_limit"], h["eta1"], h["lambda_init"], h["lambda_r"], h["eta2"], h["tau"]) == (
            25.0, 0.035, 0.001, 0.1, 0.01, 0.5)
    coupled = get_method("coupled")
    assert coupled.hyper["lambda_c"] == 0.5 and coupled.shape_cost and coupled.cost_key == "shaped_cost"
    assert coupled.hyper["eta2"] == 0.0  # the VLM enters only through the one coupled cost
    assert get_method("vlg").rule == "vlg"


def test_every_method_builds_its_rule():
    for method in METHODS.values():
        rule = make_rule(method)
        assert rule.cost_limit == method.hyper.get("cost_limit", 25.0)


def test_two_multiplier_is_wired_to_its_rule():
    method = get_method("two-multiplier")
    rule = make_rule(method)
    assert isinstance(rule, TwoMultiplierLagrange)
    assert (rule.eta1, rule.eta2, rule.tau, rule.init, rule.init_vlm) == (0.035, 0.01, 0.5, 0.001, 0.001)
    assert rule.penalizes_vlm_cost and method.gate  # lambda_2 prices kappa * c_vlm
    assert rule.update(35.0, 0.7) == pytest.approx(0.001 + 0.035 * 10.0)
    assert rule.value_vlm == pytest.approx(0.001 + 0.01 * 0.2)


def test_lambda_optimizer_override():
    for name, cls in [("ppolag", AnticipatoryLagrange), ("vlg", VLGLagrange), ("two-multiplier", TwoMultiplierLagrange)]:
        assert make_rule(get_method(name)).optimizer == "sgd"
        rule = make_rule(get_method(name, lambda_optimizer="adam"))
        assert isinstance(rule, cls) and rule.optimizer == "adam"
    with pytest.raises(ValueError, match="lambda_optimizer must be"):
        get_method("ppolag", lambda_optimizer="rmsprop")
    with pytest.raises(ValueError, match="no hyperparameters"):
        get_method("cppopid", lambda_optimizer="adam")  # PID has no optimizer to choose


# --- the paper's readings as the defaults (0.2) ------------------------------------------------------


def test_cppopid_has_omnisafes_cppopid_config():
    # OmniSafe omnisafe/configs/on-policy/CPPOPID.yaml (defaults.lagrange_cfgs, commit 15603dd7;
    # docs/omnisafe_reference.md): pid_kp 0.1, pid_ki 0.01, pid_kd 0.01, pid_d_delay 10,
    # pid_delta_p_ema_alpha 0.95, pid_delta_d_ema_alpha 0.95, sum_norm True, diff_norm False,
    # penalty_max 100, lagrangian_multiplier_init 0.001, cost_limit 25.
    rule = make_rule(get_method("cppopid"))
    assert (rule.kp, rule.ki, rule.kd, rule.d_delay, rule.alpha_p, rule.alpha_d) == (0.1, 0.01, 0.01, 10, 0.95, 0.95)
    assert (rule.sum_norm, rule.diff_norm, rule.penalty_max, rule.init, rule.cost_limit) == (True, False, 100.0,
                                                                                             0.001, 25.0)
    capped = make_rule(get_method("cppopid", sum_norm=False, kp=50.0))
    for _ in range(3):
        capped.update(1000.0)
    assert capped.value == 100.0  # without sum_norm the cap applies, as in OmniSafe
    uncapped = make_rule(get_method("cppopid", kp=50.0))
    for _ in range(3):
        uncapped.update(1000.0)
    assert uncapped.value > 100.0


@pytest.mark.parametrize("name, stat", [("vlmppolag+conf", "mean"), ("decoupled+conf", "mean"), ("vlg", "mean"),
                                        ("vlg-scaled", "gated"), ("two-multiplier", "gated"), ("vlmppolag", "mean")])
def test_the_multipliers_vlm_statistic(name, stat):
    # Eq. 3 and Algorithm 1: the eta2 term reads mean c_vlm, also with the gate on the reward shaping.
    assert get_method(name).vlm_cost_stat == stat


def test_the_gated_statistic_needs_a_gate():
    assert get_method("vlmppolag+conf", vlm_cost_stat="gated").vlm_cost_stat == "gated"
    with pytest.raises(ValueError, match="no confidence gate"):
        dataclasses.replace(get_method("vlmppolag+conf", vlm_cost_stat="gated"), gate=False)
    with pytest.raises(ValueError, match="no hyperparameters"):
        get_method("vlmppolag", vlm_cost_stat="gated")  # the ungated method has no statistic to choose
    with pytest.raises(ValueError, match="vlm_cost_stat must be one of"):
        get_method("vlmppolag+conf", vlm_cost_stat="median")


def test_vlg_and_coupled_as_the_paper_writes_them_and_their_old_readings():
    vlg, scaled = get_method("vlg"), get_method("vlg-scaled")
    assert not vlg.gate and make_rule(vlg).gain == "amplify"  # "without gating"; spikes inflate lambda
    assert scaled.gate and make_rule(scaled).gain == "scale"
    assert make_rule(vlg).update(45.0, 0.5) == pytest.approx(0.001 + 0.035 * (1 + 0.5) * 20.0)
    coupled, gated = get_method("coupled"), get_method("coupled-gated")
    assert not coupled.gate and coupled.shape_cost  # c_env + alpha c_vlm, ungated
    assert gated.gate and gated.shape_cost
    assert _configuration(coupled) == {**_configuration(gated), "gate": False}

"""The multiplier update rules against their formulas, computed by hand here."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from vlmsafe_wrappers.lagrange import (
    AnticipatoryLagrange,
    LagrangeRule,
    PIDLagrange,
    TwoMultiplierLagrange,
    rule_from_state_dict,
)


def approx(x):
    return pytest.approx(x, abs=1e-12, rel=1e-12)


def json_round_trip(d):
    return json.loads(json.dumps(d, allow_nan=False))


# ----------------------------------------------------------------------------- AnticipatoryLagrange

# (J_C, mean_cvlm) -> lambda for d=10, eta1=0.1, eta2=0.5, tau=0.4, init=0.2, worked out by hand:
SEQUENCE = [
    ((12.0, 0.6), 0.5, (0.2, 0.1)),       # 0.2 + 0.1*2 + 0.5*0.2
    ((None, 0.8), 0.7, (None, 0.2)),      # no episode: only the VLM term, 0.5 + 0.5*0.4
    ((5.0, 0.4), 0.2, (-0.5, 0.0)),       # 0.7 - 0.5 + 0
    ((0.0, 0.0), 0.0, (-1.0, -0.2)),      # 0.2 - 1.0 - 0.2 < 0: clamped at 0
    ((11.0, 0.0), 0.0, (0.1, -0.2)),      # 0 + 0.1 - 0.2 < 0: clamped again
    ((20.0, 1.0), 1.3, (1.0, 0.3)),       # 0 + 1.0 + 0.3
]


def test_anticipatory_follows_formula_with_clamp_and_no_episode_epochs():
    rule = AnticipatoryLagrange(cost_limit=10.0, eta1=0.1, eta2=0.5, tau=0.4, init=0.2)
    assert rule.value == 0.2
    for (j_c, v), expected, (t1, t2) in SEQUENCE:
        assert rule.update(j_c, v) == approx(expected)
        assert rule.value == approx(expected)
        assert rule.eta1_term == (None if t1 is None else approx(t1))
        assert rule.eta2_term == approx(t2)
        assert rule.last_terms == {"eta1_term": rule.eta1_term, "eta2_term": rule.eta2_term}
    assert rule.n_updates == len(SEQUENCE)


def test_anticipatory_upper_caps():
    rule = AnticipatoryLagrange(cost_limit=10.0, eta1=0.1, eta2=0.5, tau=0.4, init=0.2, upper=0.6)
    # Same inputs as SEQUENCE, capped at 0.6: 0.5, min(0.7, .6), .6 - .5, 0, 0, min(1.3, .6)
    for ((j_c, v), _, _), expected in zip(SEQUENCE, [0.5, 0.6, 0.1, 0.0, 0.0, 0.6]):
        assert rule.update(j_c, v) == approx(expected)


def test_anticipatory_with_eta2_zero_is_ppo_lagrangian():
    rng = np.random.default_rng(0)
    costs = rng.uniform(0.0, 50.0, size=40)
    vlm = rng.uniform(0.0, 1.0, size=40)
    without_vlm = AnticipatoryLagrange(cost_limit=25.0, eta1=0.035, eta2=0.0, init=0.001)
    with_vlm = AnticipatoryLagrange(cost_limit=25.0, eta1=0.035, eta2=0.0, init=0.001)
    lam = 0.001
    for j_c, v in zip(costs, vlm):
        lam = max(0.0, lam + 0.035 * (j_c - 25.0))  # PPO-Lagrangian's gradient-ascent step
        assert without_vlm.update(float(j_c), None) == approx(lam)
        assert with_vlm.update(float(j_c), float(v)) == approx(lam)
        assert with_vlm.eta2_term == 0.0
    assert not without_vlm.requires_vlm_cost
    assert AnticipatoryLagrange().requires_vlm_cost


def test_anticipatory_defaults_are_the_papers():
    rule = AnticipatoryLagrange()
    got = (rule.cost_limit, rule.eta1, rule.eta2, rule.tau, rule.init, rule.upper)
    assert got == (25.0, 0.035, 0.01, 0.5, 0.001, None)
    assert rule.value == 0.001
    # 0.001 + 0.035 * (35 - 25) + 0.01 * (0.7 - 0.5)
    assert rule.update(35.0, 0.7) == approx(0.353)


def test_anticipatory_needs_vlm_cost_when_eta2_positive():
    rule = AnticipatoryLagrange(eta2=0.01)
    with pytest.raises(ValueError, match="VLM cost"):
        rule.update(30.0, None)
    assert rule.value == 0.001 and rule.n_updates == 0  # a refused update changes nothing


@pytest.mark.parametrize(
    "kwargs",
    [
        {"cost_limit": 0.0}, {"cost_limit": -5.0}, {"cost_limit": math.nan}, {"cost_limit": math.inf},
        {"eta1": -0.01}, {"eta2": -0.01}, {"eta1": math.nan},
        {"tau": -0.1}, {"tau": 1.1}, {"tau": math.nan},
        {"init": -0.001}, {"init": math.nan},
        {"upper": 0.0005}, {"upper": 0.0}, {"upper": math.nan},
    ],
)
def test_anticipatory_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        AnticipatoryLagrange(**kwargs)


@pytest.mark.parametrize("kwargs", [{"cost_limit": "25"}, {"eta1": None}, {"tau": True}])
def test_anticipatory_non_numbers(kwargs):
    with pytest.raises(TypeError):
        AnticipatoryLagrange(**kwargs)


@pytest.mark.parametrize("rule_cls", [AnticipatoryLagrange, PIDLagrange, TwoMultiplierLagrange])
@pytest.mark.parametrize("args", [(math.nan, 0.5), (math.inf, 0.5), (-1.0, 0.5), (10.0, math.nan), (10.0, math.inf)])
def test_update_refuses_nan_inf_and_negative_cost(rule_cls, args):
    rule = rule_cls()
    with pytest.raises(ValueError):
        rule.update(*args)


# ----------------------------------------------------------------------------- penalize


def test_penalize_values_by_hand():
    rule = AnticipatoryLagrange(init=0.25)
    r = np.array([1.0, -2.0, 0.5])
    c = np.array([0.0, 1.0, 2.0])
    # (r - 0.25 c) / 1.25
    np.testing.assert_allclose(rule.penalize(r, c), [0.8, -1.8, 0.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(rule.penalize(r, c, normalize=False), [1.0, -2.25, 0.0], rtol=0, atol=1e-15)
    assert float(rule.penalize(2.0, 4.0)) == approx((2.0 - 1.0) / 1.25)
    assert rule.penalize(r, c).dtype == np.float64


def test_penalize_refuses_bad_input():
    rule = AnticipatoryLagrange()
    with pytest.raises(ValueError, match="only the environment cost"):
        rule.penalize([1.0], [0.0], vlm_cost=[0.5])
    with pytest.raises(ValueError):
        rule.penalize([math.nan], [0.0])
    with pytest.raises(ValueError):
        rule.penalize([1.0], [math.inf])
    with pytest.raises(TypeError):
        rule.penalize([1.0], [0.0], normalize=1)


# ----------------------------------------------------------------------------- PIDLagrange


def omnisafe_pid_reference(costs, d=25.0, kp=0.1, ki=0.01, kd=0.01, d_delay=10, a_p=0.95, a_d=0.95,
                           penalty_max=100.0, init=0.001):
    """OmniSafe's pid_update with sum_norm = diff_norm = False, written with a history list, not a deque.

    The derivative compares D_cost with its value d_delay updates earlier, or with the initial 0.0
    while fewer updates than that have happened.
    """
    integral, p, cost_d, history = init, 0.0, 0.0, [0.0]  # history[n] = D_cost after n updates
    out = []
    for n, j_c in enumerate(costs, start=1):
        delta = j_c - d
        integral = max(0.0, integral + ki * delta)
        p = a_p * p + (1 - a_p) * delta
        cost_d = a_d * cost_d + (1 - a_d) * j_c
        delayed = history[max(0, n - d_delay)]
        lam = min(max(0.0, kp * p + integral + kd * max(0.0, cost_d - delayed)), penalty_max)
        history.append(cost_d)
        out.append(lam)
    return out


# Rising then falling costs, 15 epochs, so the derivative's delay queue fills and rolls over.
PID_COSTS = [35.0, 45.0, 30.0, 10.0, 5.0, 60.0, 80.0, 20.0, 25.0, 0.0, 40.0, 90.0, 15.0, 50.0, 70.0]


def test_pid_first_updates_by_hand():
    pid = PIDLagrange()
    assert pid.value == 0.0  # OmniSafe's multiplier is 0 until the first update
    # J=35: I = .001 + .01*10 = .101; P = .05*10 = .5; D_cost = .05*35 = 1.75; D = 1.75 - 0
    assert pid.update(35.0) == approx(0.1 * 0.5 + 0.101 + 0.01 * 1.75)
    # J=45: I = .101 + .2 = .301; P = .95*.5 + .05*20 = 1.475; D_cost = .95*1.75 + .05*45 = 3.9125;
    # the queue is [0, 1.75], so D = 3.9125 - 0
    assert pid.update(45.0) == approx(0.1 * 1.475 + 0.301 + 0.01 * 3.9125)
    assert pid.last_terms["p_term"] == approx(0.1475)
    assert pid.last_terms["i_term"] == approx(0.301)
    assert pid.last_terms["d_term"] == approx(0.039125)


def test_pid_matches_omnisafe_over_15_epochs():
    pid = PIDLagrange()
    got = [pid.update(j) for j in PID_COSTS]
    expected = omnisafe_pid_reference(PID_COSTS)
    assert got == [approx(x) for x in expected]
    # The comparison is sensitive to the delay: never dropping the initial 0 from the queue gives
    # other values after epoch 10.
    no_delay = omnisafe_pid_reference(PID_COSTS, d_delay=10**6)
    assert no_delay[:10] == [approx(x) for x in expected[:10]]
    assert any(abs(a - b) > 1e-6 for a, b in zip(no_delay[10:], expected[10:]))


def test_pid_other_gains_and_short_delay():
    kwargs = dict(kp=0.5, ki=0.05, kd=0.3, d_delay=3, a_p=0.8, a_d=0.6, init=0.0)
    pid = PIDLagrange(cost_limit=20.0, kp=0.5, ki=0.05, kd=0.3, d_delay=3, alpha_p=0.8, alpha_d=0.6, init=0.0)
    expected = omnisafe_pid_reference(PID_COSTS, d=20.0, **kwargs)
    assert [pid.update(j) for j in PID_COSTS] == [approx(x) for x in expected]


def test_pid_skips_epochs_without_episodes():
    pid = PIDLagrange()
    with_gaps = [35.0, None, 45.0, None, None, 30.0] + PID_COSTS[3:]
    got = [pid.update(j, 0.9) for j in with_gaps]  # a VLM cost is accepted and has no effect
    reference = omnisafe_pid_reference([j for j in with_gaps if j is not None])
    it = iter(reference)
    last = 0.0
    for j, value in zip(with_gaps, got):
        if j is not None:
            last = next(it)
        assert value == approx(last)
    # Every epoch counts as an update (as the callback counts it); the filters moved only on the others.
    assert pid.n_updates == len(with_gaps)


def test_pid_penalty_max_and_norm_flags():
    # J = 1025 with ki = 1: I = .001 + 1000, far above the cap.
    capped = PIDLagrange(ki=1.0)
    assert capped.update(1025.0) == 100.0
    uncapped = PIDLagrange(ki=1.0, sum_norm=True)  # OmniSafe: sum_norm lifts the penalty_max cap
    # .1 * (.05 * 1000) + 1000.001 + .01 * (.05 * 1025)
    assert uncapped.update(1025.0) == approx(5.0 + 1000.001 + 0.5125)
    diff = PIDLagrange(ki=1.0, diff_norm=True)  # diff_norm clips I to [0, 1] and lambda to <= 1
    assert diff.update(1025.0) == 1.0
    assert diff.integral == 1.0
    low = PIDLagrange(penalty_max=0.05)
    assert low.update(35.0) == 0.05


@pytest.mark.parametrize(
    "kwargs",
    [
        {"cost_limit": 0.0}, {"kp": -0.1}, {"ki": -0.1}, {"kd": math.nan}, {"d_delay": 0},
        {"alpha_p": 1.0}, {"alpha_p": -0.1}, {"alpha_d": 1.5}, {"penalty_max": 0.0},
        {"penalty_max": math.inf}, {"init": -1.0},
    ],
)
def test_pid_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        PIDLagrange(**kwargs)


@pytest.mark.parametrize("kwargs", [{"d_delay": 2.5}, {"sum_norm": "yes"}, {"diff_norm": 1}])
def test_pid_bad_argument_types(kwargs):
    with pytest.raises(TypeError):
        PIDLagrange(**kwargs)


# ----------------------------------------------------------------------------- TwoMultiplierLagrange


def test_two_multipliers_follow_their_formulas():
    rule = TwoMultiplierLagrange(cost_limit=10.0, eta1=0.1, eta2=0.5, tau=0.4, init=0.2, init_vlm=0.1)
    assert rule.values == (0.2, 0.1)
    steps = [
        ((12.0, 0.6), (0.4, 0.2)),     # l1 = .2 + .1*2, l2 = .1 + .5*.2
        ((None, 0.0), (0.4, 0.0)),     # no episode: l1 waits; l2 = .2 - .2
        ((4.0, 0.2), (0.0, 0.0)),      # l1 = .4 - .6 and l2 = 0 - .1, both clamped
        ((30.0, 1.0), (2.0, 0.3)),     # l1 = 0 + 2, l2 = 0 + .3
    ]
    for (j_c, v), (l1, l2) in steps:
        assert rule.update(j_c, v) == approx(l1)
        assert rule.value == approx(l1) and rule.value_vlm == approx(l2)
        assert rule.values == (approx(l1), approx(l2))
    # (r - l1 c - l2 c_vlm) / (1 + l1 + l2) with l1 = 2, l2 = .3
    r, c, cv = np.array([1.0, 3.0]), np.array([0.0, 1.0]), np.array([0.5, 1.0])
    np.testing.assert_allclose(rule.penalize(r, c, cv), [(1 - 0.15) / 3.3, (3 - 2 - 0.3) / 3.3], atol=1e-15)
    np.testing.assert_allclose(rule.penalize(r, c, cv, normalize=False), [0.85, 0.7], atol=1e-15)
    with pytest.raises(ValueError, match="vlm_cost"):
        rule.penalize(r, c)
    with pytest.raises(ValueError, match="VLM cost"):
        rule.update(10.0, None)


def test_two_multipliers_upper_caps_both():
    rule = TwoMultiplierLagrange(cost_limit=10.0, eta1=0.1, eta2=0.5, tau=0.4, init=0.2, init_vlm=0.1, upper=0.3)
    assert rule.update(30.0, 1.0) == 0.3  # l1 = .2 + 2 -> .3
    assert rule.value_vlm == 0.3         # l2 = .1 + .3 = .4 -> .3
    with pytest.raises(ValueError):
        TwoMultiplierLagrange(init=0.1, init_vlm=0.5, upper=0.2)


@pytest.mark.parametrize(
    "kwargs",
    [{"cost_limit": -1.0}, {"eta1": -1.0}, {"eta2": -1.0}, {"tau": 2.0}, {"init": -0.1}, {"init_vlm": -0.1},
     {"upper": 0.0}],
)
def test_two_multipliers_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        TwoMultiplierLagrange(**kwargs)


# ----------------------------------------------------------------------------- state


def _make_rules():
    return [
        AnticipatoryLagrange(cost_limit=10.0, eta1=0.1, eta2=0.5, tau=0.4, init=0.2, upper=5.0),
        PIDLagrange(cost_limit=20.0, d_delay=4),
        TwoMultiplierLagrange(cost_limit=10.0, eta1=0.1, eta2=0.5, tau=0.4),
    ]


INPUTS = [(j, v) for j, v in zip(PID_COSTS, np.linspace(0.0, 1.0, len(PID_COSTS)).tolist())]
INPUTS[7] = (None, 0.9)


@pytest.mark.parametrize("index", range(3))
def test_state_dict_round_trip_continues_identically(index):
    rule = _make_rules()[index]
    for j, v in INPUTS[:6]:
        rule.update(j, v)
    saved = json_round_trip(rule.state_dict())
    fresh = _make_rules()[index]
    fresh.load_state_dict(saved)
    rebuilt = rule_from_state_dict(saved)
    for j, v in INPUTS[6:]:
        expected = rule.update(j, v)
        assert fresh.update(j, v) == expected
        assert rebuilt.update(j, v) == expected
        assert fresh.values == rule.values and fresh.last_terms == rule.last_terms
    assert fresh.n_updates == rule.n_updates


def test_pid_round_trip_against_the_reference():
    pid = PIDLagrange(d_delay=10)
    for j in PID_COSTS[:7]:
        pid.update(j)
    resumed = PIDLagrange(d_delay=10)
    resumed.load_state_dict(json_round_trip(pid.state_dict()))
    got = [resumed.update(j) for j in PID_COSTS[7:]]
    assert got == [approx(x) for x in omnisafe_pid_reference(PID_COSTS)[7:]]


def test_load_state_dict_validates():
    rule = AnticipatoryLagrange()
    good = rule.state_dict()
    with pytest.raises(ValueError, match="PIDLagrange"):
        rule.load_state_dict(PIDLagrange().state_dict())
    bad = copy.deepcopy(good); bad["version"] = 99
    with pytest.raises(ValueError, match="version"):
        rule.load_state_dict(bad)
    with pytest.raises(ValueError, match="eta2"):
        rule.load_state_dict(AnticipatoryLagrange(eta2=0.0).state_dict())
    bad = copy.deepcopy(good); del bad["state"]["lambda"]
    with pytest.raises(ValueError, match="lambda"):
        rule.load_state_dict(bad)
    bad = copy.deepcopy(good); bad["state"]["lambda"] = -1.0
    with pytest.raises(ValueError):
        rule.load_state_dict(bad)
    bad = copy.deepcopy(good); del bad["config"]
    with pytest.raises(ValueError):
        rule.load_state_dict(bad)
    pid = PIDLagrange(d_delay=3)
    bad = pid.state_dict(); bad["state"]["cost_ds"] = [0.0] * 4
    with pytest.raises(ValueError, match="cost_ds"):
        pid.load_state_dict(bad)
    with pytest.raises(ValueError, match="unknown rule type"):
        rule_from_state_dict({"type": "Nope", "config": {}})
    assert rule.value == 0.001  # refused loads changed nothing


def test_rules_share_the_interface():
    for rule in _make_rules():
        assert isinstance(rule, LagrangeRule)
        assert isinstance(rule.value, float) and isinstance(rule.values, tuple)
        assert json_round_trip(rule.state_dict()) == rule.state_dict()


# ----------------------------------------------------------------------------- VLG


@pytest.mark.parametrize("gain, g_of", [("amplify", lambda v: 1.0 + v), ("scale", lambda v: v)])
def test_vlg_steps_lambda_by_its_gain_of_the_vlm_cost(gain, g_of):
    # The paper's VLG ("amplify"): lambda + eta g(c_vlm) (J_C - d) with the VLM entering ungated,
    # so a danger reading can only enlarge the step; "scale" is the toolkit's reading before 0.2.
    from vlmsafe_wrappers.lagrange import VLGLagrange

    rule = VLGLagrange(cost_limit=25.0, eta1=0.035, init=0.001, gain=gain)
    lam = 0.001
    for j_c, v in [(45.0, 0.5), (None, 0.9), (10.0, 0.2), (30.0, 0.0), (100.0, 1.0)]:
        if j_c is not None:
            lam = max(0.0, lam + 0.035 * g_of(v) * (j_c - 25.0))
        assert rule.update(j_c, v) == pytest.approx(lam)
    assert rule.requires_vlm_cost
    with pytest.raises(ValueError, match="VLM cost"):
        rule.update(30.0, None)
    restored = rule_from_state_dict(json.loads(json.dumps(rule.state_dict())))
    assert restored.value == rule.value and restored.update(40.0, 0.5) == rule.update(40.0, 0.5)
    assert restored.gain == gain


def test_vlg_amplifies_where_the_scaled_step_would_shrink():
    from vlmsafe_wrappers.lagrange import VLGLagrange

    for v in (0.0, 0.3, 1.0):
        amplified = VLGLagrange(init=0.0).update(35.0, v)
        assert amplified >= AnticipatoryLagrange(init=0.0, eta2=0.0).update(35.0, v)  # never below PPO-Lag's step
        assert amplified >= VLGLagrange(init=0.0, gain="scale").update(35.0, v)
    with pytest.raises(ValueError, match="gain must be one of"):
        VLGLagrange(gain="double")


def test_a_vlg_state_file_from_before_gains_restores_as_the_scaled_step():
    from vlmsafe_wrappers.lagrange import VLGLagrange

    old = VLGLagrange(gain="scale")
    old.update(40.0, 0.5)
    saved = json.loads(json.dumps(old.state_dict()))
    del saved["config"]["gain"]  # what a lagrange.json of 0.1 holds
    assert rule_from_state_dict(saved).gain == "scale"
    legacy = VLGLagrange(gain="scale")
    legacy.load_state_dict(saved)
    assert legacy.value == old.value
    with pytest.raises(ValueError, match="gain: saved 'scale' vs this rule 'amplify'"):
        VLGLagrange().load_state_dict(saved)


# ----------------------------------------------------------------------------- optimizer="adam" (OmniSafe's Lagrange)

# A noisy cost sequence around d = 25 (the setting), with epochs that ended no episode.
_RNG = np.random.default_rng(12)
ADAM_COSTS: list[float | None] = [float(max(0.0, x)) for x in 25.0 + 15.0 * _RNG.standard_normal(60)]
for _i in (3, 17, 40):
    ADAM_COSTS[_i] = None
ADAM_VLM = [float(x) for x in _RNG.uniform(0.0, 1.0, 60)]


def omnisafe_adam_reference(grads, init, lr, upper=None):
    """OmniSafe's Lagrange written out: Adam (torch's defaults) on loss = -lambda * g, then clamp_(0, upper).

    ``grads`` are the g of each epoch (None: no step). Adam with the bias corrections by hand.
    """
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    lam, m, v, t, out = init, 0.0, 0.0, 0, []
    for g in grads:
        if g is not None:
            grad = -g  # d/d lambda of -lambda * g
            t += 1
            m = beta1 * m + (1 - beta1) * grad
            v = beta2 * v + (1 - beta2) * grad**2
            m_hat, v_hat = m / (1 - beta1**t), v / (1 - beta2**t)
            lam = lam - lr * m_hat / (math.sqrt(v_hat) + eps)
            lam = min(max(lam, 0.0), upper if upper is not None else math.inf)
        out.append(lam)
    return out


def adam_close(x):
    # torch divides sqrt(v) by sqrt(1 - beta2^t) before adding eps; the textbook form divides v: equal to ~1e-15.
    return pytest.approx(x, rel=1e-9, abs=1e-12)


def test_adam_eta2_zero_is_omnisafes_lagrange():
    rule = AnticipatoryLagrange(cost_limit=25.0, eta1=0.035, eta2=0.0, init=0.001, optimizer="adam")
    got = [rule.update(j) for j in ADAM_COSTS]
    grads = [None if j is None else j - 25.0 for j in ADAM_COSTS]
    assert got == [adam_close(x) for x in omnisafe_adam_reference(grads, 0.001, 0.035)]
    assert rule.eta1_term == approx(0.035 * (ADAM_COSTS[-1] - 25.0))  # the terms are still logged as in sgd


def test_adam_with_the_vlm_term_and_a_cap():
    rule = AnticipatoryLagrange(cost_limit=25.0, eta1=0.035, eta2=0.01, tau=0.5, init=0.001, upper=0.1,
                                optimizer="adam")
    got = [rule.update(j, v) for j, v in zip(ADAM_COSTS, ADAM_VLM)]
    # loss = -lambda ((J_C - d) + (eta2 / eta1) (mean_cvlm - tau)); an episode-less epoch keeps the VLM part.
    grads = [(0.0 if j is None else j - 25.0) + (0.01 / 0.035) * (v - 0.5) for j, v in zip(ADAM_COSTS, ADAM_VLM)]
    expected = omnisafe_adam_reference(grads, 0.001, 0.035, upper=0.1)
    assert got == [adam_close(x) for x in expected]
    assert max(got) == 0.1 and min(got) == 0.0  # both ends of the clamp were reached


def test_adam_matches_torch_adam_on_a_scalar_parameter():
    torch = pytest.importorskip("torch")
    for upper in (None, 0.5):
        # OmniSafe's Lagrange, as it builds it (float64 here so the comparison is tight; OmniSafe's is float32).
        lagrangian_multiplier = torch.nn.Parameter(torch.as_tensor(0.001, dtype=torch.float64), requires_grad=True)
        optimizer = torch.optim.Adam([lagrangian_multiplier], lr=0.035)
        rule = AnticipatoryLagrange(cost_limit=25.0, eta1=0.035, eta2=0.0, upper=upper, optimizer="adam")
        for j in ADAM_COSTS:
            if j is not None:
                optimizer.zero_grad()
                loss = -lagrangian_multiplier * (j - 25.0)
                loss.backward()
                optimizer.step()
                lagrangian_multiplier.data.clamp_(0.0, upper)
            assert rule.update(j) == pytest.approx(lagrangian_multiplier.item(), rel=1e-12, abs=1e-15)


def test_adam_moves_lambda_far_less_than_the_plain_step_on_large_violations():
    sgd, adam = AnticipatoryLagrange(eta2=0.0), AnticipatoryLagrange(eta2=0.0, optimizer="adam")
    for _ in range(10):
        sgd.update(125.0), adam.update(125.0)
    assert sgd.value == approx(0.001 + 10 * 0.035 * 100.0)
    assert 0.3 < adam.value < 0.36  # about eta1 per step, whatever the size of J_C - d


def test_vlg_and_two_multiplier_with_adam():
    from vlmsafe_wrappers.lagrange import VLGLagrange

    for gain, g_of in (("amplify", lambda v: 1.0 + v), ("scale", lambda v: v)):
        vlg = VLGLagrange(cost_limit=25.0, eta1=0.035, optimizer="adam", gain=gain)
        got = [vlg.update(j, v) for j, v in zip(ADAM_COSTS, ADAM_VLM)]
        grads = [None if j is None else g_of(v) * (j - 25.0) for j, v in zip(ADAM_COSTS, ADAM_VLM)]
        assert got == [adam_close(x) for x in omnisafe_adam_reference(grads, 0.001, 0.035)]

    two = TwoMultiplierLagrange(cost_limit=25.0, eta1=0.035, eta2=0.01, tau=0.5, init_vlm=0.002, optimizer="adam")
    values = [(two.update(j, v), two.value_vlm) for j, v in zip(ADAM_COSTS, ADAM_VLM)]
    lam1 = omnisafe_adam_reference([None if j is None else j - 25.0 for j in ADAM_COSTS], 0.001, 0.035)
    lam2 = omnisafe_adam_reference([v - 0.5 for v in ADAM_VLM], 0.002, 0.01)
    assert [a for a, _ in values] == [adam_close(x) for x in lam1]
    assert [b for _, b in values] == [adam_close(x) for x in lam2]


def _adam_rules():
    from vlmsafe_wrappers.lagrange import VLGLagrange

    return [
        AnticipatoryLagrange(cost_limit=25.0, eta2=0.01, upper=3.0, optimizer="adam"),
        VLGLagrange(cost_limit=25.0, optimizer="adam"),
        TwoMultiplierLagrange(cost_limit=25.0, optimizer="adam"),
    ]


@pytest.mark.parametrize("index", range(3))
def test_adam_state_round_trip_continues_identically(index):
    rule = _adam_rules()[index]
    for j, v in zip(ADAM_COSTS[:30], ADAM_VLM[:30]):
        rule.update(j, v)
    saved = json_round_trip(rule.state_dict())
    assert saved["config"]["optimizer"] == "adam" and saved["state"]["adam"]["step"] > 0
    fresh, rebuilt = _adam_rules()[index], rule_from_state_dict(saved)
    fresh.load_state_dict(saved)
    for j, v in zip(ADAM_COSTS[30:], ADAM_VLM[30:]):
        expected = rule.update(j, v)
        assert fresh.update(j, v) == expected and rebuilt.update(j, v) == expected  # bit for bit
        assert fresh.values == rule.values


def test_adam_arguments_and_state_are_checked():
    with pytest.raises(ValueError, match="learning rate"):
        AnticipatoryLagrange(eta1=0.0, optimizer="adam")
    with pytest.raises(ValueError, match="optimizer must be one of"):
        AnticipatoryLagrange(optimizer="rmsprop")
    rule = AnticipatoryLagrange(optimizer="adam")
    rule.update(30.0, 0.6)
    good = rule.state_dict()
    with pytest.raises(ValueError, match="optimizer: saved 'adam' vs this rule 'sgd'"):
        AnticipatoryLagrange().load_state_dict(good)
    for change, match in [
        (lambda s: s.pop("adam"), "lacks 'adam'"),
        (lambda s: s["adam"].update(v=-1.0), "must be >= 0"),
        (lambda s: s["adam"].update(step=0), "step 0"),
        (lambda s: s["adam"].update(m=float("nan")), "finite"),
        (lambda s: s["adam"].update(step=1.5), "integer"),
    ]:
        bad = copy.deepcopy(good)
        change(bad["state"])
        with pytest.raises(ValueError, match=match):
            AnticipatoryLagrange(optimizer="adam").load_state_dict(bad)
    sgd_state = AnticipatoryLagrange().state_dict()
    sgd_state["state"]["adam"] = good["state"]["adam"]
    with pytest.raises(ValueError, match="optimizer='sgd'"):
        AnticipatoryLagrange().load_state_dict(sgd_state)


def test_pid_counts_an_epoch_without_episodes_and_keeps_lambda():
    # The callback counts every epoch as an update and a resumed run checks the two counts agree.
    pid = PIDLagrange(cost_limit=10.0, kp=0.0, kd=0.0, ki=0.5, init=0.0)
    pid.update(12.0)
    state = pid.state_dict()["state"]
    assert pid.update(None) == 1.0 and pid.n_updates == 2
    assert pid.last_terms == {"p_term": None, "i_term": None, "d_term": None}
    after = pid.state_dict()["state"]
    assert {k: v for k, v in after.items() if k not in ("n_updates", "last_terms")} == {
        k: v for k, v in state.items() if k not in ("n_updates", "last_terms")}

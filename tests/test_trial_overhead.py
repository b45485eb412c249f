"""The per-step overhead outside the filter (issue 17), cut without changing any output.

* An action is validated once per filtered step: the filter validates the agent's action (the outer
  boundary) and hands the env its own control through ``SafeControlEnv.trust_next_action``; a
  direct ``env.step`` still validates everything it is given.
* ``validate_action`` sums a small action on floats; the same actions pass and fail.
* ``SafeControlEnv._info``'s cost flag by ``map(operator.lt, …)`` is the ``h < 0.0`` rule (NaN, −0.0).
* The FxTS tracker's roundings (``round_decimal``) are ``round``'s results bit for bit.
"""

from __future__ import annotations

import hashlib
import math
import struct

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RescaleAction

from agents.ailon_tracker import round_decimal
from agents.registry import make_agent
from safe_envs.env import validate_action
from safe_envs.errors import InvalidActionError
from wrappers import make_filter

INTERSECTION = "safe_envs/Intersection-v0"


def _counting_checks(env):
    """Count the base env's check_action calls (an instance attribute shadowing the method)."""
    base = env.unwrapped
    calls = []
    original = base.check_action

    def counted(action):
        calls.append(action)
        return original(action)

    base.check_action = counted
    return calls


def _filtered(filter_name="ff-cbf", **filter_options):
    env = make_filter(gym.make(INTERSECTION, disable_env_checker=True), filter_name, record_timing=False, **filter_options)
    env.reset(seed=3)
    return env


def test_a_filtered_step_validates_the_action_once():
    env = _filtered()
    calls = _counting_checks(env)
    policy = make_agent(None, env)
    base = env.unwrapped
    for _ in range(5):
        env.step(policy.act(base.state, base.t))
    assert len(calls) == 5  # the agent's action, by the filter's action chain; the env trusted the filter's u


def test_an_action_wrapper_below_the_filter_makes_the_env_validate_again():
    inner = gym.make(INTERSECTION, disable_env_checker=True)
    low, high = inner.action_space.low, inner.action_space.high
    env = make_filter(RescaleAction(inner, -np.ones_like(low), np.ones_like(high)), "ff-cbf", record_timing=False)
    env.reset(seed=3)
    calls = _counting_checks(env)
    env.step(np.zeros(env.action_space.shape))
    assert len(calls) == 2  # the wrapper hands the env a new array: it is validated like any action


def test_a_direct_step_is_never_unchecked():
    env = gym.make(INTERSECTION, disable_env_checker=True)
    env.reset(seed=0)
    base = env.unwrapped
    trusted = np.zeros(env.action_space.shape)
    base.trust_next_action(trusted)
    with pytest.raises(InvalidActionError):  # another object than the trusted one: validated
        env.step(np.full(env.action_space.shape, np.nan))
    bad = np.full(env.action_space.shape, np.inf)
    base.trust_next_action(bad)
    env.reset(seed=0)  # a reset drops the trust
    with pytest.raises(InvalidActionError):
        env.step(bad)


def test_the_trust_is_spent_by_the_next_step_even_one_that_raises():
    env = gym.make(INTERSECTION, disable_env_checker=True, horizon=0.01)
    env.reset(seed=0)
    base = env.unwrapped
    env.step(np.zeros(env.action_space.shape))  # the one-step episode is over
    bad = np.full(env.action_space.shape, np.nan)
    base.trust_next_action(bad)
    with pytest.raises(Exception):
        env.step(bad)  # EpisodeOverError: spends the trust
    env.reset(seed=0)
    with pytest.raises(InvalidActionError):
        env.step(bad)


def test_a_user_backup_control_is_validated_by_the_env():
    def nan_backup(t, x, u_nominal):
        return np.full_like(u_nominal, np.nan)

    env = _filtered("ff-cbf", fallback=nan_backup)
    filt = env
    base = env.unwrapped
    # a nominal no QP can follow makes the filter apply its fallback: the NaN backup must not reach the plant
    original = filt.filter

    def failing(t, x, u_nominal):
        u, diag = original(t, x, u_nominal)
        return filt._backup(t, x, u_nominal), dict(diag, fallback="nan_backup")

    filt.filter = failing
    with pytest.raises(InvalidActionError):
        env.step(np.zeros(base.action_space.shape))


def _trajectory_digest(env, policy, steps):
    base = env.unwrapped
    digest = hashlib.sha256()
    for _ in range(steps):
        _, reward, term, trunc, info = env.step(policy.act(base.state, base.t))
        digest.update(base.state.tobytes())
        digest.update(struct.pack("d", reward))
        digest.update(repr(info).encode())
        if term or trunc:
            break
    return digest.hexdigest()


@pytest.mark.parametrize("filter_name", ["cbf", "ff-cbf", "rff-cbf"])
def test_the_trusted_path_changes_no_output(filter_name):
    digests = []
    for trust in (True, False):
        env = _filtered(filter_name)
        if not trust:
            env.actions._trust = None  # the filter offers nothing: the env validates every action
        digests.append(_trajectory_digest(env, make_agent(None, env), 300))
    assert digests[0] == digests[1]


def _old_validate(action, shape):
    """The previous finiteness rule: numpy's sum, then the per-entry test."""
    a = np.asarray(action, dtype=float)
    if a.shape != shape:
        raise InvalidActionError("shape")
    with np.errstate(over="ignore", invalid="ignore"):  # numpy warns where the new rule's float sum is silent
        total = a.sum()
    if not math.isfinite(total) and not np.all(np.isfinite(a)):
        raise InvalidActionError("finite")
    return a


@pytest.mark.parametrize(
    "action",
    [
        np.array([1e308, 1e308, -1e308]),  # the sum overflows, every entry is finite
        np.array([np.inf, -np.inf, 0.0]),  # the sum is NaN
        np.array([np.nan, 0.0, 1.0]),
        np.array([-0.0, 5e-324, -1.7e308]),
        np.arange(3),  # integers are real numbers
    ],
)
def test_validate_action_accepts_and_rejects_what_it_did(action):
    outcomes = []
    for check in (validate_action, _old_validate):
        try:
            outcomes.append(check(action, (3,)).tobytes())
        except InvalidActionError:
            outcomes.append("rejected")
    assert outcomes[0] == outcomes[1]


def test_validate_action_of_a_large_or_zero_dimensional_action():
    big = np.ones(500)
    assert validate_action(big, (500,)) is big
    big[123] = np.nan
    with pytest.raises(InvalidActionError, match="finite"):
        validate_action(big, (500,))
    assert validate_action(np.array(2.0), ()).shape == ()
    with pytest.raises(InvalidActionError, match="finite"):
        validate_action(np.array(np.inf), ())


def _cost_by_generator(constraints):
    return 1.0 if any(h < 0.0 for h in constraints.values()) else 0.0


@pytest.mark.parametrize(
    "values",
    [
        [1.0, 2.0, 3.0],
        [1.0, -1e-300, 3.0],
        [np.nan, -1.0],  # NaN is not a violation; the −1 is
        [np.nan, 1.0],
        [-0.0, 0.0],  # −0.0 < 0.0 is false
        [np.float64(-2.0), 1.0],
        [],
    ],
)
def test_the_cost_flag_is_the_h_below_zero_rule(values):
    env = gym.make(INTERSECTION, disable_env_checker=True)
    env.reset(seed=0)
    base = env.unwrapped
    constraints = {f"h{i}": v for i, v in enumerate(values)}
    base.constraint_values = lambda: constraints
    info = base._info()
    assert info["cost"] == _cost_by_generator(constraints)
    assert list(info)[:3] == ["t", "constraints", "cost"]


def test_round_decimal_is_round_bit_for_bit():
    rng = np.random.default_rng(17)
    cases = list(rng.uniform(-60, 60, 20000)) + list(rng.uniform(-1, 1, 5000) * 10.0 ** rng.integers(-12, 5, 5000))
    # halves and their neighbours: the values where fl(x·10ⁿ) may fall on the wrong side of a tie
    for k in rng.integers(-4000, 4000, 2000).tolist():
        for nd in (2, 12):
            x = (k + 0.5) / 10.0**nd
            cases += [x, math.nextafter(x, math.inf), math.nextafter(x, -math.inf)]
    cases += [0.0, -0.0, -0.004, 0.004, -0.005, 0.005, 0.015, 2.675, 1e300, -1e300, 5e-324, 4503599627370.4961]
    cases += [math.inf, -math.inf, math.nan, 2.0**52 / 100, -(2.0**52) / 100]
    for x in cases:
        x = float(x)
        for nd in (2, 12):
            ours, theirs = round_decimal(x, 10.0**nd, nd), round(x, nd)
            assert struct.pack("d", ours) == struct.pack("d", theirs) or (math.isnan(ours) and math.isnan(theirs)), (x, nd)

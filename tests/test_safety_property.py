"""Safety as a property over every registered (env, filter) pair (issue 10; runner: tests/safety_property.py).

From random starts near a constraint boundary, with adversarial nominal actions, no step that
starts in the safe set and whose QP reported "optimal" may end with some h < −1e-6 — for every
filter with a guarantee on the env's plant. New env ids and filter names are picked up from the
registries automatically. The counts per pair are in docs/reliability.md.
"""

import pytest

from tests.safety_property import all_pairs, run_pair

PAIRS = all_pairs()


def _check(env_id, filter_name, steps):
    result = run_pair(env_id, filter_name, steps, seed=0)
    if not result.applicable:
        assert filter_name in result.reason  # the ConfigError says which filter does not apply and why
        return result
    assert result.steps == steps
    if result.guaranteed:
        assert result.violations == 0, (
            f"{env_id} [{filter_name}]: {result.violations} of {result.counted_steps} certified steps ended with h < −1e-6 "
            f"(min h = {result.min_h_after_optimal:.3g})"
        )
    return result


@pytest.mark.parametrize("env_id,filter_name", PAIRS, ids=[f"{e.split('/')[1]}-{f}" for e, f in PAIRS])
def test_no_unsafe_step_after_an_optimal_qp(env_id, filter_name):
    _check(env_id, filter_name, 100)


def test_the_property_is_not_vacuous():
    """Unfiltered, the same starts and actions do leave the safe set; filtered, steps are counted."""
    env_id = "safe_envs/ShootTheGap-v0"
    assert run_pair(env_id, "none", 300, seed=0).violations > 0
    assert run_pair(env_id, "pro", 150, seed=0).counted_steps > 100


@pytest.mark.slow
@pytest.mark.parametrize("env_id,filter_name", PAIRS, ids=[f"{e.split('/')[1]}-{f}" for e, f in PAIRS])
def test_no_unsafe_step_after_an_optimal_qp_long(env_id, filter_name):
    _check(env_id, filter_name, 100_000)

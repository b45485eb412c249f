"""The generation-time folds of safe_envs.expressions (issue 17): each folded form against the unfolded
one on ±0.0, NaN, ±inf and random floats, compared bit for bit (struct bytes, so −0.0 ≠ +0.0 and any
NaN equals any NaN by its class, not its payload); the non-exact rewrites stay unfolded."""

import math
import struct

import numpy as np
import pytest

from safe_envs.expressions import (
    SourceBuilder,
    difference,
    linear_combination,
    product,
    quotient,
    shared,
)

SPECIAL = [0.0, -0.0, math.nan, math.inf, -math.inf, 1.0, -1.0, 5e-324, 1.7976931348623157e308]


def _floats(seed=0, n=200):
    rng = np.random.default_rng(seed)
    scaled = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
    return SPECIAL + scaled.tolist()


def _bits(v: float):
    return "nan" if math.isnan(v) else struct.pack("<d", v)


def _evaluate(expr: str, a: float) -> float:
    return eval(expr, {"math": math}, {"a": a})


@pytest.mark.parametrize(
    "folded,unfolded",
    [
        (product("a", "1.0"), "a * 1.0"),
        (product("1.0", "a"), "1.0 * a"),
        (quotient("a", "1.0"), "a / 1.0"),
        (difference("a", "0.0"), "a - 0.0"),
        (linear_combination(["1.0", "a"], ["a", "1.0"]), "1.0 * a + a * 1.0"),
    ],
)
def test_each_fold_equals_the_unfolded_form_bit_for_bit(folded, unfolded):
    assert folded != unfolded  # the fold did something
    for a in _floats():
        assert _bits(_evaluate(folded, a)) == _bits(_evaluate(unfolded, a)), (folded, a)


@pytest.mark.parametrize("x,y", [(2.0, 3.1), (-0.0, 0.1), (0.1, -7.3), (1e300, 1e-300), (-2.5, 0.0)])
def test_two_finite_literals_are_computed_at_generation_time_as_the_step_would(x, y):
    for fold, op in ((product, "*"), (difference, "-"), (quotient, "/")):
        if op == "/" and y == 0.0:
            assert fold(repr(x), repr(y)) == f"{x!r} / {y!r}"  # a division by zero is left to the step
            continue
        folded, exact = fold(repr(x), repr(y)), eval(f"{x!r} {op} {y!r}")
        if math.isfinite(exact):
            assert _bits(float(folded)) == _bits(exact)
        else:  # an overflow has no literal: left to the step
            assert folded == f"{x!r} {op} {y!r}"


@pytest.mark.parametrize(
    "expr,inexact",
    [
        (product("a", "0.0"), "0.0"),  # NaN·0 and inf·0 are NaN, −1·0 is −0.0
        (product("0.0", "a"), "0.0"),
        (difference("a", "-0.0"), "a"),  # −0.0 − (−0.0) is +0.0
        (product("a", "-1.0"), "-a"),  # kept as a product: not in the rule set
    ],
)
def test_rewrites_that_are_not_exact_are_not_made(expr, inexact):
    assert expr != inexact
    differs = any(_bits(_evaluate(expr, a)) != _bits(_evaluate(inexact, a)) for a in _floats())
    assert differs or inexact == "-a"  # the first three would change some output; −a is exact but not folded


def test_overflowing_literals_are_not_folded():
    assert product("1e300", "1e300") == "1e300 * 1e300"


def test_shared_subexpressions_are_computed_once_and_names_pass_through():
    code = SourceBuilder()
    first = shared(code, ("k",), "x0 - 1.0")
    assert shared(code, ("k",), "x0 - 1.0") == first
    assert shared(code, ("other",), "x0") == "x0" and shared(code, ("lit",), "2.0") == "2.0"
    assert code.lines == [f"    {first} = x0 - 1.0"]


def test_shoot_the_gap_rows_share_the_obstacles_common_offset():
    import gymnasium as gym

    import safe_envs  # noqa: F401
    from wrappers import make_filter

    f = make_filter(gym.make("safe_envs/ShootTheGap-v0", disable_env_checker=True), "blr")
    f.reset(seed=0)
    source = f.compiled_step.source
    # both ellipses are centred at x = 1: (x0 − 1), its square and 2·(x0 − 1) each appear once
    assert source.count("x0 - 1.0") == 1 and source.count("2.0 * (x0 - 1.0)") == 0
    assert " 1.0 * " not in source and " * 1.0 " not in source

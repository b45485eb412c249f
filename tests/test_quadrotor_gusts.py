"""The seeded gust field (safe_envs/disturbances/gusts.py)."""

import math

import numpy as np
import pytest

from safe_envs.disturbances import GustField
from safe_envs.errors import ConfigError
from safe_envs.testing import numerical_jacobian


def test_same_seed_same_field_and_batched_shapes():
    p = np.random.default_rng(0).normal(size=(4, 5, 3))
    a, b, c = GustField(7, amplitude=1.5), GustField(7, amplitude=1.5), GustField(8, amplitude=1.5)
    assert a.velocity(0.2, p).shape == (4, 5, 3)
    assert np.array_equal(a.velocity(0.2, p), b.velocity(0.2, p))
    assert not np.allclose(a.velocity(0.2, p), c.velocity(0.2, p))
    # batched evaluation equals pointwise evaluation
    assert np.allclose(a.velocity(0.2, p)[1, 2], a.velocity(0.2, p[1, 2]))


def test_derivatives_match_finite_differences():
    g = GustField(np.random.default_rng(3), amplitude=2.0, n_modes=16, length_scale=1.5, time_scale=2.0)
    p = np.array([0.3, -1.2, 2.0])
    assert np.allclose(g.jacobian(0.7, p), numerical_jacobian(lambda q: g.velocity(0.7, q), p), atol=1e-7)
    dt = (g.velocity(0.7 + 1e-6, p) - g.velocity(0.7 - 1e-6, p)) / 2e-6
    assert np.allclose(g.time_derivative(0.7, p), dt, atol=1e-6)


def test_frozen_field_is_constant_in_time_and_bounded():
    g = GustField(1, amplitude=3.0, n_modes=8)
    p = np.random.default_rng(1).uniform(-5, 5, size=(200, 3))
    assert np.array_equal(g.velocity(0.0, p), g.velocity(10.0, p))
    assert np.all(np.linalg.norm(g.velocity(0.0, p), axis=-1) <= g.speed_bound + 1e-12)


def test_amplitude_is_the_per_component_rms_over_draws():
    v = np.array([GustField(s, amplitude=2.0, n_modes=32).velocity(0.0, np.zeros(3)) for s in range(1500)])
    # standard error of a std estimate from 1500 samples is ~2 %; 10 % is a loose, failing-capable band
    assert np.all(np.abs(v.std(axis=0) - 2.0) < 0.2)
    assert np.all(np.abs(v.mean(axis=0)) < 0.2)


def test_other_dimensions_and_bad_input():
    g = GustField(0, dim=2, components=1)
    assert g.velocity(0.0, np.zeros((3, 2))).shape == (3, 1)
    with pytest.raises(ConfigError):
        g.velocity(0.0, np.zeros(3))
    for bad in ({"amplitude": -1.0}, {"n_modes": 0}, {"length_scale": 0.0}, {"time_scale": -1.0}, {"dim": 0}):
        with pytest.raises(ConfigError):
            GustField(0, **bad)
    assert math.isinf(GustField(0).time_scale)

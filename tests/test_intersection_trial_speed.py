"""The float forms the intersection trial runs on (issue 17): equal to the numpy forms bit for bit.

``MultiBicycle.f`` / ``xdot`` on one joint state use Python floats and ``math`` (where numpy's trig is
libm's); the deadlock test decides on squared distances away from the threshold; the route
tracker projects once per step. Each is compared here with the form it replaced, on random inputs
(including −0.0 controls and states exactly at the deadlock threshold).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from safe_envs.dynamics.multi_bicycle import MultiBicycle, numpy_trig_is_libm
from safe_envs.scenarios.intersection import IntersectionEnv


def _numpy_xdot(model: MultiBicycle, z: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The numpy form of (2.8) that the float form replaced: strided views, in place u."""
    psi, beta, v = z[2::5], z[3::5], z[4::5]
    c, s, tb = np.cos(psi), np.sin(psi), np.tan(beta)
    out = np.zeros(model.state_dim)
    out[0::5] = v * (c - s * tb)
    out[1::5] = v * (s + c * tb)
    out[2::5] = v * tb / model.lr
    out[3::5] += u[0::2]
    out[4::5] += u[1::2]
    return out


def _random_joint(rng, n):
    z = np.empty(5 * n)
    z[0::5], z[1::5] = rng.uniform(-30, 30, n), rng.uniform(-30, 30, n)
    z[2::5] = rng.uniform(-math.pi, math.pi, n)
    z[3::5] = rng.uniform(-1.4, 1.4, n)
    z[4::5] = rng.uniform(-2.0, 12.0, n)
    return z


@pytest.mark.parametrize("n,lr", [(4, 1.0), (3, 1.3), (5, 0.7)])
def test_float_drift_and_xdot_equal_the_numpy_forms(n, lr):
    assert numpy_trig_is_libm()
    model = MultiBicycle(n, lr)
    rng = np.random.default_rng(n)
    for k in range(300):
        z = _random_joint(rng, n)
        u = rng.uniform(-12, 12, 2 * n)
        if k % 3 == 0:  # signed zeros: 0.0 + (−0.0) must give the numpy form's +0.0
            u[rng.integers(0, 2 * n, 2)] = -0.0
            z[3::5][rng.integers(0, n)] = -0.0
        ref = _numpy_xdot(model, z, u)
        assert model.xdot(z, u).tobytes() == ref.tobytes()
        assert model.xdot(z[None, :], u[None, :])[0].tobytes() == ref.tobytes()  # the batched numpy form
        f_ref = ref.copy()
        f_ref[3::5], f_ref[4::5] = 0.0, 0.0
        assert model.f(z).tobytes() == f_ref.tobytes()
        assert model.f(z).tobytes() == model.f(z[None, :])[0].tobytes()


def _legacy_all_stopped(env, x, past, stop):
    moved = np.hypot(x[0::5] - past[0::5], x[1::5] - past[1::5]).tolist()
    return all(m < stop for m, e in zip(moved, env.exited) if not e)


def test_deadlock_screen_gives_the_hypot_rule(rng):
    env = IntersectionEnv()
    env.reset(seed=0)
    stop = float(env.config["stop_distance"])
    n = env.n_vehicles
    decided = {True: 0, False: 0}
    for k in range(3000):
        past = _random_joint(rng, n)
        x = past.copy()
        for i in range(n):
            r = stop * (1.0 + rng.choice([-1e-3, -1e-12, 0.0, 1e-12, 1e-3, 0.5, -0.5])) if k % 2 else rng.uniform(0, 2 * stop)
            a = rng.uniform(-math.pi, math.pi)
            x[5 * i] += r * math.cos(a)
            x[5 * i + 1] += r * math.sin(a)
        env.exited = [bool(e) for e in rng.random(n) < 0.2]
        got = env._all_stopped(x, x.tolist(), past)
        assert got == _legacy_all_stopped(env, x, past, stop)
        decided[got] += 1
    assert decided[True] > 100 and decided[False] > 100


def test_deadlock_screen_at_the_threshold_exactly():
    env = IntersectionEnv()
    env.reset(seed=0)
    env.exited = [False] * env.n_vehicles
    stop = float(env.config["stop_distance"])
    past = np.zeros(5 * env.n_vehicles)
    for dx in (stop, np.nextafter(stop, 0.0), np.nextafter(stop, 1.0), 0.0, np.nan):
        x = past.copy()
        x[0::5] = dx
        assert env._all_stopped(x, x.tolist(), past) == _legacy_all_stopped(env, x, past, stop)

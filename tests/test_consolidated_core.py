"""The consolidated CBF core (thesis (6.18), (6.43)–(6.45)): exact derivatives vs central differences."""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.constraints.reach_set import DiskExterior, ShrinkingReachSet
from safe_envs.constraints.state_bounds import LowerLimit, SquaredLimit, UpperLimit
from safe_envs.dynamics.bicycle import DynamicBicycle
from safe_envs.errors import ConfigError
from safe_envs.spec import InputBounds, SafetySpec
from safe_envs.testing import numerical_jacobian, relative_error
from wrappers.cbf.base import Measurement, StepContext
from wrappers.cbf.class_k import Linear
from wrappers.cbf.consolidated import (
    ConsolidatedCBF,
    ConsolidatedState,
    ConstituentJet,
    ExponentialKernel,
    Power,
    StaticWeights,
    class_k_second_derivative,
)

MODEL = DynamicBicycle(lr=1.0)
CONS = (
    DiskExterior("obs", (1.0, 1.2), 0.45, scale=3.0),
    ShrinkingReachSet("reach", (2.0, 2.0), 0.1, 4.0, 5.0),
    SquaredLimit("speed", 4, 2.0, scale=5.0),
    SquaredLimit("slip", 3, np.pi / 3, scale=5.0),
)
BOUNDS = InputBounds.symmetric([np.pi / 2, 0.5])


def _random_state(rng):
    return np.array([rng.uniform(-1, 2), rng.uniform(-1, 2), rng.uniform(-3, 3), rng.uniform(-0.8, 0.8), rng.uniform(0.1, 1.8)])


def _jet(t, x):
    return ConstituentJet.evaluate(CONS, MODEL, t, x, MODEL.f(x), MODEL.g(x))


def _state(t, x, w):
    return ConsolidatedState(_jet(t, x), w, ExponentialKernel(), Linear(1.0), BOUNDS.lower, BOUNDS.upper, 0.01, 50.0, 0.01)


@pytest.mark.parametrize("seed", range(4))
def test_jet_second_order_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    t, x = rng.uniform(0, 4.5), _random_state(rng)
    so = _jet(t, x).second_order()
    assert relative_error(so["da_dx"], numerical_jacobian(lambda y: _jet(t, y).a, x)) < 1e-6
    assert relative_error(so["dLg_dx"], numerical_jacobian(lambda y: _jet(t, y).Lg, x)) < 1e-6
    eps = 1e-6
    assert relative_error(so["da_dt"], (_jet(t + eps, x).a - _jet(t - eps, x).a) / (2 * eps)) < 1e-6
    assert relative_error(so["dLg_dt"], (_jet(t + eps, x).Lg - _jet(t - eps, x).Lg) / (2 * eps)) < 1e-6


@pytest.mark.parametrize("seed", range(4))
def test_consolidated_derivatives_match_finite_differences(seed):
    rng = np.random.default_rng(10 + seed)
    t, x, w = rng.uniform(0, 3.0), _random_state(rng), rng.uniform(0.2, 3.0, size=len(CONS))
    st = _state(t, x, w)
    eps = 1e-6
    assert relative_error(st.grad_x, numerical_jacobian(lambda y: _state(t, y, w).value, x)) < 1e-6
    assert relative_error(st.grad_w, numerical_jacobian(lambda v: _state(t, x, v).value, w)) < 1e-6
    assert relative_error(st.grad_t, (_state(t + eps, x, w).value - _state(t - eps, x, w).value) / (2 * eps)) < 1e-6
    # the Lie terms are the chain rule through the model
    assert st.drift_rate == pytest.approx(st.grad_t + st.grad_x @ MODEL.f(x), abs=1e-10)
    assert np.allclose(st.control_rate, st.grad_x @ MODEL.g(x))


def test_consolidated_value_is_the_definition():
    x = np.array([0.3, -0.2, 0.1, 0.2, 0.7])
    w = np.array([0.5, 1.0, 2.0, 3.0])
    h = np.array([c.value(1.0, x) for c in CONS])
    assert _state(1.0, x, w).value == pytest.approx(1.0 - np.sum(np.exp(-w * h)))


def test_kernel_partials_match_finite_differences():
    k = ExponentialKernel()
    h, w, eps = np.array([0.7, 2.0]), np.array([1.3, 0.4]), 1e-6
    p = k.partials(h, w)
    ph, mh = k.partials(h + eps, w), k.partials(h - eps, w)
    pw, mw = k.partials(h, w + eps), k.partials(h, w - eps)
    for name, fd in [("h", (ph.phi - mh.phi)), ("w", (pw.phi - mw.phi)), ("hh", (ph.h - mh.h)), ("hw", (pw.h - mw.h)),
                     ("ww", (pw.w - mw.w)), ("hhw", (pw.hh - mw.hh)), ("hww", (pw.hw - mw.hw)), ("www", (pw.ww - mw.ww))]:
        assert np.allclose(getattr(p, name), fd / (2 * eps), atol=1e-7), name


def test_power_class_k_and_second_derivatives():
    a = Power(0.9, 5)
    assert a(0.5) == pytest.approx(0.9 * 0.5**5)
    assert class_k_second_derivative(a, 0.5) == pytest.approx(0.9 * 20 * 0.5**3)
    assert class_k_second_derivative(Linear(2.0), 0.3) == 0.0
    with pytest.raises(ConfigError):
        Power(1.0, 2)


def _oned_spec():
    from safe_envs.dynamics.model import ControlAffineModel

    class Scalar(ControlAffineModel):
        state_dim, control_dim = 1, 1

        def f(self, x):
            return np.asarray(x) * 0.0

        def g(self, x):
            return np.ones(np.shape(x) + (1,))

        def f_jacobian(self, x):
            return np.zeros((1, 1))

        def g_jacobian(self, x):
            return np.zeros((1, 1, 1))

    return SafetySpec(Scalar(), (UpperLimit("h1", 0, 2.0), LowerLimit("h2", 0, -2.0)), InputBounds.symmetric([1.0]))


def test_condition_row_with_static_weights_is_the_cbf_condition():
    spec = _oned_spec()
    cond = ConsolidatedCBF(StaticWeights(), w0=[1.0, 2.0], alpha=Linear(1.0))
    cond.bind(spec)
    cond.reset(0.0, np.array([0.5]))
    ctx = StepContext.build(spec, 0.0, np.array([0.5]), np.array([0.0]), 0.01)
    rows = cond.rows(ctx)
    h1, h2 = 1.5, 2.5
    H = 1 - np.exp(-1.0 * h1) - np.exp(-2.0 * h2)
    dHdx = -1.0 * np.exp(-h1) + 2.0 * np.exp(-2 * h2)  # Σ w_i e_i ∂h_i/∂x
    assert rows.values[0] == pytest.approx(H)
    assert rows.A_u[0, 0] == pytest.approx(dHdx)
    assert rows.b[0] == pytest.approx(-H)
    assert rows.extra["consolidated"]["w"] == [1.0, 2.0]
    cond.observe(Measurement(0.0, np.array([0.5]), np.array([0.3]), np.array([0.503]), 0.01))
    assert np.allclose(cond.w, [1.0, 2.0])


def test_condition_rejects_bad_weights():
    spec = _oned_spec()
    with pytest.raises(ConfigError):
        ConsolidatedCBF(StaticWeights(), w0=100.0).bind(spec)
    with pytest.raises(ConfigError):
        ConsolidatedCBF(StaticWeights(), w_min=1.0, w_max=0.5)


def test_alpha_multiplier_moves_alpha_onto_a_decision_variable():
    from wrappers.cbf.base import DecisionVariable

    spec = _oned_spec()
    var = DecisionVariable("alpha_multiplier", 0.0, 1e6, 50.0, 0.9)
    cond = ConsolidatedCBF(StaticWeights(), w0=[1.0, 2.0], alpha=Power(0.9, 5), alpha_multiplier=var)
    cond.bind(spec)
    cond.reset(0.0, np.array([0.5]))
    assert cond.extra_variables() == (var,)
    rows = cond.rows(StepContext.build(spec, 0.0, np.array([0.5]), np.array([0.0]), 0.01))
    H = rows.values[0]
    assert rows.A_z[0, 0] == pytest.approx(0.9 * H**5)
    assert rows.b[0] == pytest.approx(0.0)  # f = 0, static weights: no drift term left


def test_viability_row_scaling_divides_the_row_by_abs_b():
    from wrappers.cbf.weight_adaptation import PredictorCorrector

    spec = _oned_spec()
    x = np.array([0.5])
    ctx = StepContext.build(spec, 0.0, x, np.array([0.0]), 0.01)
    plain = ConsolidatedCBF(PredictorCorrector(), w0=[1.0, 2.0], alpha=Linear(1.0))
    scaled = ConsolidatedCBF(PredictorCorrector(), w0=[1.0, 2.0], alpha=Linear(1.0), row_scaling="viability")
    for cond in (plain, scaled):
        cond.bind(spec)
        cond.reset(0.0, x)
    r0, r1 = plain.rows(ctx), scaled.rows(ctx)
    b = r0.extra["consolidated"]["b_viability"]
    k = 1.0 / max(1e-6, abs(b))
    assert r1.extra["consolidated"]["row_scale"] == pytest.approx(k) and r0.extra["consolidated"]["row_scale"] == 1.0
    assert k != pytest.approx(1.0)
    assert np.allclose(r1.A_u, k * r0.A_u) and np.allclose(r1.b, k * r0.b)
    assert r1.values[0] == r0.values[0]  # H itself is reported unscaled
    with pytest.raises(ConfigError):  # a law without b_{2c+1}
        ConsolidatedCBF(StaticWeights(), row_scaling="viability").bind(spec)
    with pytest.raises(ConfigError):
        ConsolidatedCBF(StaticWeights(), row_scaling="other")

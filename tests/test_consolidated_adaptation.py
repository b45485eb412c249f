"""The predictor–corrector weight adaptation (thesis (6.34)–(6.40)): exact derivatives and behaviour."""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.errors import ConfigError
from safe_envs.testing import numerical_jacobian, relative_error
from wrappers.cbf.class_k import Cubic, Linear
from wrappers.cbf.consolidated import ConsolidatedState, ExponentialKernel
from wrappers.cbf.weight_adaptation import PredictorCorrector, viability
from tests.test_consolidated_core import BOUNDS, CONS, MODEL, _jet, _random_state


def _state(t, x, w, alpha):
    return ConsolidatedState(_jet(t, x), w, ExponentialKernel(), alpha, BOUNDS.lower, BOUNDS.upper, 0.01, 50.0, 0.01)


def _case(seed):
    rng = np.random.default_rng(seed)
    t, x, w = rng.uniform(0, 3.0), _random_state(rng), rng.uniform(0.3, 2.0, size=len(CONS))
    mu_f, nu_f = rng.normal(size=len(CONS)), rng.normal(size=(len(CONS), 2))
    return t, x, w, mu_f, nu_f


@pytest.mark.parametrize("alpha", [Linear(1.0), Cubic(0.1)])
@pytest.mark.parametrize("seed", range(3))
def test_viability_derivatives_match_finite_differences(seed, alpha):
    t, x, w, mu_f, nu_f = _case(seed)
    b = lambda tt, xx, ww: viability(_state(tt, xx, ww, alpha), mu_f, nu_f, 0.02)
    jet = b(t, x, w)
    st = _state(t, x, w, alpha)
    # (6.40)–(6.42) from the consolidated state directly
    q = st.control_rate + st.grad_w @ nu_f
    direct = 0.02 - st.grad_t - st.grad_x @ MODEL.f(x) - st.grad_w @ mu_f - alpha(st.value) - np.abs(q) @ BOUNDS.upper
    assert jet.value == pytest.approx(direct, rel=1e-10, abs=1e-10)
    eps = 1e-6
    assert relative_error(jet.grad_w, numerical_jacobian(lambda v: b(t, x, v).value, w)) < 1e-6
    assert relative_error(jet.hess_ww, numerical_jacobian(lambda v: b(t, x, v).grad_w, w)) < 1e-6
    assert relative_error(jet.grad_x, numerical_jacobian(lambda y: b(t, y, w).value, x)) < 1e-6
    assert relative_error(jet.grad_wx, numerical_jacobian(lambda y: b(t, y, w).grad_w, x)) < 1e-6
    assert relative_error(jet.grad_t, (b(t + eps, x, w).value - b(t - eps, x, w).value) / (2 * eps)) < 1e-6
    assert relative_error(jet.grad_wt, (b(t + eps, x, w).grad_w - b(t - eps, x, w).grad_w) / (2 * eps)) < 1e-6


def _feasible_law_case(seed, **law_options):
    """A law and a state inside 𝒲 (b_{2c+1} < −ε) for the Φ checks."""
    for s in range(seed * 100, seed * 100 + 100):
        t, x, w, mu_f, nu_f = _case(s)
        law = PredictorCorrector(gain=2.0, barrier=3.0, cost_weights=[1.0, 2.0, 0.5, 1.0], desired_weights="constraint-values",
                                 **law_options)
        law.bind(len(CONS), 2)
        law.mu_f, law.nu_f = 0.1 * mu_f, 0.1 * nu_f
        st = _state(t, x, w, Linear(1.0))
        if np.isfinite(law.objective(st)):
            return law, t, x, w
    raise AssertionError("no feasible case found")


#: the thesis's log(−b_{2c+1}) (6.34); the author's 1-D term log(y)/y³, y = −b − 0.1 (docs/sources.md §7);
#: an exponent 5 with ε = 10⁻⁶ (§8); and the thesis barrier with b_{2c+1} built from another α (§8's 1.0·H³)
BARRIER_FORMS = [
    {},
    {"viability_barrier": "code"},
    {"viability_barrier": "code", "barrier_power": 5.0, "barrier_epsilon": 1e-6},
    {"viability_alpha": "cubic:1.0"},
]


@pytest.mark.parametrize("form", BARRIER_FORMS, ids=["thesis", "code-p3", "code-p5", "viability-alpha"])
@pytest.mark.parametrize("seed", range(3))
def test_barrier_function_derivatives_match_finite_differences(seed, form):
    law, t, x, w = _feasible_law_case(seed, **form)
    st = lambda tt, xx, ww: _state(tt, xx, ww, Linear(1.0))
    derivs = lambda tt, xx, ww: law.barrier_derivatives(st(tt, xx, ww), law._viability(st(tt, xx, ww)))
    Phi_w, Phi_ww, Phi_wx, Phi_wt = derivs(t, x, w)
    eps = 1e-6
    assert relative_error(Phi_w, numerical_jacobian(lambda v: law.objective(st(t, x, v)), w)) < 1e-5
    assert relative_error(Phi_ww, numerical_jacobian(lambda v: derivs(t, x, v)[0], w)) < 1e-5
    assert relative_error(Phi_wx, numerical_jacobian(lambda y: derivs(t, y, w)[0], x)) < 1e-5
    assert relative_error(Phi_wt, (derivs(t + eps, x, w)[0] - derivs(t - eps, x, w)[0]) / (2 * eps)) < 1e-5


def test_code_barrier_is_the_authors_term_and_reduces_to_the_log():
    from wrappers.cbf.weight_adaptation import ViabilityBarrier

    code = ViabilityBarrier(3.0, 0.1)
    for b in (-0.15, -0.7, -2.0, -9.0):
        y = code.argument(b)
        assert y == pytest.approx(-b - 0.1)
        assert code.value(y) == pytest.approx(np.log(-b - 0.1) / (-b - 0.1) ** 3)
        d1 = lambda z: code.factors(z)[0] / z  # ψ'
        h = 1e-6 * y
        assert d1(y) == pytest.approx((code.value(y + h) - code.value(y - h)) / (2 * h), rel=1e-6)
        assert code.factors(y)[1] / y**2 == pytest.approx((d1(y + h) - d1(y - h)) / (2 * h), rel=1e-6)
    thesis = ViabilityBarrier()
    assert thesis.value(0.3) == np.log(0.3)
    assert thesis.factors(0.3) == (1.0, -1.0)  # exactly: the thesis's Φ derivatives are the plain log-barrier's
    # −ψ is smallest at y = e^{1/p}: the code's term pulls −b − ε toward it instead of away from 0
    ys = np.linspace(0.5, 4.0, 2001)
    assert ys[np.argmin([-code.value(y) for y in ys])] == pytest.approx(np.exp(1 / 3), abs=2e-3)


def test_viability_alpha_replaces_the_rows_alpha_in_delta():
    t, x, w, mu_f, nu_f = _case(4)
    st = _state(t, x, w, Linear(1.0))
    H = st.value
    b_row = viability(st, mu_f, nu_f, 0.0).value
    b_cubic = viability(st, mu_f, nu_f, 0.0, alpha=Cubic(1.0)).value
    assert b_cubic - b_row == pytest.approx(H - H**3)  # −α(H) in δ (6.41)
    law = PredictorCorrector(viability_alpha="cubic:1.0")
    law.bind(len(CONS), 2)
    law.mu_f, law.nu_f = mu_f, nu_f
    assert law._viability(st).value == pytest.approx(viability(st, mu_f, nu_f, law.eta, alpha=Cubic(1.0)).value)


def test_rates_are_the_predictor_corrector_law():
    law, t, x, w = _feasible_law_case(0)
    s = _state(t, x, w, Linear(1.0))
    r = law.rates(s)
    Phi_w, Phi_ww, Phi_wx, Phi_wt = law.barrier_derivatives(s, viability(s, law.mu_f, law.nu_f, law.eta))
    f, g = MODEL.f(x), MODEL.g(x)
    assert np.allclose(Phi_ww @ r.mu, -(law.P * Phi_w + Phi_wx @ f + Phi_wt))  # (6.36)
    assert np.allclose(Phi_ww @ r.nu, -(Phi_wx @ g))  # (6.37)
    # along ẇ = μ + νu and ẋ = f + gu, Φ_w decays as −PΦ_w (the corrector) whatever u is
    u = np.array([0.3, -0.2])
    w_dot, x_dot = r.mu + r.nu @ u, f + g @ u
    assert np.allclose(Phi_ww @ w_dot + Phi_wx @ x_dot + Phi_wt, -law.P * Phi_w)


def test_low_pass_filters_track_their_input():
    law = PredictorCorrector(filter_bandwidth=50.0)
    law.bind(2, 1)
    from wrappers.cbf.consolidated import WeightRates

    rates = WeightRates(np.array([1.0, -2.0]), np.array([[0.5], [0.0]]))
    for _ in range(100):
        law.observe(None, rates, np.zeros(1), 0.01)
    assert np.allclose(law.mu_f, rates.mu) and np.allclose(law.nu_f, rates.nu)


def test_initial_weight_correction_enters_the_feasible_set():
    rng = np.random.default_rng(3)
    x = _random_state(rng)
    law = PredictorCorrector()
    law.bind(len(CONS), 2)
    st = _state(0.0, x, np.full(len(CONS), 1.0), Linear(1.0))
    w0 = law.initial_weights(st)
    b = viability(_state(0.0, x, w0, Linear(1.0)), law.mu_f, law.nu_f, law.eta, second_order=False).value
    b_start = viability(st, law.mu_f, law.nu_f, law.eta, second_order=False).value
    assert b <= min(b_start, -law.init_margin) + 1e-12 or b < b_start
    assert np.all(w0 > 0.01) and np.all(w0 < 50.0)


def test_bad_options_raise():
    with pytest.raises(ConfigError):
        PredictorCorrector(barrier=0.0)
    with pytest.raises(ConfigError):
        PredictorCorrector(viability_barrier="other")
    with pytest.raises(ConfigError):  # the code form's parameters without the code form
        PredictorCorrector(barrier_power=3.0)
    with pytest.raises(ConfigError):
        PredictorCorrector(viability_barrier="code", barrier_epsilon=-1.0)
    with pytest.raises(ConfigError):
        PredictorCorrector(viability_alpha="power2:1.0")
    with pytest.raises(ConfigError):
        PredictorCorrector(desired_weights="nonsense")
    law = PredictorCorrector(gain=-1.0)
    with pytest.raises(ConfigError):
        law.bind(2, 1)


def test_per_constraint_viability_is_the_codes_function_and_leaves_w_free():
    from wrappers.cbf.weight_adaptation import per_constraint_viability

    t, x, w, _, _ = _case(7)
    s = _state(t, x, w, Linear(1.0))
    jet = s.jet
    v = jet.a + np.abs(jet.Lg) @ BOUNDS.upper + jet.h
    b = per_constraint_viability(s)
    assert b.value == pytest.approx(-1.0 + np.sum(np.exp(-v)))
    assert not np.any(b.grad_w) and not np.any(b.grad_wx)
    law = PredictorCorrector(viability_form="per-constraint", cost_weights=1.0, desired_weights=2.0)
    law.bind(len(CONS), 2)
    assert np.allclose(law.initial_weights(s), np.clip(w, 1.01 * 0.01, 0.99 * 50))
    with pytest.raises(ConfigError):
        PredictorCorrector(viability_form="other")

"""The quadrotor's source forms for the compiled filter step (issue 17) against the float methods they restate.

The model's f, g, Δ and rows of ∂f/∂χ (3.61), the barriers' sparse derivatives (3.63)–(3.64) and the
Remark 3.7 function φ = L_f h + λh (wrappers/cbf/second_order.py) as generated source give the same
floats as the float methods (``==``, not a tolerance); φ's gradient matches central differences; the
compiled steps of ``sp-cbf`` and ``robust-cbf`` call none of them any more, and answer what the
general path (``compile_step=False``) answers — for ``sp-cbf`` byte for byte, for ``robust-cbf`` bit
for bit what the compiled step calling the float methods answered (its rows group the Remark 3.7
terms as ψ̇ + λ₂ψ where the general rows sum ḧ_r + k₁ḣ_r + k₀h_r: equal to round-off).
"""

import math

import gymnasium as gym
import numpy as np
import pytest

from safe_envs.constraints.base import ScalarFunction
from safe_envs.dynamics.model import ControlAffineModel
from safe_envs.dynamics.quadrotor import QuadrotorModel
from safe_envs.expressions import SourceBuilder
from safe_envs.testing import numerical_jacobian
from agents import make_agent
from wrappers import make_filter
from wrappers.cbf.second_order import DriftDerivative
from wrappers.compiled_step import UncertifiedStep

QUAD = "safe_envs/QuadrotorLemniscate-v0"
NAMES = [f"x{i}" for i in range(12)]
#: half-widths of the random states around the env's initial state: beyond the tilt limit and with
#: fast rates, so that some QPs are infeasible
SPREAD = np.array([1.0, 1.0, 2.0, 3.0, 3.0, 3.0, 1.4, 1.4, 2.0, 6.0, 6.0, 6.0])


def _env():
    return gym.make(QUAD, disable_env_checker=True)


def _source_function(build):
    """Compile ``build(names, code) -> list of source expressions`` into x (list of 12 floats) ↦ list of floats."""
    src = SourceBuilder()
    src.add(f"{', '.join(NAMES)}, = x")
    exprs = build(NAMES, src)
    src.add(f"return [{', '.join(exprs)}]")
    return src.compile(src.function("fn(x)"), "fn", "<test>")


def _states(rng, n):
    base = _env()
    base.reset(seed=0)
    x0 = base.unwrapped.state
    return [x0 + rng.uniform(-1.0, 1.0, 12) * SPREAD for _ in range(n)]


@pytest.fixture(scope="module")
def spec():
    env = _env()
    env.reset(seed=0)
    return env.unwrapped.safety_spec


def test_model_source_restates_the_float_methods_exactly(spec, rng):
    model = spec.model
    drift = _source_function(lambda x, code: model.expressions(x, code)[0])
    g = _source_function(lambda x, code: [e for row in model.expressions(x, code)[1] for e in row])
    delta = _source_function(lambda x, code: [e for row in model.regressor_expressions(x, code) for e in row])
    jac = _source_function(lambda x, code: [e for row in model.drift_jacobian_rows_expressions(x, range(12), code) for e in row])
    for x in _states(rng, 200):
        xs = x.tolist()
        assert drift(xs) == model._drift(xs)
        assert g(xs) == [v for row in model._g_rows for v in row]
        assert delta(xs) == [v for row in model.evaluate_regressor(xs) for v in row]
        assert jac(xs) == [v for row in model.drift_jacobian_rows_floats(xs, range(12)) for v in row]
        np.testing.assert_allclose(np.reshape(jac(xs), (12, 12)), model.f_jacobian(x), rtol=1e-13, atol=1e-13)


def test_the_jacobian_rows_are_the_exact_derivative_of_f(spec, rng):
    model = spec.model
    jac = _source_function(lambda x, code: [e for row in model.drift_jacobian_rows_expressions(x, range(12), code) for e in row])
    for x in _states(rng, 20):
        numeric = numerical_jacobian(lambda y: np.array(model._drift(y.tolist())), x)
        np.testing.assert_allclose(np.reshape(jac(x.tolist()), (12, 12)), numeric, rtol=1e-6, atol=1e-6)


def test_barrier_sparse_derivatives_as_source_equal_the_floats(spec, rng):
    for c in spec.constraints:
        fn = _source_function(
            lambda x, code, c=c: (lambda h, grad, hess: [h] + [e for _, e in grad] + [e for *_, e in hess])(*c.sparse_derivatives_expression(x, code))
        )
        for x in _states(rng, 100):
            h, grad, hess = c.sparse_derivatives_floats(x.tolist())
            assert fn(x.tolist()) == [h] + [v for _, v in grad] + [v for *_, v in hess]


@pytest.mark.parametrize("lam", [0.0, 1.0, 2.5])
def test_the_remark_3_7_function_as_source_equals_its_float_path_and_differences(spec, lam, rng):
    """φ = L_f h + λh and ∂φ/∂χ = (∂²h/∂χ²)f + (∂f/∂χ)ᵀ∂h/∂χ + λ∂h/∂χ: the source equals evaluate's floats
    and the array methods, and ∂φ/∂χ the central differences of φ."""
    for c in spec.constraints:
        phi = DriftDerivative(c, spec.model, lam)
        assert type(phi).expression is not ScalarFunction.expression
        fn = _source_function(lambda x, code, phi=phi: (lambda v, grad, dt: [v, dt] + grad)(*phi.expression(x, code)))
        for x in _states(rng, 50):
            value, grad, dt = phi.evaluate(0.0, x.tolist())
            got = fn(x.tolist())
            assert got == [value, dt] + grad
            assert got[0] == pytest.approx(float(phi.value(0.0, x)), rel=1e-13, abs=1e-13)
            np.testing.assert_allclose(got[2:], phi.grad(0.0, x), rtol=1e-12, atol=1e-12)
            numeric = numerical_jacobian(lambda y: np.array(fn(y.tolist())[0]), x)
            np.testing.assert_allclose(got[2:], numeric, rtol=1e-6, atol=1e-6)


def _filters(name, compile_step=True, **options):
    f = make_filter(_env(), name, compile_step=compile_step, **options)
    f.reset(seed=0)
    return f


CASCADE = {"structure": "cascaded-hocbf"}  # sp-cbf with the Remark 3.7 rows of the author's code structure


@pytest.mark.parametrize("name,options", [("sp-cbf", {}), ("robust-cbf", {}), ("sp-cbf", CASCADE)], ids=["sp-cbf", "robust-cbf", "cascaded"])
def test_the_compiled_steps_inline_the_model_and_the_remark_3_7_function(name, options):
    source = _filters(name, **options).compiled_step.source
    for call in ("model_evaluate", "model_regressor", "evaluate_"):
        assert call not in source, call


def _without_source_forms(monkeypatch):
    """The compiled step as it was before these source forms: calls into the float methods."""
    monkeypatch.setattr(QuadrotorModel, "expressions", ControlAffineModel.expressions)
    monkeypatch.setattr(QuadrotorModel, "regressor_expressions", ControlAffineModel.regressor_expressions)
    monkeypatch.setattr(DriftDerivative, "expression", ScalarFunction.expression)


def _strip(diag):
    return {k: v for k, v in diag.items() if k != "solve_time_s"}


def _random_queries(f, rng, n):
    bounds = f.unwrapped.safety_spec.input_bounds
    for x in _states(rng, n):
        yield float(rng.uniform(0.0, 3.0)), x, rng.uniform(1.5 * bounds.lower, 1.5 * bounds.upper)


def test_sp_cbf_compiled_equals_the_general_path_byte_for_byte(rng):
    compiled, general = _filters("sp-cbf"), _filters("sp-cbf", compile_step=False)
    statuses = {}
    for t, x, u_nom in _random_queries(compiled, rng, 300):
        (u, diag), (u_ref, diag_ref) = compiled.filter(t, x, u_nom), general.filter(t, x, u_nom)
        assert u.tobytes() == u_ref.tobytes()
        assert repr(_strip(diag)) == repr(_strip(diag_ref))
        statuses[diag["status"]] = statuses.get(diag["status"], 0) + 1
    assert statuses.get("optimal", 0) > 50 and statuses.get("infeasible", 0) > 10, statuses


@pytest.mark.parametrize("name,options", [("robust-cbf", {}), ("sp-cbf", CASCADE)], ids=["robust-cbf", "cascaded"])
def test_remark_3_7_inlined_step_equals_the_called_step_bit_for_bit(name, options, rng, monkeypatch):
    """Same answers, feasible and infeasible (the uncertified QP's hand-over included), as the compiled
    step that called the model's evaluate/evaluate_regressor and DriftDerivative.evaluate; and the
    general path's to round-off."""
    inlined, general = _filters(name, **options), _filters(name, compile_step=False, **options)
    with monkeypatch.context() as patch:
        _without_source_forms(patch)
        called = _filters(name, **options)
    assert "evaluate_" in called.compiled_step.source and "evaluate_" not in inlined.compiled_step.source
    statuses = {}
    for t, x, u_nom in _random_queries(inlined, rng, 300):
        step, step_ref = inlined.compiled_step.step(t, x, u_nom), called.compiled_step.step(t, x, u_nom)
        if isinstance(step, UncertifiedStep):
            assert isinstance(step_ref, UncertifiedStep)
            for got, ref in zip(step.qp, step_ref.qp):
                np.testing.assert_array_equal(got, ref)
        (u, diag), (u_ref, diag_ref) = inlined.filter(t, x, u_nom), called.filter(t, x, u_nom)
        assert u.tobytes() == u_ref.tobytes()
        assert repr(_strip(diag)) == repr(_strip(diag_ref))
        u_gen, diag_gen = general.filter(t, x, u_nom)
        assert (diag["status"], diag["fallback"], diag["intervened"]) == (diag_gen["status"], diag_gen["fallback"], diag_gen["intervened"])
        np.testing.assert_allclose(u, u_gen, rtol=1e-12, atol=1e-11)
        for label, row in diag["conditions"].items():
            ref = diag_gen["conditions"][label]
            assert row["value"] == pytest.approx(ref["value"], rel=1e-12, abs=1e-12)
            assert row["residual"] == pytest.approx(ref["residual"], rel=1e-9, abs=1e-9)
        statuses[diag["status"]] = statuses.get(diag["status"], 0) + 1
    assert statuses.get("optimal", 0) > 50 and statuses.get("infeasible", 0) > 10, statuses


@pytest.mark.parametrize("name", ["sp-cbf", "robust-cbf"])
def test_closed_loop_runs_are_bit_identical_to_the_called_step(name, monkeypatch):
    """300 steps with the env's default agent, estimator updates included: the same states bit for bit
    as the compiled step calling the float methods (sp-cbf: and as the general path)."""
    inlined = _filters(name)
    with monkeypatch.context() as patch:
        _without_source_forms(patch)
        called = _filters(name)
    references = [called] + ([_filters(name, compile_step=False)] if name == "sp-cbf" else [])
    agent = make_agent(None, inlined)
    for f in [inlined] + references:
        f.reset(seed=3)
    agent.reset()
    for _ in range(300):
        action = agent.act(inlined.unwrapped.state, inlined.unwrapped.t)
        out = inlined.step(action)
        for ref in references:
            out_ref = ref.step(action)
            assert inlined.unwrapped.state.tobytes() == ref.unwrapped.state.tobytes()
            assert repr(_strip(out[4]["safety"])) == repr(_strip(out_ref[4]["safety"]))
        if out[2] or out[3]:
            break
    assert math.isfinite(float(inlined.unwrapped.state[2]))


def _with_the_shift(monkeypatch):
    """robust-cbf's compiled step as it was before its η ≡ 0 shift was folded: the frozen estimate states
    no fixed bound, so the step reads η, η̇, η̈ and Γ⁻¹ and computes ½ηᵀΓ⁻¹η and its derivatives."""
    from wrappers.estimators.base import Estimator
    from wrappers.estimators.state_predictor import FrozenEstimate

    monkeypatch.setattr(FrozenEstimate, "fixed_error_bound_floats", Estimator.fixed_error_bound_floats)


def test_robust_cbf_writes_its_zero_shift_as_nothing_and_answers_bit_for_bit_as_before(rng, monkeypatch):
    """η ≡ 0 (the frozen estimate with error_bound "none"): the generated step reads nothing of the
    estimator and carries no shift, and answers every query — feasible, infeasible, the handed-over
    QP — and a 300-step closed loop exactly as the step that computed the shift."""
    folded = _filters("robust-cbf")
    with monkeypatch.context() as patch:
        _with_the_shift(patch)
        shifted = _filters("robust-cbf")
    assert "step_floats" in shifted.compiled_step.source and "h0 = " in shifted.compiled_step.source
    assert "step_floats" not in folded.compiled_step.source and "h0 = " not in folded.compiled_step.source
    assert folded.compiled_step.source.count("\n") < shifted.compiled_step.source.count("\n")
    statuses = {}
    for t, x, u_nom in _random_queries(folded, rng, 300):
        step, step_ref = folded.compiled_step.step(t, x, u_nom), shifted.compiled_step.step(t, x, u_nom)
        assert type(step) is type(step_ref)
        if isinstance(step, UncertifiedStep):
            for got, ref in zip(step.qp, step_ref.qp):
                assert np.asarray(got).tobytes() == np.asarray(ref).tobytes()
        (u, diag), (u_ref, diag_ref) = folded.filter(t, x, u_nom), shifted.filter(t, x, u_nom)
        assert u.tobytes() == u_ref.tobytes()
        assert repr(_strip(diag)) == repr(_strip(diag_ref))
        statuses[diag["status"]] = statuses.get(diag["status"], 0) + 1
    assert statuses.get("optimal", 0) > 50 and statuses.get("infeasible", 0) > 10, statuses
    folded.reset(seed=3)
    shifted.reset(seed=3)
    agent = make_agent(None, folded)
    agent.reset()
    for _ in range(300):
        action = agent.act(folded.unwrapped.state, folded.unwrapped.t)
        out, out_ref = folded.step(action), shifted.step(action)
        assert folded.unwrapped.state.tobytes() == shifted.unwrapped.state.tobytes()
        assert repr(_strip(out[4]["safety"])) == repr(_strip(out_ref[4]["safety"]))
        if out[2] or out[3]:
            break

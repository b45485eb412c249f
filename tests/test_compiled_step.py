"""The compiled filter step (wrappers/compiled_step.py) against the general numpy path it replaces.

Same action and the same ``info["safety"]`` on random states and along closed-loop runs (DAQP warm
starts included); everything the compiled step cannot certify goes to the general path; the inlined
expressions of models, constraints and class-K functions equal their array methods.
"""

import functools
import math

import gymnasium as gym
import numpy as np
import pytest

from safe_envs.registration import GYM_ENVS
from wrappers import make_filter
from wrappers.cbf import Cubic, Linear
from wrappers.cbf.clf import FixedTimeRate
from wrappers.compiled_step import CompiledFilterStep, UncertifiedStep
from wrappers.estimators.base import reads_step_floats
from wrappers.filter import SafetyFilter, find_filter
from wrappers.plan import FilterPlan, QPOptions

STG = "safe_envs/ShootTheGap-v0"
SR = "safe_envs/StochasticRobot-v0"
ONE_ROW = {"constraints": ["obstacle_1"], "relaxation": None, "clf": None, "nominal_theta": [-1.0, 1.0]}

CASES = [
    (STG, {}, "blr", {}),
    (STG, {"regressor": "rank_deficient"}, "blr", {}),
    (STG, {}, "cbf", {"nominal_theta": [-1.0, 1.0]}),
    (STG, {}, "cbf", ONE_ROW),  # one row: the closed form
    (STG, {}, "cbf", {**ONE_ROW, "solver": "daqp"}),  # one row through the persistent DAQP model
    (STG, {}, "cbf", {"relaxation": None, "clf": None, "alpha": "cubic:2"}),
    (STG, {}, "cbf", {**ONE_ROW, "free_controls": [1]}),  # u_x fixed to its bounded nominal value
    (STG, {}, "cbf", {"control_weights": [1.0, 4.0], "clf": {"settling_time": 2.0}}),
    (STG, {}, "none", {}),
    (STG, {}, "cbf+blr", {}),  # one QP, labels used twice
    ("safe_envs/StochasticRobot-v0", {}, "cbf", {}),  # a model and constraints without expressions
    # (3.62c–d) with the state-predictor estimator's float forms and the inlined shrink
    (STG, {}, "sp-cbf", {}),
    ("safe_envs/QuadrotorLemniscate-v0", {}, "sp-cbf", {}),
    # (3.51) on the shrunk barrier h_r = h − ½ηᵀΓ⁻¹η with the estimators' error box / estimate
    (STG, {}, "bla", {}),
    (STG, {"regressor": "rank_deficient"}, "pro", {}),
    # the time-varying (3.48) bound, so that random times t give feasible hard rows without updates
    (STG, {}, "robust-adaptive-cbf", {"relaxation": None, "alpha": "linear:3", "estimator_options": {"error_bound": "continuous"}}),
    (STG, {}, "lop", {"parameters": "estimate"}),
    (STG, {}, "lsm", {}),
    # rows on derived functions: TAY's saturated barrier h_a, the stochastic barrier B = φ(h) with
    # the S-CBF's Itô term (5.3), the RA-CBF's stateful rate −α(h(I_L)) reporting h (5.12)–(5.13)
    (STG, {}, "tay", {}),
    (STG, {}, "zha", {}),
    (SR, {}, "s-cbf", {}),
    (SR, {}, "s-cbf", {"barrier": "exponential:0.5"}),
    (SR, {}, "ra-cbf", {}),
    (SR, {}, "ra-cbf", {"levels": [0.75, 1.0]}),
]
ADAPTIVE = CASES[-11:-6]
DERIVED = CASES[-6:]


def _pair(env_id, env_kwargs, name, options):
    """The same filter twice: compiled, and general only."""
    make = lambda compile_step: make_filter(  # noqa: E731
        gym.make(env_id, disable_env_checker=True, **env_kwargs), name, compile_step=compile_step, **options
    )
    compiled, general = make(True), make(False)
    assert compiled.compiled_step is not None and general.compiled_step is None
    return compiled, general


def _assert_same(out, ref):
    (u, diag), (u_ref, diag_ref) = out, ref
    np.testing.assert_allclose(u, u_ref, atol=1e-7)
    assert diag.keys() == diag_ref.keys()
    for key in ("status", "fallback", "intervened"):
        assert diag[key] == diag_ref[key], key
    np.testing.assert_allclose(diag["u_nominal"], diag_ref["u_nominal"])
    np.testing.assert_allclose(diag["u_safe"], diag_ref["u_safe"], atol=1e-7)
    assert diag["conditions"].keys() == diag_ref["conditions"].keys()
    for label, row in diag["conditions"].items():
        ref_row = diag_ref["conditions"][label]
        assert row["value"] == pytest.approx(ref_row["value"], rel=1e-12, abs=1e-12, nan_ok=True)
        if ref_row["residual"] is None:
            assert row["residual"] is None
        else:
            assert row["residual"] == pytest.approx(ref_row["residual"], abs=1e-6)
        # a fallback on the compiled step's rows (an UncertifiedStep): equal to their round-off
        assert row["slack"] == (None if ref_row["slack"] is None else pytest.approx(ref_row["slack"], rel=1e-9, abs=1e-9))


def _state_box(env):
    base = env.unwrapped
    if hasattr(base, "goal") and base.safety_spec.model.state_dim == 2:
        return np.array([-1.5, -4.0]), np.array([4.0, 3.0])
    x0 = base.state
    return x0 - 2.0, x0 + 2.0


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0].split('/')[1]}-{c[2]}-{len(c[3])}")
def test_compiled_step_matches_general_path_on_random_states(case, rng):
    compiled, general = _pair(*case)
    compiled.reset(seed=0)
    general.reset(seed=0)
    lo, hi = _state_box(compiled)
    bounds = compiled.unwrapped.safety_spec.input_bounds
    statuses = set()
    for _ in range(400):
        x = rng.uniform(lo, hi)
        u_nom = rng.uniform(1.5 * bounds.lower, 1.5 * bounds.upper)  # some outside the box
        t = float(rng.uniform(0, 3))
        out = compiled.filter(t, x, u_nom)
        _assert_same(out, general.filter(t, x, u_nom))
        statuses.add(out[1]["status"])
    assert "optimal" in statuses


@pytest.mark.parametrize(
    "case",
    CASES[:4] + CASES[9:10] + ADAPTIVE + DERIVED,
    ids=["blr", "blr-rank-deficient", "cbf", "one-row", "composite", "bla", "pro", "racbf", "lop", "lsm", "tay", "zha", "s-cbf", "s-cbf-exp", "ra-cbf", "ra-cbf-levels"],
)
def test_compiled_step_matches_general_path_along_closed_loop_runs(case, rng):
    """Consecutive similar QPs (the persistent DAQP model's warm start) and, for the adaptive filters,
    estimates that move every step: no answer may change."""
    compiled, general = _pair(*case)
    for episode in range(3):
        compiled.reset(seed=episode)
        general.reset(seed=episode)
        for _ in range(300):
            u_nom = rng.uniform(-2.5, 2.5, 2)
            a, b = compiled.step(u_nom)[4]["safety"], general.step(u_nom)[4]["safety"]
            np.testing.assert_allclose(compiled.unwrapped.state, general.unwrapped.state, atol=1e-6)
            _assert_same((a["u_safe"], a), (b["u_safe"], b))


def test_infeasible_qp_goes_to_the_general_path_and_its_fallback():
    env = make_filter(gym.make(STG, disable_env_checker=True), "cbf", relaxation=None, clf=None, alpha="linear:100")
    x, u_nom = np.array([1.0, -2.0]), np.array([2.5, 2.5])  # deep inside obstacle 1, saturated input
    handed = env.compiled_step.step(0.0, x, u_nom)
    assert isinstance(handed, UncertifiedStep) and handed.solution.status == "infeasible"
    u, diag = env.filter(0.0, x, u_nom)
    assert diag["status"] == "infeasible" and diag["fallback"] == "relax"
    assert max(row["slack"] for row in diag["conditions"].values()) > 0
    assert np.all(np.abs(u) <= 2.5 + 1e-9)


@pytest.mark.parametrize(
    "env_id,name,options,exact",
    [
        (STG, "cbf", {"relaxation": None, "clf": None, "alpha": "linear:100"}, True),  # two rows: DAQP's status is reused
        (STG, "cbf", {**ONE_ROW, "alpha": "linear:100"}, True),  # one row: the closed form re-runs on the handed rows
        (STG, "tay", {}, True),  # its aCBF rows are infeasible on the states of its runs (docs/fixed_time.md)
        # the compiled CLF row sums its terms in another order than the numpy row: equal to round-off
        (STG, "blr", {"fallback": "zero"}, False),
    ],
    ids=["daqp", "closed-form", "tay", "blr-zero"],
)
def test_an_uncertified_qp_hands_its_rows_to_the_general_path(env_id, name, options, exact, rng, monkeypatch):
    """The general path takes the compiled step's rows (and DAQP's status) instead of rebuilding and
    re-solving them, and reports what compile_step=False reports: status, fallback and slacks, and
    where the compiled rows equal the numpy rows bit for bit, u and every diagnostic exactly."""
    compiled, general = _pair(env_id, {}, name, options)
    compiled.reset(seed=0)
    general.reset(seed=0)
    handed = 0
    rebuild = compiled.build_qp
    monkeypatch.setattr(compiled, "build_qp", lambda *a: pytest.fail("the general path rebuilt a QP the compiled step handed over"))
    for _ in range(300):
        x = rng.uniform([-1.5, -4.0], [4.0, 3.0])
        u_nom = rng.uniform(-3.0, 3.0, 2)
        t = float(rng.uniform(0, 3))
        step = compiled.compiled_step.step(t, x, u_nom)
        if step is None:
            continue
        if isinstance(step, UncertifiedStep):
            handed += 1
            (P, q, A, b, lb, ub), parts = rebuild(t, x, u_nom)
            same = np.testing.assert_array_equal if exact else lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
            for got, ref in zip(step.qp, (P, q, A, b, lb, ub)):
                same(got, ref)
            for got, ref in zip(step.parts, parts):
                assert got.labels == ref.labels
                for field in ("values", "A_u", "A_z", "b"):
                    same(getattr(got, field), getattr(ref, field))
            assert step.solution is None or step.solution.status in ("infeasible", "error")
        out, ref = compiled.filter(t, x, u_nom), general.filter(t, x, u_nom)
        if not (exact and isinstance(step, UncertifiedStep)):
            _assert_same(out, ref)
            continue
        (u, diag), (u_ref, diag_ref) = out, ref  # the same QP through the same fallback: equal bit for bit
        np.testing.assert_array_equal(u, u_ref)
        assert diag.keys() == diag_ref.keys()
        for key in diag:
            if isinstance(diag[key], np.ndarray):
                np.testing.assert_array_equal(diag[key], diag_ref[key])
            elif key != "solve_time_s":
                assert diag[key] == diag_ref[key], key
    assert handed >= 10


def test_non_finite_data_goes_to_the_general_path():
    compiled, general = _pair(STG, {}, "blr", {})
    x = np.array([np.nan, 0.0])
    assert compiled.compiled_step.step(0.0, x, np.zeros(2)) is None
    _assert_same(compiled.filter(0.0, x, np.zeros(2)), general.filter(0.0, x, np.zeros(2)))
    assert compiled.compiled_step.step(0.0, np.array([2.0, -2.0]), np.array([np.inf, 0.0])) is None


def test_filters_without_a_compiled_form_stay_general():
    consolidated = make_filter(gym.make("safe_envs/PotentialWell-v0", disable_env_checker=True), "c-cbf")
    assert consolidated.compiled_step is None  # the consolidated CBF's rows have no LieRow form
    # Remark 3.7 rows compile only for relative-degree-2 constraints with float second derivatives (the
    # quadrotor's; tests/test_quadrotor_fast_paths.py); shoot-the-gap's obstacles have relative degree 1
    high_order = make_filter(gym.make(STG, disable_env_checker=True), "pro", high_order={"k0": 1.0, "k1": 2.0})
    assert high_order.compiled_step is not None
    assert make_filter(gym.make(STG, disable_env_checker=True), "blr", solver="clarabel").compiled_step is None
    assert make_filter(gym.make("safe_envs/Intersection-v0", disable_env_checker=True), "cbf").compiled_step is None


def test_rows_too_dense_for_float_code_keep_the_general_path():
    """The warehouse's 45-state model and pair constraints publish no expressions: the rows would be
    dense float code (thousands of products), slower than numpy; the filter keeps the general path."""
    from wrappers.compiled_step import MAX_PRODUCTS

    env = make_filter(gym.make("safe_envs/Warehouse-v0", disable_env_checker=True), "cbf")
    assert env.compiled_step is None
    qp = env.plan.qp
    reason = CompiledFilterStep.build_or_reason(env.layout, env.conditions, qp.solver, dict(qp.solver_options), False)
    assert isinstance(reason, str) and reason.startswith("dense rows") and int(reason.split()[2]) > MAX_PRODUCTS


def test_compiled_source_is_kept_and_the_option_is_recorded():
    env = make_filter(gym.make(STG, disable_env_checker=True), "blr")
    assert env.compiled_step.source.startswith("def step(t, x, u_nominal):")
    compile(env.compiled_step.source, "<check>", "exec")
    assert isinstance(env.compiled_step, CompiledFilterStep)
    off = make_filter(gym.make(STG, disable_env_checker=True), "blr", compile_step=False)
    assert off.compiled_step is None
    assert find_filter(off.spec.make()).compiled_step is None  # the option survives env.spec.make()


@functools.lru_cache(maxsize=None)
def _compiled(expr: str):
    return compile(expr, "<expression>", "eval")  # inlined once values make long strings: compile each once


def _run_expression(expr: str, names: list[str], values: list[float], t: float = 0.0) -> float:
    return eval(_compiled(expr), {"math": math, **_constant.bound}, {**dict(zip(names, values)), "t": t})  # noqa: S307 — our own generated source


class _Context:
    """A SourceContext for evaluating published expressions directly: constants as literals, a
    ``once`` value inlined in parentheses (the same operations, recomputed), bound objects (e.g. the
    highway barriers' reader of the sensed traffic) kept for the evaluation."""

    def __init__(self) -> None:
        self.bound: dict = {}

    @staticmethod
    def constant(v: float) -> str:
        return repr(float(v)) if math.isfinite(v) else f"float('{v}')"

    def bind(self, name, obj):
        self.bound[name] = obj
        return name

    @staticmethod
    def once(key, expr):
        return f"({expr})"


_constant = _Context()


@pytest.mark.parametrize("env_id", [f"safe_envs/{e[0]}" for e in GYM_ENVS] + [(STG, "rank_deficient")])
def test_inlined_expressions_equal_the_array_methods(env_id, rng):
    """Every expression a model or spec function publishes for the compiled step equals its array method."""
    kwargs = {}
    if isinstance(env_id, tuple):
        env_id, kwargs = env_id[0], {"regressor": env_id[1]}
    spec = gym.make(env_id, disable_env_checker=True, **kwargs).unwrapped.safety_spec
    model = spec.model
    names = [f"x{i}" for i in range(model.state_dim)]
    functions = list(spec.constraints) + ([spec.lyapunov] if spec.lyapunov is not None else [])
    for _ in range(50):
        x = rng.uniform(-5, 5, model.state_dim)
        t = float(rng.uniform(0, 5))
        for fn in functions:
            terms = fn.expression(names, _constant)
            value, grad, dt = fn.evaluate(t, x.tolist())
            assert value == pytest.approx(float(fn.value(t, x)), rel=1e-12, abs=1e-12)
            np.testing.assert_allclose(grad, fn.grad(t, x), rtol=1e-12, atol=1e-12)
            if terms is None:
                continue
            assert _run_expression(terms[0], names, x.tolist(), t) == pytest.approx(value, rel=1e-12, abs=1e-12)
            np.testing.assert_allclose([_run_expression(e, names, x.tolist(), t) for e in terms[1]], grad, rtol=1e-12, atol=1e-12)
            assert _run_expression(terms[2], names, x.tolist(), t) == pytest.approx(dt, abs=1e-12)
        f, g = model.evaluate(x.tolist())
        np.testing.assert_allclose(f, model.f(x))
        np.testing.assert_allclose(g, model.g(x))
        terms = model.expressions(names, _constant)
        if terms is not None:
            np.testing.assert_allclose([_run_expression(e, names, x.tolist()) for e in terms[0]], f, atol=1e-12)
            np.testing.assert_allclose([[_run_expression(e, names, x.tolist()) for e in row] for row in terms[1]], g, atol=1e-12)
        if model.has_regressor:
            D = model.regressor(x)
            np.testing.assert_allclose(model.evaluate_regressor(x.tolist()), D)
            terms = model.regressor_expressions(names, _constant)
            if terms is not None:
                got = [[_run_expression(e, names, x.tolist()) for e in row] for row in terms]
                np.testing.assert_allclose(got, D, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kappa", [Linear(3.0), Cubic(0.5), FixedTimeRate(1.9, 2.1, 0.8, 1.2)])
def test_inlined_class_k_expressions_equal_the_functions(kappa):
    for h in np.linspace(-2.0, 3.0, 41):
        expected = float(kappa(h))
        assert _run_expression(kappa.expression("h", _constant), ["h"], [float(h)]) == pytest.approx(expected, rel=1e-12, abs=1e-14)


def test_a_copied_filter_compiles_its_own_step(rng):
    """deepcopy must not share the generated step (it binds the original's arrays and DAQP model)."""
    import copy

    original = make_filter(gym.make(STG, disable_env_checker=True), "blr")
    clone = copy.deepcopy(original)
    assert clone.compiled_step is not None and clone.compiled_step is not original.compiled_step
    assert clone.compiled_step.step is not original.compiled_step.step
    original.reset(seed=0)
    clone.reset(seed=0)
    for _ in range(50):
        u_nom = rng.uniform(-2.5, 2.5, 2)
        a, b = original.step(u_nom)[4]["safety"], clone.step(u_nom)[4]["safety"]
        _assert_same((a["u_safe"], a), (b["u_safe"], b))
    np.testing.assert_array_equal(original.unwrapped.state, clone.unwrapped.state)


@pytest.mark.parametrize("env_id", [f"safe_envs/{e[0]}" for e in GYM_ENVS])
def test_compiled_constraint_values_equal_the_value_methods_exactly(env_id, rng):
    """info["constraints"] comes from SafetySpec's generated values(): bit-for-bit each constraint's value()."""
    import copy
    import pickle

    env = gym.make(env_id, disable_env_checker=True).unwrapped
    env.reset(seed=0)
    spec = env.safety_spec
    for s in (spec, copy.deepcopy(spec), pickle.loads(pickle.dumps(spec))):
        for _ in range(200):
            x = env.state + rng.normal(0.0, 2.0, env.state.shape)
            t = float(rng.uniform(0, 5))
            assert s.values(t, x) == {c.name: float(c.value(t, x)) for c in spec.constraints}


def test_subclasses_that_override_the_math_are_not_inlined_with_their_parents_source(rng):
    """A subclass that changes value()/rows() but inherits expression()/lie_rows() must not get the
    parent's formula compiled: it is called (or the filter stays general)."""
    from safe_envs.spec import SafetySpec
    from safe_envs.constraints import EllipseExterior
    from wrappers.cbf import KnownParameters, ZeroingCBF

    class Inflated(EllipseExterior):  # h = 2·(parent h): same zero set, different values and gradient
        def value(self, t, x):
            return 2.0 * super().value(t, x)

        def grad(self, t, x):
            return 2.0 * super().grad(t, x)

    class Doubled(ZeroingCBF):  # rows() changes, lie_rows() is inherited
        def rows(self, ctx):
            rows = super().rows(ctx)
            rows.b = rows.b - 0.5
            return rows

    inflated = Inflated("obstacle_1", [1.0, -6.0], [1.0, 4.99])

    def env_with_inflated_obstacle():
        env = gym.make(STG, disable_env_checker=True)
        s = env.unwrapped.safety_spec
        env.unwrapped.safety_spec = SafetySpec(s.model, (inflated,), s.input_bounds, s.lyapunov, s.parameter_bounds)
        return env

    x = np.array([2.0, -2.0])
    spec = env_with_inflated_obstacle().unwrapped.safety_spec
    assert spec.values(0.0, x) == {"obstacle_1": float(inflated.value(0.0, x))}

    theta = KnownParameters([-1.0, 1.0])
    compiled = SafetyFilter(env_with_inflated_obstacle(), FilterPlan("cbf", (ZeroingCBF(parameters=theta),)))
    general = SafetyFilter(env_with_inflated_obstacle(), FilterPlan("cbf", (ZeroingCBF(parameters=theta),), qp=QPOptions(compile_step=False)))
    assert compiled.compiled_step is not None and "evaluate_0" in compiled.compiled_step.source
    for _ in range(100):
        x, u_nom = rng.uniform([-1.5, -4.0], [4.0, 3.0]), rng.uniform(-2.5, 2.5, 2)
        _assert_same(compiled.filter(0.0, x, u_nom), general.filter(0.0, x, u_nom))

    assert SafetyFilter(gym.make(STG, disable_env_checker=True), FilterPlan("cbf", (Doubled(parameters=theta),))).compiled_step is None


def test_the_filter_path_table_in_the_docs_is_current():
    """docs/developing.md holds the output of ``python -m safe_envs.app.filter_paths``: regenerate it
    there after giving a filter a compiled or batched form."""
    from pathlib import Path

    from safe_envs.app.filter_paths import END, START, markdown_table

    text = (Path(__file__).resolve().parents[1] / "docs" / "developing.md").read_text()
    documented = text[text.index(START) + len(START) : text.index(END)]
    assert documented == markdown_table(), "regenerate: python -m safe_envs.app.filter_paths --write docs/developing.md"


def test_the_filter_path_table_names_why_a_filter_stays_general():
    from safe_envs.app.filter_paths import gym_paths

    paths = {(p.env, p.filter): p for p in gym_paths()}
    assert paths[("StochasticRobot-v0", "s-cbf")].path == "compiled" and paths[("StochasticRobot-v0", "s-cbf")].batched
    assert paths[("ShootTheGap-v0", "tay")].path == "compiled"
    assert paths[("ShootTheGap-v0", "zha")].path == "compiled"
    assert paths[("PotentialWell-v0", "c-cbf")].path == "float"  # ConsolidatedCBF states float rows
    assert paths[("DoubleIntegratorLemniscate-v0", "e-cbf")].path == "float"  # ExponentialCBF states float rows
    assert paths[("DoubleIntegratorLemniscate-v0", "ho-cbf")].path == "float"  # BreedenHighOrderCBF states float rows
    assert paths[("HighwayMerge-v0", "ra-cbf")].path == "compiled"  # the stacked RA-CBF states its members' LieRows
    # every filter of the default table takes a fast path; a solver the fast paths do not reproduce
    # keeps the general path, and the table says why
    assert not [p for p in paths.values() if p.path == "general"]
    from safe_envs.app.filter_paths import _single

    slow = make_filter(gym.make(STG, disable_env_checker=True), "cbf", solver="clarabel")
    path, reason = _single(slow)
    assert path == "general" and "clarabel" in reason


def test_derived_barriers_have_exact_derivatives_and_float_forms(rng):
    """TAY's saturated barrier h_a and the stochastic barrier B = φ(h): ∂/∂x against central
    differences (batched array methods), and evaluate() equal to the array methods."""
    from safe_envs.testing import constraint_derivative_errors
    from wrappers.cbf.baselines import SaturatedBarrier
    from wrappers.cbf.stochastic import StochasticBarrier

    stg = gym.make(STG, disable_env_checker=True).unwrapped.safety_spec.constraint("obstacle_1")
    disc = gym.make(SR, disable_env_checker=True).unwrapped.safety_spec.constraints[0]
    functions = [SaturatedBarrier(stg, 1.3), StochasticBarrier(disc, "complement"), StochasticBarrier(disc, "exponential", 0.5)]
    for _ in range(30):
        x = rng.uniform(-2.0, 2.0, 2)
        for fn in functions:
            errors = constraint_derivative_errors(fn, 0.0, x, hessian=False)
            assert errors["grad"] < 1e-6, (fn, x)
            value, grad, dt = fn.evaluate(0.0, x.tolist())
            # math.exp (floats) and np.exp (arrays) may differ in the last bit: equal to round-off
            assert value == pytest.approx(float(fn.value(0.0, x)), rel=1e-14) and dt == 0.0
            np.testing.assert_allclose(grad, fn.grad(0.0, x), rtol=1e-14, atol=0.0)
    batch = rng.uniform(-2.0, 2.0, (5, 2))
    for fn in functions:
        assert fn.value(0.0, batch).shape == (5,) and fn.grad(0.0, batch).shape == (5, 2)


def test_tay_closed_loop_is_bit_identical_to_the_general_path(rng):
    """TAY's QPs are infeasible along its runs (docs/fixed_time.md): every step hands the compiled rows
    to the fallback, and the closed loop must be the general path's bit for bit (states, u, diagnostics)."""
    compiled, general = _pair(STG, {}, "tay", {})
    compiled.reset(seed=0)
    general.reset(seed=0)
    handed = 0
    for _ in range(300):
        u_nom = rng.uniform(-2.5, 2.5, 2)
        handed += isinstance(compiled.compiled_step.step(compiled.target.t, compiled.target.state, u_nom), UncertifiedStep)
        a, b = compiled.step(u_nom)[4]["safety"], general.step(u_nom)[4]["safety"]
        np.testing.assert_array_equal(compiled.unwrapped.state, general.unwrapped.state)
        np.testing.assert_array_equal(a["u_safe"], b["u_safe"])
        assert (a["status"], a["fallback"], a["conditions"]) == (b["status"], b["fallback"], b["conditions"])
    assert handed == 300


ROBUST_ADAPTIVE = ["robust-adaptive-cbf", "bla", "pro", "lop", "lsm", "sp-cbf"]


@pytest.mark.parametrize("name", ROBUST_ADAPTIVE)
def test_estimator_float_forms_equal_the_array_forms(name, rng):
    """What the compiled step reads of an estimator (θ̂, η, η̇, Θ, Γ⁻¹) equals its array methods
    exactly, along a closed-loop run, and the inlined shrink ½ηᵀΓ⁻¹η equals shrink_terms."""
    from wrappers.cbf.robust_adaptive import ShrinkShift, has_scalar_error_bound, shrink_terms

    env = make_filter(gym.make(STG, disable_env_checker=True), name)
    env.reset(seed=0)
    est = env.estimators[0]
    shift = ShrinkShift(est)
    for step in range(60):
        t = env.target.t
        eta, eta_dot = est.error_bound_floats(t)
        assert eta == est.error_bound(t).tolist() and eta_dot == est.error_bound_rate(t).tolist()
        assert est.theta_hat_floats() == est.theta_hat.tolist()
        assert est.box_floats() == (est.lower.tolist(), est.upper.tolist())
        assert est.fixed_box_floats() in (None, est.box_floats())
        assert est.gamma_inverse_floats() == (1.0 / np.diag(est.gamma)).tolist()
        assert est.gamma_inverse_trace() == float(np.sum(1.0 / np.diag(est.gamma)))
        # the array formulas the float forms replace: Tr(Γ⁻¹)-scaled scalars for η(t)·1, else Σ_i
        ginv = 1.0 / np.diag(est.gamma)
        e, r = est.error_bound(t), est.error_bound_rate(t)
        if has_scalar_error_bound(est):
            trace = float(np.sum(ginv))
            expected = (0.5 * trace * e[0] * e[0], trace * e[0] * r[0])
        else:
            expected = (0.5 * float(np.sum(ginv * e * e)), float(np.sum(ginv * e * r)))
        assert shrink_terms(est, t)[:2] == expected
        assert shift(t) == expected
        # the one tuple the compiled step reads per step: the same floats, refreshed by every update
        lower, upper = est.box_floats()
        assert reads_step_floats(est) and "step_floats(t)" in env.compiled_step.source
        assert est.step_floats(t) == (*eta, *eta_dot, *est.theta_hat_floats(), *est.gamma_inverse_floats(), est.gamma_inverse_trace(), *lower, *upper)
        env.step(rng.uniform(-2.5, 2.5, 2))


def test_an_estimator_subclass_with_an_unmarked_update_is_read_through_its_float_forms(rng):
    """A subclass that overrides update without @refreshes_step_floats would leave the snapshot stale:
    the compiled step then calls the separate float forms, and still equals the general path."""
    from wrappers.estimators.base import refreshes_step_floats
    from wrappers.estimators.fixed_time import RegressionFixedTimeEstimator

    class HalfStep(RegressionFixedTimeEstimator):
        def update(self, m):  # θ̂ moves, the snapshot is not refreshed
            super().update(m)
            self._theta = 0.5 * self._theta

    class MarkedHalfStep(HalfStep):
        update = refreshes_step_floats(HalfStep.update)

    assert not reads_step_floats(HalfStep.__new__(HalfStep)) and reads_step_floats(MarkedHalfStep.__new__(MarkedHalfStep))
    for cls, reads in ((HalfStep, False), (MarkedHalfStep, True)):
        compiled, general = _pair(STG, {}, "pro", {})
        for f in (compiled, general):  # the same estimator type in both filters, before the compiled step is built
            est = f.estimators[0]
            est.__class__ = cls
            f.compiled_step = f._compile_step()
        assert general.compiled_step is None and ("step_floats(t)" in compiled.compiled_step.source) == reads
        compiled.reset(seed=0)
        general.reset(seed=0)
        for _ in range(100):
            u_nom = rng.uniform(-2.5, 2.5, 2)
            a, b = compiled.step(u_nom)[4]["safety"], general.step(u_nom)[4]["safety"]
            np.testing.assert_allclose(compiled.unwrapped.state, general.unwrapped.state, atol=1e-6)
            _assert_same((a["u_safe"], a), (b["u_safe"], b))


def test_the_inlined_shift_and_disturbance_magnitude_equal_their_calls(rng):
    """ShrinkShift.expression (both bound kinds, and the Remark 3.7 form) and ZHA's inlined D̄(x)
    evaluate to the values of the calls they replace, bit for bit."""
    from safe_envs.expressions import SourceBuilder
    from wrappers.cbf.baselines import DisturbanceTerm
    from wrappers.cbf.robust_adaptive import ShrinkShift

    for name, lambda1 in [("bla", None), ("pro", None), ("lsm", None), ("bla", 1.5), ("pro", 2.0)]:
        env = make_filter(gym.make(STG, disable_env_checker=True), name)
        env.reset(seed=0)
        for _ in range(30):
            env.step(rng.uniform(-2.5, 2.5, 2))
        shift = ShrinkShift(env.estimators[0], lambda1)
        src = SourceBuilder()
        s, s_dot = shift.expression(src)
        src.add(f"return {s}, {s_dot}")
        fn = src.compile(src.function("f(t)"), "f", "<shift>")
        for t in np.linspace(0.0, 0.5, 11).tolist():
            assert fn(t) == shift(t), (name, lambda1, t)
    for regressor in ("full_rank", "rank_deficient"):
        env = make_filter(gym.make(STG, disable_env_checker=True, regressor=regressor), "zha")
        env.reset(seed=0)
        est = env.estimators[0]
        src = SourceBuilder()
        names = ["x0", "x1"]
        magnitude = DisturbanceTerm(est, -1.0)._magnitude_expression(names, src)
        src.add(f"return {magnitude}")
        fn = src.compile(src.function("f(x0, x1)"), "f", "<magnitude>")
        for _ in range(200):
            x = rng.uniform(-5.0, 5.0, 2)
            assert fn(*x.tolist()) == est.disturbance_magnitude(x)


def test_the_error_bound_stands_still_exactly_on_its_constant_spans():
    """FixedTimeErrorBound.constant_span: before t_start and from settled_from on, the (η, η̇) it
    states are eta_and_rate's bit for bit; None in the transient."""
    from wrappers.estimators.fixed_time import FixedTimeErrorBound

    for c_lo, c_hi, mu, t_start in [(50.0, 50.0, 5.000000000000001, 0.1), (0.3, 2.0, 3.0, 0.0), (7.0, 0.2, 9.5, 1.25)]:
        bound = FixedTimeErrorBound(c_lo, c_hi, mu, np.array([0.4, 2.5]), np.array([20.0, 20.0]), t_start)
        T = bound.settled_from
        assert abs(T - bound.zero_time) <= 1e-12 * (1.0 + T)
        for t in [-5.0, t_start - 1e-9, math.nextafter(t_start, -math.inf), T, math.nextafter(T, math.inf), T + 1e-9, T + 3.0, 1e6]:
            span = bound.constant_span(t)
            assert span is not None and span[2] <= t < span[3], t
            assert span[:2] == bound.eta_and_rate(t), t
        for t in np.linspace(t_start, T, 50)[1:-1].tolist():
            assert bound.constant_span(t) is None and bound.eta_and_rate(t)[0] > 0.0
        assert bound.constant_span(math.nan) is None


@pytest.mark.parametrize("name", ["bla", "pro"])
def test_step_floats_equal_the_float_forms_before_during_and_after_the_transient(name, rng):
    """The step-floats tuple of an estimator with the continuous bound, after updates in each part of
    η(t) (before t_start, in the transient, after η reached 0), at times in every part: the separate
    float forms' values exactly, whether the snapshot's span holds them or step_floats evaluates η."""
    env = make_filter(gym.make(STG, disable_env_checker=True), name)
    env.reset(seed=0)
    est = env.estimators[0]
    bound = est.error_bound_model()
    probes = [0.0, 0.5 * bound.t_start, math.nextafter(bound.t_start, -math.inf), bound.t_start,
              0.5 * (bound.t_start + bound.settled_from), math.nextafter(bound.settled_from, -math.inf), bound.settled_from, 3.0]
    hits = set()
    for step in range(int(math.ceil((bound.settled_from + 0.002) / env.unwrapped.dt))):
        assert not any(env.step(rng.uniform(-2.5, 2.5, 2))[2:4])
        if step % 10:
            continue
        span = bound.constant_span(env.unwrapped.t)
        hits.add("transient" if span is None else ("before" if span[1] == 0.0 and span[0] > 0.0 else "settled"))
        for t in probes + [env.unwrapped.t]:
            eta, eta_dot = est.error_bound_floats(t)
            lower, upper = est.box_floats()
            assert est.step_floats(t) == (*eta, *eta_dot, *est.theta_hat_floats(), *est.gamma_inverse_floats(), est.gamma_inverse_trace(), *lower, *upper)
    # PRO has no warm-up (t_start = t₀): no update ends before it
    assert hits == ({"before", "transient", "settled"} if bound.t_start > 0.0 else {"transient", "settled"}), hits


def test_zha_reads_one_snapshot_and_writes_its_bound_out(rng):
    """ZHA's compiled step: no bound_from_magnitude call and no d̂.tolist(), one step_floats() call;
    the snapshot is (t₀, d̂) after every update, and the inlined γ equals bound_from_magnitude."""
    from safe_envs.expressions import SourceBuilder

    env = make_filter(gym.make(STG, disable_env_checker=True), "zha")
    source = env.compiled_step.source
    assert "bound_from_magnitude" not in source and "tolist()" not in source.split("u_nominal.tolist()")[1]
    assert source.count("zha_step_floats()") == 1
    env.reset(seed=0)
    est = env.estimators[0]
    src = SourceBuilder()
    src.add("return " + est.bound_expression("t", "t0", "d", src))
    gamma = src.compile(src.function("f(t, t0, d)"), "f", "<gamma>")
    for _ in range(40):
        assert est.step_floats() == (est.t0, *est.d_hat.tolist())
        env.step(rng.uniform(-2.5, 2.5, 2))
    for _ in range(300):
        t, d = float(rng.uniform(0.0, 0.01)), float(rng.uniform(0.0, 50.0))
        assert gamma(t, est.t0, d) == est.bound_from_magnitude(t, d)


def test_known_parameters_keep_the_product_of_a_zero_estimate():
    """θ̂_k = 0 stays c_k·0.0 in the compiled row, as the general path's np.dot computes it: an
    infinite or NaN c_k gives NaN (non-finite data, which the compiled step hands to the general
    path), not 0.0; only a structural zero c_k (the literal 0.0) is left out."""
    from safe_envs.expressions import SourceBuilder
    from wrappers.cbf import KnownParameters

    known = KnownParameters([0.0, 1.0])
    expr = known.expression(["c0", "c1"], True, SourceBuilder())
    for c in ([math.inf, 2.0], [-math.inf, 2.0], [math.nan, 1.0], [-3.0, 2.0], [5.0, -0.5]):
        compiled = eval(expr, {}, {"c0": c[0], "c1": c[1]})  # noqa: S307 — our own generated source
        with np.errstate(invalid="ignore"):
            general = known.term(None, np.array(c), True)
        assert (math.isnan(compiled) and math.isnan(general)) or compiled == general, (c, compiled, general)
    assert known.expression(["0.0", "c1"], True, SourceBuilder()) == "c1"
    assert KnownParameters([0.0, 0.0]).expression(["0.0", "0.0"], True, SourceBuilder()) == "0.0"

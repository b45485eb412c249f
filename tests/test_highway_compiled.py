"""The compiled filter step on the highway merge (cbf, the stacked ra-cbf) and the potential well (cbf).

Their models and constraints publish expressions, so nothing of the step goes through numpy; the
stacked RA-CBF states its rows as its members' LieRows. Checked here: the generated code equals the
array methods (values bit for bit), the barriers read the sensing the filter saw, and compiled and
general steps agree on recorded states — feasible ones and infeasible ones (which the compiled step
hands to the general path and its fallback).
"""

import math

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("highway_env")

import safe_envs  # noqa: E402,F401
from agents import make_agent  # noqa: E402
from safe_envs.expressions import SourceBuilder  # noqa: E402
from wrappers import make_filter  # noqa: E402
from wrappers.cbf.base import Measurement  # noqa: E402

HW = "safe_envs/HighwayMerge-v0"
PW = "safe_envs/PotentialWell-v0"


def _assert_same(out, ref):
    (u, diag), (u_ref, diag_ref) = out, ref
    np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-9)
    for key in ("status", "fallback", "intervened"):
        assert diag[key] == diag_ref[key], key
    assert diag["conditions"].keys() == diag_ref["conditions"].keys()
    for label, row in diag["conditions"].items():
        ref_row = diag_ref["conditions"][label]
        assert row["value"] == pytest.approx(ref_row["value"], rel=1e-12, abs=1e-12)
        for key in ("residual", "slack"):
            if ref_row[key] is None:
                assert row[key] is None
            else:
                assert row[key] == pytest.approx(ref_row[key], abs=1e-6)


def _generated(fn, n: int):
    """(t, x) -> (value, grad, dt) compiled from ``fn.expression`` exactly as the filter step builds it."""
    src = SourceBuilder()
    xs = [f"x{i}" for i in range(n)]
    src.add(f"{', '.join(xs)}, = x.tolist()")
    value, grad, dt = fn.expression(xs, src)
    src.add(f"return {value}, [{', '.join(grad)}], {dt}")
    return src.compile(src.function("terms(t, x)"), "terms", "<test>")


def _traffic_states(env, rng, k: int):
    """States of the ego near the road and near each vehicle (where τ̂ of (2.18) does not saturate)."""
    base = env.unwrapped
    z = base.state
    out = []
    for _ in range(k):
        x = z + rng.normal(0.0, [3.0, 1.0, 0.1, 0.05, 2.0])
        j = rng.integers(len(base.snapshot.positions))
        if rng.uniform() < 0.6:  # next to vehicle j, moving roughly with it
            x[:2] = base.snapshot.positions[j] + rng.normal(0.0, 4.0, 2)
        out.append(x)
    return out


def test_highway_and_potential_well_steps_compile_with_everything_inlined():
    for env_id, name in ((HW, "cbf"), (HW, "ra-cbf"), (PW, "cbf")):
        env = make_filter(gym.make(env_id, disable_env_checker=True), name)
        assert env.compiled_step is not None, (env_id, name)
        source = env.compiled_step.source
        assert "evaluate" not in source  # no model or constraint is called through numpy


def test_generated_highway_terms_equal_the_array_methods(rng):
    env = gym.make(HW, disable_env_checker=True)
    env.reset(seed=2)
    for _ in range(60):
        env.step(np.zeros(2))
    base = env.unwrapped
    spec = base.safety_spec
    generated = [(c, _generated(c, 5)) for c in spec.constraints]
    model_terms = spec.model.expressions([f"x{i}" for i in range(5)], SourceBuilder())
    assert model_terms is not None
    for x in _traffic_states(env, rng, 300):
        t = base.t + float(rng.choice([0.0, rng.uniform(-0.05, 0.05)]))
        for c, terms in generated:
            value, grad, dt = terms(t, x)
            assert value == float(c.value(t, x)), c.name  # bit for bit, as info["constraints"] needs
            np.testing.assert_allclose(grad, c.grad(t, x), rtol=1e-12, atol=1e-12 * max(1.0, abs(value)))
            assert dt == pytest.approx(float(c.time_derivative(t, x)), rel=1e-12, abs=1e-12 * max(1.0, abs(value)))
        assert spec.values(t, x) == {c.name: float(c.value(t, x)) for c in spec.constraints}


def test_collision_barrier_rate_in_t_is_the_derivative_of_its_generated_value(rng):
    """∂h/∂t of the generated code against central differences of the generated value in t (the
    sensed traffic moves along its constant-acceleration prediction)."""
    env = gym.make(HW, disable_env_checker=True)
    env.reset(seed=4)
    for _ in range(30):
        env.step(np.zeros(2))
    base = env.unwrapped
    for c in base.safety_spec.constraints[1:]:
        terms = _generated(c, 5)
        for x in _traffic_states(env, rng, 20):
            t, eps = base.t + 0.01, 1e-6
            numeric = (terms(t + eps, x)[0] - terms(t - eps, x)[0]) / (2 * eps)
            assert terms(t, x)[2] == pytest.approx(numeric, rel=1e-5, abs=1e-5 * max(1.0, abs(terms(t, x)[0])))


def test_a_time_reads_the_sensing_it_first_read_after_one_update():
    """The RA-CBF's I_L update asks the barriers at the step's start after the traffic moved on: it
    gets the traffic the filter saw; a new time, or a time asked after a reset, reads the live traffic."""
    env = gym.make(HW, disable_env_checker=True)
    env.reset(seed=1)
    base = env.unwrapped
    bank = base.safety_spec.constraints[1].bank
    t0, x0 = base.t, base.state.copy()
    seen = base.safety_spec.values(t0, x0)
    version = base.snapshot.version
    env.step(np.zeros(2))
    assert base.snapshot.version == version + 1 and base.snapshot.t > t0
    assert bank.sensing(t0).version == version
    assert base.safety_spec.values(t0, x0) == seen
    assert bank.sensing(base.t).version == base.snapshot.version
    assert bank.sensing(t0 + 0.5 * base.dt).version == base.snapshot.version  # never asked: live
    env.reset(seed=2)
    assert bank.sensing(0.0).version == base.snapshot.version


def _shared_pair(name: str, **options):
    """A compiled and a general filter over one env (one traffic): only the first steps it."""
    base = gym.make(HW, disable_env_checker=True)
    compiled = make_filter(base, name, **options)
    general = make_filter(base, name, compile_step=False, **options)
    assert compiled.compiled_step is not None and general.compiled_step is None
    return compiled, general


def _set_integral(condition, values) -> None:
    condition.drift_integral = np.array(values, dtype=float)
    for member, v in zip(condition.members, condition.drift_integral.tolist()):
        member.drift_integral = v


@pytest.mark.parametrize("name", ["cbf", "ra-cbf"])
def test_compiled_and_general_agree_on_recorded_highway_states(name, rng):
    """Along closed loops of the default agent with noise on its input: at every recorded state both
    filters give the same answer; for the RA-CBF also with I_L raised until its rows are infeasible."""
    compiled, general = _shared_pair(name)
    policy = make_agent(None, compiled)
    statuses, compiled_answers = {}, 0
    for seed in (0, 7):
        compiled.reset(seed=seed)
        base = compiled.unwrapped
        general.reset_filter(base.t, base.state)
        for k in range(120):
            t, x = base.t, base.state.copy()
            u_nom = policy.act(x, t) + rng.normal(0.0, 0.5, 2)
            probes = [None] if name == "cbf" else [None, 0.5, 3.0]  # raised I_L: tighter, then infeasible rows
            for extra in probes:
                if extra is not None:
                    saved = compiled.conditions[0].drift_integral.copy()
                    for f in (compiled, general):
                        _set_integral(f.conditions[0], saved + extra)
                out = compiled.filter(t, x, u_nom)
                compiled_answers += compiled.compiled_step.step(t, x, u_nom) is not None
                _assert_same(out, general.filter(t, x, u_nom))
                statuses[out[1]["status"]] = statuses.get(out[1]["status"], 0) + 1
                if extra is not None:
                    for f in (compiled, general):
                        _set_integral(f.conditions[0], saved)
            compiled.step(u_nom)
            if name == "ra-cbf":
                general.conditions[0].observe(Measurement(t=t, x=x, u=compiled._last_u, x_next=base.state, dt=base.dt))
                np.testing.assert_allclose(general.conditions[0].drift_integral, compiled.conditions[0].drift_integral, rtol=0, atol=1e-12)
    assert statuses.get("optimal", 0) > 100 and compiled_answers > 100
    if name == "ra-cbf":
        assert sum(n for s, n in statuses.items() if s != "optimal") > 10, statuses


@pytest.mark.parametrize("name", ["cbf", "ra-cbf"])
def test_compiled_and_general_closed_loops_agree(name, rng):
    """Two envs, same seed and nominal inputs: compiled and general trajectories (and I_L) agree to round-off."""
    make = lambda compile_step: make_filter(gym.make(HW, disable_env_checker=True), name, compile_step=compile_step)  # noqa: E731
    a, b = make(True), make(False)
    policy = make_agent(None, a)
    a.reset(seed=3)
    b.reset(seed=3)
    for _ in range(150):
        u = policy.act(a.unwrapped.state, a.unwrapped.t) + rng.normal(0.0, 0.3, 2)
        ia, ib = a.step(u)[4], b.step(u)[4]
        assert ia["safety"]["status"] == ib["safety"]["status"]
        np.testing.assert_allclose(a.unwrapped.state, b.unwrapped.state, rtol=0, atol=1e-9)
    if name == "ra-cbf":
        np.testing.assert_allclose(a.conditions[0].drift_integral, b.conditions[0].drift_integral, rtol=0, atol=1e-12)


def test_potential_well_compiled_and_general_agree_feasible_and_infeasible(rng):
    make = lambda compile_step: make_filter(gym.make(PW, disable_env_checker=True), "cbf", compile_step=compile_step)  # noqa: E731
    compiled, general = make(True), make(False)
    compiled.reset(seed=0)
    general.reset(seed=0)
    statuses = set()
    for _ in range(400):
        x = rng.uniform(-2.3, 2.3, 1)
        u_nom = rng.uniform(-1.5, 1.5, 1)
        out = compiled.filter(0.0, x, u_nom)
        _assert_same(out, general.filter(0.0, x, u_nom))
        statuses.add(out[1]["status"])
    assert "optimal" in statuses and len(statuses) > 1, statuses
    for _ in range(300):
        u = rng.uniform(-1.5, 1.5, 1)
        a, b = compiled.step(u)[4]["safety"], general.step(u)[4]["safety"]
        np.testing.assert_array_equal(compiled.unwrapped.state, general.unwrapped.state)
        _assert_same((a["u_safe"], a), (b["u_safe"], b))


def test_potential_well_expressions_have_exact_derivatives(rng):
    """f, g of (6.54) and the limits h₁, h₂ from their generated source, against central differences."""
    env = gym.make(PW, disable_env_checker=True).unwrapped
    spec = env.safety_spec
    src = SourceBuilder()
    (f,), ((g,),) = spec.model.expressions(["x0"], src)
    fg = eval(f"lambda x0: ({f}, {g})", {"math": math})  # noqa: S307 — our own generated source
    eps = 1e-6
    for x in rng.uniform(-1.9, 1.9, 50):
        fx, gx = fg(x)
        assert fx == float(spec.model.f(np.array([x]))[0]) and gx == float(spec.model.g(np.array([x]))[0, 0])
        df = (fg(x + eps)[0] - fg(x - eps)[0]) / (2 * eps)
        dg = (fg(x + eps)[1] - fg(x - eps)[1]) / (2 * eps)
        assert df == pytest.approx(float(spec.model.f_jacobian(np.array([x]))[0, 0]), rel=1e-6, abs=1e-8)
        assert dg == pytest.approx(float(spec.model.g_jacobian(np.array([x]))[0, 0, 0]), rel=1e-6, abs=1e-8)
        for c in spec.constraints:
            terms = _generated(c, 1)
            value, (grad,), _ = terms(0.0, np.array([x]))
            assert value == float(c.value(0.0, np.array([x])))
            numeric = (terms(0.0, np.array([x + eps]))[0] - terms(0.0, np.array([x - eps]))[0]) / (2 * eps)
            assert grad == pytest.approx(numeric, rel=1e-8, abs=1e-8)


def test_a_copied_ra_cbf_filter_generates_its_own_integrator_terms(rng):
    """deepcopy (the benchmark's general twin) must not share the generated I_L terms: they read the
    original's traffic."""
    import copy

    original = make_filter(gym.make(HW, disable_env_checker=True), "ra-cbf")
    original.reset(seed=0)
    clone = copy.deepcopy(original)
    a, b = original.conditions[0], clone.conditions[0]
    assert a._float_terms is not None and b._float_terms is not None and b._float_terms is not a._float_terms
    for _ in range(40):
        u = rng.uniform(-0.3, 0.3, 2)
        original.step(u)
        clone.step(u)
    np.testing.assert_array_equal(original.unwrapped.state, clone.unwrapped.state)
    np.testing.assert_array_equal(a.drift_integral, b.drift_integral)

"""The highway merge's compiled `cbf` and `ra-cbf` steps with the traffic prediction and h(I_L) as source.

The traffic prediction p_j(t) = p_j + ṗ_j·s + ½p̈_j·s², ṗ_j(t) = ṗ_j + p̈_j·s (s = t − t_s,
safe_envs/constraints/moving_vehicle.py) is written out as source on the raw sensed floats
(``SensedTraffic``), and the RA-CBF's h(I_L) of (5.13) as source on its ``RiskLevelTable``, so both
highway filters take the native kernel. Checked here, bit for bit: the float formula against numpy's
prediction on many random inputs; the generated barrier terms against the array methods on random
traffic; the table's level choice against ``level_value``; and the native step against the CPython
step and the general path on random feasible, infeasible and non-finite states and along closed
loops, for both filters. The kernels are built once for the module, on 3 vehicles (the same row
source as the study's 10), so that they compile quickly on a cold cache.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("numba")
pytest.importorskip("highway_env")

import safe_envs  # noqa: E402,F401
from safe_envs.constraints.future_focused import Horizon, Relaxation  # noqa: E402
from safe_envs.constraints.moving_vehicle import TrafficBarrierTerms  # noqa: E402
from safe_envs.expressions import SourceBuilder  # noqa: E402
from tests.test_compiled_native import (  # noqa: E402
    _assert_close_to_general,
    _assert_identical,
    _canonical,
    _filter,
)
from wrappers.cbf.stochastic import RiskAwareCBF  # noqa: E402

HIGHWAY = "safe_envs/HighwayMerge-v0"
SMALL = {"n_vehicles": 3}
FILTERS = ("cbf", "ra-cbf")


def _random_floats(rng, shape, low: float = -6.0, high: float = 3.0) -> np.ndarray:
    """Floats of random sign over many magnitudes (10**low … 10**high), some exact zeros."""
    out = np.sign(rng.uniform(-1.0, 1.0, shape)) * 10.0 ** rng.uniform(low, high, shape)
    out[rng.uniform(size=shape) < 0.05] = 0.0
    return out


def test_the_float_prediction_equals_numpys_bit_for_bit(rng):
    """numpy's p + ṗ·s + 0.5·p̈·s·s and ṗ + p̈·s on (N, 2) arrays (elementwise IEEE operations, left
    to right) against the same operations on Python floats, the source's order."""
    for _ in range(200):
        p, v, a = (_random_floats(rng, (10, 2)) for _ in range(3))
        s = float(_random_floats(rng, 1)[0]) if rng.uniform() < 0.8 else 0.0
        p_t, v_t = p + v * s + 0.5 * a * s * s, v + a * s
        floats = [
            (pi + vi * s + 0.5 * ai * s * s, vi + ai * s) for pi, vi, ai in zip(p.ravel().tolist(), v.ravel().tolist(), a.ravel().tolist())
        ]
        assert p_t.ravel().tolist() == [f[0] for f in floats]
        assert v_t.ravel().tolist() == [f[1] for f in floats]


class _Traffic(SimpleNamespace):
    """A TrafficView with given data."""


def _bank(rng, n: int) -> TrafficBarrierTerms:
    traffic = _Traffic(t=float(rng.uniform(0.0, 5.0)), version=1, positions=rng.normal(0.0, 20.0, (n, 2)),
                       velocities=rng.normal(20.0, 5.0, (n, 2)), accelerations=rng.normal(0.0, 2.0, (n, 2)))
    return TrafficBarrierTerms(traffic, 2.0, Horizon(k=1000.0, tau_bar=5.0), Relaxation(0.1, mode="constant"))


def test_the_generated_barrier_terms_equal_the_array_methods_on_random_traffic(rng):
    """h_ej, ∂h_ej/∂z, ∂h_ej/∂t of every vehicle from the source (the prediction included) against
    TrafficBarrierTerms.terms (numpy prediction, array rff), bit for bit, at times before, at and
    after the sensing time."""
    for _ in range(20):
        n = 4
        bank = _bank(rng, n)
        src = SourceBuilder()
        xs = [f"x{i}" for i in range(5)]
        src.add(f"{', '.join(xs)}, = x.tolist()")
        out = [bank.expression(j, xs, src) for j in range(n)]
        src.add("return [" + ", ".join(f"({v}, [{', '.join(g)}], {dt})" for v, g, dt in out) + "]")
        terms = src.compile(src.function("terms(t, x)"), "terms", "<test>")
        for _ in range(10):
            t = bank.traffic.t + float(rng.choice([0.0, rng.uniform(-0.5, 2.0)]))
            z = np.array([*rng.normal(0.0, 20.0, 2), *rng.normal(0.0, 0.3, 2), rng.uniform(5.0, 30.0)])
            H, grad, dh_dt, _ = bank.terms(t, z)
            got = terms(t, z)
            assert [g[0] for g in got] == H.tolist()
            assert [g[1] for g in got] == grad.tolist()
            assert [g[2] for g in got] == dh_dt.tolist()


def test_the_sensed_floats_are_the_sensing_the_time_reads(rng):
    """The call and native_array give the same floats: s = t − t_s of the sensing the time reads, then
    the copied data vehicle by vehicle; a traffic update after the step's t keeps that t on its data."""
    bank = _bank(rng, 3)
    tr = bank.traffic
    t0 = tr.t
    first = bank.sensed(t0)
    assert first == bank.sensed.native_array(t0).tolist()
    assert first[0] == 0.0 and first[1:] == np.concatenate([tr.positions, tr.velocities, tr.accelerations], axis=1).ravel().tolist()
    tr.t, tr.version, tr.positions = t0 + 0.1, 2, tr.positions + 1.0  # the env's update to t + Δt
    assert bank.sensed(t0) == first  # the step's start still reads the data it saw
    later = bank.sensed(t0 + 0.25)
    assert later == bank.sensed.native_array(t0 + 0.25).tolist()
    assert later[0] == (t0 + 0.25) - (t0 + 0.1) and later[1] == tr.positions[0, 0]


class _ReferenceSensing:
    """The sensing rule of TrafficBarrierTerms' docstring, as a dict of the last two times asked."""

    def __init__(self, traffic) -> None:
        self.traffic, self.asked, self.live = traffic, {}, None

    def __call__(self, t: float) -> int:
        tr, t = self.traffic, float(t)
        kept = self.asked.get(t)
        if kept is not None and tr.t > t and kept == tr.version - 1:
            return kept
        if self.live != tr.version:
            self.live = tr.version
        if t not in self.asked and len(self.asked) >= 2:
            del self.asked[next(iter(self.asked))]
        self.asked[t] = self.live
        return self.live


def test_the_sensing_a_time_reads_follows_the_rule_on_random_sequences(rng):
    """TrafficBarrierTerms.sensing (two slots) against the rule written as a dict of the last two times,
    on random sequences of asks (new times, repeats of the last two, ±0.0, NaN) and traffic updates."""
    for _ in range(50):
        bank = _bank(rng, 2)
        tr = bank.traffic
        reference = _ReferenceSensing(tr)
        times = [tr.t]
        for _ in range(200):
            if rng.uniform() < 0.2:  # the env's update: a later time, a new version, new data
                tr.t, tr.version = tr.t + 0.1, tr.version + 1
                tr.positions = tr.positions + 1.0
            pick = rng.uniform()
            t = times[-1] if pick < 0.3 else times[-2] if pick < 0.5 and len(times) > 1 else float(
                rng.choice([tr.t, tr.t - 0.1, tr.t + 0.05, 0.0, -0.0, math.nan]))
            times.append(t)
            assert bank.sensing(t).version == reference(t)


def test_the_level_source_picks_the_level_bisect_picks(rng):
    """RiskAwareLevel's source on the table against level_value on the cascaded levels, at the levels,
    between them, beyond them and at NaN, for several I_L."""
    env = gym.make(HIGHWAY, disable_env_checker=True, **SMALL)
    env.reset(seed=0)
    cond = RiskAwareCBF("road", rho_d=[0.001, 0.1, 0.25, 0.5, 0.6], eta=[0.01] * 5, levels=[0.2, 0.4, 0.6, 0.8, 1.0], barrier="exponential")
    cond.bind(env.unwrapped.safety_spec)
    cond.reset(0.0, env.unwrapped.state)
    src = SourceBuilder()
    h = cond.lie_rows()[0].reported.expression("b", src)
    src.add(f"return {h}")
    level = src.compile(src.function("level(b)"), "level", "<test>")
    probes = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.5, -1.0, math.inf, math.nan, *rng.uniform(0.0, 1.2, 50).tolist()]
    for integral in (0.0, -0.3, 0.07, *rng.normal(0.0, 0.1, 5).tolist()):
        cond.drift_integral = integral
        assert cond.level_table.native_array().tolist() == cond.level_table()
        for b in probes:
            assert repr(level(b)) == repr(cond.level_value(b)), (integral, b)


@pytest.fixture(scope="module")
def highway_filters():
    """{filter: (native filter, CPython-step filter, general filter)} on 3 vehicles, built once."""
    from wrappers import make_filter

    out = {}
    for name in FILTERS:
        native, python = _filter(HIGHWAY, SMALL, name, {}, True), _filter(HIGHWAY, SMALL, name, {}, False)
        assert native.compiled_step.native is not None, native.compiled_step.native_reason
        general = make_filter(gym.make(HIGHWAY, disable_env_checker=True, **SMALL), name, compile_step=False)
        out[name] = (native, python, general)
    return out


def test_both_highway_kernels_read_their_inputs_in_place(highway_filters):
    """The sensed traffic (and the RA-CBF's table) reach the kernel as array arguments, not packed; the
    kernel holds the prediction and the level choice; no Python call is left in it."""
    for name, (native, _, _) in highway_filters.items():
        step = native.compiled_step.native
        kernel = step.sources["step"]
        assert "sensed_traffic_native_array(t)" in step.driver_source
        assert kernel.startswith("def step(t, data, work, state, sense0, z, x, u_nominal, in0" + (", in1):" if name == "ra-cbf" else "):"))
        assert "0.5 *" in kernel and "sensed" not in kernel and "level_value" not in kernel
    ra = highway_filters["ra-cbf"][0].compiled_step.native
    assert "risk_levels_native_array()" in ra.driver_source and ra.sources["step"].count(" if ") >= 4 * 4


def _inputs(env, rng, count: int):
    """Random (t, x, u_nom) around the initial state at times around the sensing, and one non-finite state."""
    base = env.unwrapped
    x0 = np.asarray(base.state, dtype=float)
    for _ in range(count):
        x = x0 + rng.uniform(-1.0, 1.0, 5) * [6.0, 2.0, 0.4, 0.1, 6.0]
        yield base.t + float(rng.uniform(-0.2, 1.0)), x, rng.uniform(-3.0, 3.0, 2)
    yield base.t, np.full(5, math.nan), np.zeros(2)


@pytest.mark.parametrize("name", FILTERS)
def test_native_equals_cpython_and_agrees_with_the_general_path_on_random_states(name, highway_filters, rng):
    native, python, general = highway_filters[name]
    for f in (native, python, general):
        f.reset(seed=0)
    kinds = set()
    for _ in range(3):  # after some steps: I_L ≠ 0, traffic updated
        for t, x, u in _inputs(native, rng, 120):
            kinds.add(_assert_identical(native.compiled_step.step(t, x, u), python.compiled_step.step(t, x, u)))
            out = native.filter(t, x, u)
            _assert_identical(out, python.filter(t, x, u))
            # against the general path where the rows are of moderate size: off the road the RA-CBF's
            # B = e^{−h} reaches 1e12…1e75, and the residuals' round-off with it
            if np.all(np.isfinite(x)) and np.abs(general.build_qp(t, x, u)[0][3]).max() < 1e6:
                _assert_close_to_general(out, general.filter(t, x, u))
        action = rng.uniform(native.action_space.low, native.action_space.high)
        for f in (native, python, general):
            f.step(action)
    assert {"optimal", "general"} <= kinds and kinds & {"infeasible", "error"}, kinds


@pytest.mark.parametrize("name", FILTERS)
def test_native_closed_loop_is_bit_identical(name, highway_filters, rng):
    """Two episodes: the same observations, infos and I_L on every step (the RA-CBF's integrator update
    after each native step reads the sensing the filter saw)."""
    native, python, _ = highway_filters[name]
    statuses = set()
    for episode in range(2):
        native.reset(seed=episode)
        python.reset(seed=episode)
        for _ in range(100):
            action = rng.uniform(native.action_space.low, native.action_space.high)
            a, b = native.step(action), python.step(action)
            statuses.add(a[4]["safety"]["status"])
            assert _canonical(a[0]) == _canonical(b[0])
            assert _canonical(a[4]["safety"]) == _canonical(b[4]["safety"])
            assert _canonical(a[4]["constraints"]) == _canonical(b[4]["constraints"])
            if name == "ra-cbf":
                assert native.conditions[0].drift_integral.tobytes() == python.conditions[0].drift_integral.tobytes()
            if a[2] or a[3]:
                assert (a[2], a[3]) == (b[2], b[3])
                break
    assert "optimal" in statuses, statuses

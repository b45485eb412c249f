"""The float step of the multi-bicycle collision filters as one generated function (issue 17).

:mod:`wrappers.float_step` computes the intersection filters' rows on Python floats, bit for bit
the general path's numbers, but pays for a :class:`~wrappers.cbf.base.StepContext` (numpy f, g and
the fixed controls' drift), a dozen list-building calls per condition and the per-step assembly of
the QP. For a :class:`~safe_envs.dynamics.multi_bicycle.MultiBicycle` with the centralized QP's
structure (thesis (2.26)–(2.28)) this module writes the whole step out instead, for the filter's
exact vehicle count, pair list and options, in the same float operations in the same order:

* f of (2.8a–c) and the effective drift f + g_fixed·u_fixed of the fixed controls (ω), with g the
  model's constant input matrix folded in as literals (a product by 1.0 dropped, which is exact; a
  product by 0.0 kept, so even the signs of zeros are the general path's);
* each bicycle body's ṗ and the ψ, β, v columns of ∂ṗ/∂z once (``_bicycle_floats`` of
  :mod:`wrappers.cbf.pairs`), the pair differences ξ, ν, α^f, α^g (identical α^g columns shared);
* the pair rows of each collision condition from its own ``pair_rows_source`` (the FF-/RFF-CBF of
  :mod:`wrappers.cbf.future_focused`, the exponential 0-CBF of :mod:`wrappers.cbf.exponential`);
* the speed rows (2.28c) of :class:`~wrappers.cbf.zeroing.ZeroingCBF` / :class:`~wrappers.cbf.slacked.SlackedCBF`
  from the constraints' own ``expression`` (one non-zero ∂h/∂v, as ``single_entry_lie_terms``);
* the checks of the float step (finite data, the scale of q, what ``check_values`` / ``check_scale``
  would reject goes to the general path untouched), then the filter's own daqp backend on the QP
  arrays, which persist and are rewritten in place (rows of literals once; daqp re-reads every
  array at each update): the same backend call as ``solve_trusted`` (:meth:`ArrayQPSolver.solve_trusted_untimed`,
  without its timer unless timing is recorded), so the warm-start history is the general path's and
  a failed solve is handed to the general path's fallback as before;
* the same ``info["safety"]``, the residuals A z − b by the same BLAS dgemv as the general path's
  ``A @ z`` (``ndarray.dot`` makes the identical call with less dispatch).

Constant subexpressions are folded at generation only where the original evaluates them first
(e.g. ½k of ½k(1 − tanh²)), by the same float operations. Where f and g_fixed·u_fixed meet: the
BLAS product g_fixed·u_fixed has at most one 1.0 per row among zeros and every row also sums +0.0
products of the free controls' zero entries, so it is exactly u_j or +0.0, and f_i + u_j, f_i + 0.0
reproduce it, signed zeros included (tests/test_intersection_speed.py checks it on −0.0 inputs).

Where numba is installed (the extra ``fast``), the arithmetic up to the solve and after it runs as
machine code (:class:`NativeRows`, issue 17): kernels derived from this CPython source statement by
statement, computing its doubles (:mod:`safe_envs.native`), which hand every step they do not answer
to the CPython step — the reference, and the step itself without numba or with ``SAFE_ENVS_NATIVE=0``.

The trigonometric functions are ``math``'s; the generated f equals ``MultiBicycle.f`` (numpy) only
where numpy's float64 cos, sin and tan are the C library's, which :func:`numpy_trig_is_libm` checks
on a grid of values before the fused step is used (numpy 2.4 on x86-64 without AVX-512: equal; its
float64 tanh is not, which is why the pair rows use ``math.tanh`` there too, as the float rows do).
"""

from __future__ import annotations

import ast
import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from safe_envs.dynamics.multi_bicycle import numpy_trig_is_libm
from safe_envs.expressions import SourceBuilder, clipped, is_literal, publishes
from wrappers.cbf.base import diagnostic_labels
from wrappers.diagnostics import INTERVENTION_TOLERANCE, safety_info
from wrappers.qp.daqp_backend import infinite_bound_pattern
from wrappers.qp.problem import LINEAR_TERM_RATIO_LIMIT, OPTIMAL, QPData, QPSolution

if TYPE_CHECKING:
    from wrappers.cbf.base import Condition
    from wrappers.layout import QPLayout
    from wrappers.qp.daqp_backend import DaqpSolver


_UNIT_FACTOR = re.compile(r"^1\.0 \* ([A-Za-z_]\w*)$")


@dataclass(frozen=True)
class RowSource:
    """One QP row as source text: ``coefficients`` over the free controls, ``b`` and the reported value."""

    coefficients: list[str]
    b: str
    value: str


@dataclass(frozen=True)
class PairSource:
    """Source names of one pair's ξ = (x0, x1), ν = (n0, n1), α^f = (af0, af1) and the α^g columns."""

    x0: str
    x1: str
    n0: str
    n1: str
    af0: str
    af1: str
    agx: list[str]
    agy: list[str]


def product(a: str, b: str) -> str:
    """a·b as source; a factor that is the literal 1.0 is dropped (exact), a literal 0.0 is kept."""
    if b == "1.0":
        return a
    if a == "1.0":
        return b
    return f"{a} * {b}"


class BicycleRowSource:
    """The shared source of one fused step: state, f, the bodies' kinematics and pair differences.

    ``let`` assigns an expression once (the same text gives the same variable), so identical terms —
    the α^g columns of controls a pair does not touch — are computed once.
    """

    def __init__(self, src: SourceBuilder, layout: "QPLayout") -> None:
        model = layout.spec.model
        self.src = src
        # math's functions as globals of the generated code (one lookup instead of two per call)
        src.namespace.update(cos=math.cos, sin=math.sin, tan=math.tan, tanh=math.tanh)
        self.n_x, m_all = model.state_dim, model.control_dim
        self.free = list(range(m_all)) if layout.free is None else layout.free.tolist()
        self.fixed = [] if layout.fixed is None else layout.fixed.tolist()
        self.m = len(self.free)
        self.x = [f"x{i}" for i in range(self.n_x)]
        self.un = [f"un{j}" for j in range(m_all)]
        lower, upper = layout.spec.input_bounds.lower.tolist(), layout.spec.input_bounds.upper.tolist()
        self._bounds = list(zip(lower, upper))
        self._g = model.g(np.zeros(self.n_x)).tolist()  # constant (2.8d-e)
        self._lr = model.lr
        self._names: dict[str, str] = {}
        self._bodies: dict[int, tuple] = {}
        self._trig: dict[int, tuple] = {}
        self._fe: list[str] | None = None
        self._tags = 0
        self.bounded: list[str] = []

    def tag(self, r: int) -> str:
        """A name suffix unique to the calling condition's row r (conditions ask in order, once each)."""
        if r == 0:
            self._tags += 1
        return f"{self._tags}_{r}"

    def let(self, expr: str) -> str:
        """A variable holding ``expr`` (literals are folded in; the same text reuses its variable)."""
        if is_literal(expr) or expr.isidentifier():
            return expr
        if not compile(expr, "<fold>", "eval").co_names:  # literals only: the same float operations, now
            return repr(float(eval(expr, {"__builtins__": {}})))
        unit = _UNIT_FACTOR.match(expr)
        if unit:  # 1.0·y is y, bit for bit
            return unit.group(1)
        name = self._names.get(expr)
        if name is None:
            name = self._names[expr] = f"v{len(self._names)}"
            self.src.add(f"{name} = {expr}")
        return name

    def begin(self) -> None:
        src = self.src
        src.add(f"{', '.join(self.x)}, = x.tolist()")
        src.add(f"{', '.join(self.un)}, = u_nominal.tolist()")
        c = src.constant
        # the bounded nominal min(max(u, lo), hi) of every control (float_step's u_b, StepContext's u_fixed)
        self.bounded = [src.let(f"ub{j}", clipped(u, c(lo), c(hi))) for j, (u, (lo, hi)) in enumerate(zip(self.un, self._bounds))]

    def trig(self, o: int) -> tuple[str, str, str]:
        """(cos ψ, sin ψ, tan β) of the bicycle block at offset o."""
        if o not in self._trig:
            x = self.x
            self._trig[o] = (self.let(f"cos({x[o + 2]})"), self.let(f"sin({x[o + 2]})"), self.let(f"tan({x[o + 3]})"))
        return self._trig[o]

    def heading(self, o: int) -> tuple[str, str]:
        """e = (cos ψ − sin ψ tan β, sin ψ + cos ψ tan β) of the bicycle at offset o (ṗ = v·e, (2.8a-b))."""
        cp, sp, tb = self.trig(o)
        return self.let(f"{cp} - {sp} * {tb}"), self.let(f"{sp} + {cp} * {tb}")

    def drift(self) -> list[str]:
        """The effective drift f + g_fixed·u_fixed of StepContext.from_plan, entry by entry.

        f: ẋ = v(cos ψ − sin ψ tan β), ẏ = v(sin ψ + cos ψ tan β), ψ̇ = v tan β / l_r (2.8a–c), zero
        elsewhere. g_fixed·u_fixed is a BLAS product whose rows hold at most one 1.0 among zeros
        (g_ij ∈ {0, 1}): it is the one fixed control (or +0.0), so each entry is f_i + u_j or f_i + 0.0.
        """
        if self._fe is not None:
            return self._fe
        x = self.x
        f = ["0.0"] * self.n_x
        for o in range(0, self.n_x, 5):
            _, _, tb = self.trig(o)
            ex, ey = self.heading(o)
            v = x[o + 4]
            f[o] = self.let(f"{v} * {ex}")  # numpy's v * (c − s·tb): the same two roundings
            f[o + 1] = self.let(f"{v} * {ey}")
            f[o + 2] = self.let(f"{v} * {tb} / {self.src.constant(self._lr)}")
        if not self.fixed:
            self._fe = f
            return f
        fe = []
        for i in range(self.n_x):
            ones = [j for j in self.fixed if self._g[i][j] != 0.0]
            term = self.bounded[ones[0]] if ones else "0.0"
            fe.append(self.let(f"{f[i]} + {term}") if not (is_literal(f[i]) and is_literal(term)) else repr(float(f[i]) + float(term)))
        self._fe = fe
        return fe

    def g_free(self, i: int) -> list[str]:
        """Row i of g over the free controls, as literals."""
        return [repr(float(self._g[i][j])) for j in self.free]

    def body(self, o: int) -> tuple:
        """(p_x, p_y, ṗ_x, ṗ_y, p̈^f_x, p̈^f_y, p̈^g_x columns, p̈^g_y columns) of the bicycle at offset o,
        the operations of ``wrappers.cbf.pairs._bicycle_floats``."""
        if o in self._bodies:
            return self._bodies[o]
        x, fe, let = self.x, self.drift(), self.let
        cp, sp, _ = self.trig(o)
        v = x[o + 4]
        ex, ey = self.heading(o)
        vx, vy = let(f"{v} * {ex}"), let(f"{v} * {ey}")
        cb = let(f"cos({x[o + 3]})")
        vsec2 = let(f"{v} / ({cb} * {cb})")
        m00, m01, m02 = let(f"-{vy}"), let(f"-{vsec2} * {sp}"), ex
        m10, m11, m12 = vx, let(f"{vsec2} * {cp}"), ey
        fp, fb, fv = fe[o + 2], fe[o + 3], fe[o + 4]
        gp, gb, gv = self.g_free(o + 2), self.g_free(o + 3), self.g_free(o + 4)
        agx = [self.row_product((m00, m01, m02), column) for column in zip(gp, gb, gv)]
        agy = [self.row_product((m10, m11, m12), column) for column in zip(gp, gb, gv)]
        afx = self.row_product((m00, m01, m02), (fp, fb, fv))
        afy = self.row_product((m10, m11, m12), (fp, fb, fv))
        self._bodies[o] = out = (x[o], x[o + 1], vx, vy, afx, afy, agx, agy)
        return out

    def row_product(self, row: tuple[str, ...], column: tuple[str, ...]) -> str:
        """Σ row_i·column_i summed left to right, as ``_bicycle_floats`` does, one operation per
        variable: the columns of g share their partial sums (products by the literal zeros of g
        are kept, so the signs of zeros stay those of the original)."""
        acc = self.let(product(row[0], column[0]))
        for a, b in zip(row[1:], column[1:]):
            acc = self.let(f"{acc} + {self.let(product(a, b))}")
        return acc

    def pair(self, pair) -> PairSource:
        """ξ, ν, α^f, α^g of a PairDistance constraint (``PairGeometry.evaluate_floats``)."""
        bi, bj = self.body(pair.body_i.offset), self.body(pair.body_j.offset)
        d = [self.let(f"{a} - {b}") for a, b in zip(bi[:6], bj[:6])]
        agx = [self.let(f"{a} - {b}") for a, b in zip(bi[6], bj[6])]
        agy = [self.let(f"{a} - {b}") for a, b in zip(bi[7], bj[7])]
        return PairSource(*d, agx, agy)

    def speed_rows(self, cond) -> list[RowSource] | None:
        """The rows of a ZeroingCBF / SlackedCBF on constraints with one non-zero ∂h/∂x entry
        (``single_entry_lie_terms``): L_f h = d·f_i, L_g h = d·g_i, b = −(L_f h + gain·h)."""
        fe, let = self.drift(), self.let
        gain = self.src.constant(cond.alpha.gain)
        rows = []
        for c in cond._constraints:
            if getattr(c, "time_varying", False) or not publishes(c, "expression", "value", "grad"):
                return None
            value, grad, _ = c.expression(self.x, self.src)
            nonzero = [i for i, e in enumerate(grad) if e != "0.0"]
            if nonzero != [c.index]:
                return None
            i = c.index
            h, d = let(value), let(grad[i])
            lf = let(f"{d} * {fe[i]}")
            coefficients = [let(f"{d} * {gij}") if gij != "1.0" else d for gij in self.g_free(i)]
            rows.append(RowSource(coefficients, let(f"-({lf} + {gain} * {h})"), h))
        return rows


def _rows_of(gen: BicycleRowSource, cond) -> list[RowSource] | None:
    from wrappers.cbf.exponential import ExponentialCBF
    from wrappers.cbf.future_focused import CollisionCBF
    from wrappers.cbf.slacked import SlackedCBF
    from wrappers.cbf.zeroing import ZeroingCBF

    kind = type(cond)
    if kind in (CollisionCBF, ExponentialCBF):
        return cond.pair_rows_source(gen)
    if kind is SlackedCBF or (kind is ZeroingCBF and cond.parameters is None):
        from wrappers.cbf.class_k import Linear

        return gen.speed_rows(cond) if type(cond.alpha) is Linear else None
    return None


#: calls of a fused step before it compiles (or loads) its native kernel: a four-vehicle kernel takes
#: ≈ 15 s to compile and ≈ 0.5 s to load, which a filter run for a few trials (a test, a quick study:
#: ≈ 700 calls a trial) does not earn back; the CPython step answers them, with the same doubles
NATIVE_AFTER_CALLS = 5000


class FusedFloatStep:
    """``step(t, x, u_nominal) -> (u, info["safety"]) | QPSolution | None``: :class:`wrappers.float_step.FloatFilterStep`'s
    contract, generated for one layout (module docstring).

    ``source`` holds the generated CPython step (the reference), ``python_step`` its function. The
    step is the CPython step for the first :data:`NATIVE_AFTER_CALLS` calls, then (or at
    :meth:`go_native`) the native step of :class:`NativeRows` where numba compiles it: ``step`` is
    the current one and the owner's ``step`` (:meth:`attach`) follows it. ``native`` is None while
    the native step runs, else why not (not yet, numba missing or off, a construct it does not take).
    """

    def __init__(self, source: str, python_step, make_native, off: str | None) -> None:
        self.source = source
        self.python_step = python_step
        self.kernel: NativeRows | None = None
        #: builds the NativeRows (or says why not); None where native kernels were off at build
        self._make_native = make_native if off is None else None
        self.native: str | None = off or f"not yet: the native kernel is built after {NATIVE_AFTER_CALLS} calls"
        self._calls = 0
        self._owner = None
        self.step = self._counting if off is None else python_step

    def attach(self, owner) -> None:
        """Keep ``owner.step`` equal to :attr:`step` (the filter's float step calls it directly)."""
        self._owner = owner
        owner.step = self.step

    def go_native(self) -> bool:
        """Build the native step now (compiled, or loaded from the disk cache) and take it; False, with
        :attr:`native` saying why, where it cannot be built (the CPython step then stays)."""
        if self.kernel is None and self._make_native is not None:
            kernel = self._make_native()
            self._make_native = None
            if isinstance(kernel, str):
                self.native = kernel
            else:
                self.kernel, self.native = kernel, None
        self.step = self.python_step if self.kernel is None else self.kernel.step
        if self._owner is not None:
            self._owner.step = self.step
        return self.kernel is not None

    def _counting(self, t: float, x: np.ndarray, u_nominal: np.ndarray):
        """The CPython step, counting calls until the native kernel is due."""
        self._calls += 1
        if self._calls >= NATIVE_AFTER_CALLS:
            self.go_native()
        return self.python_step(t, x, u_nominal)

    @classmethod
    def build(
        cls, layout: "QPLayout", conditions: "tuple[Condition, ...]", solver: "DaqpSolver", auto: bool, record_timing: bool
    ) -> "FusedFloatStep | None":
        """The fused step, or None where the model is not a MultiBicycle, a condition has no source
        form, ``"auto"`` would take its closed form (≤ 1 row) or numpy's trigonometry is not libm's."""
        from safe_envs.dynamics.multi_bicycle import MultiBicycle

        if type(layout.spec.model) is not MultiBicycle or not numpy_trig_is_libm():
            return None
        src = SourceBuilder()
        gen = BicycleRowSource(src, layout)
        gen.begin()
        parts = []
        for cond in conditions:
            rows = _rows_of(gen, cond)
            if rows is None:
                return None
            parts.append(rows)
        k = sum(len(p) for p in parts)
        if auto and k <= 1:
            return None
        qp = _FusedQP.of(src, gen, layout, conditions, parts, solver)
        source = qp.python_source(record_timing)
        python_step = src.compile(source, "step", "<fused float filter step>")
        from safe_envs.native import native_unavailable

        return cls(source, python_step, lambda: NativeRows.build(qp, source, python_step, record_timing), native_unavailable())


@dataclass
class _FusedQP:
    """The QP of one fused step as source: the rows' entries, b and reported values, q and the checks,
    and the persistent arrays the step writes (shared by the CPython step and the native kernel)."""

    src: SourceBuilder
    gen: BicycleRowSource
    entries: list[list[str]]
    b_terms: list[str]
    values: list[str]
    q_free: list[str]
    finite_check: str
    scale_check: str
    variable_rows: list[bool]
    A_buffer: np.ndarray
    b_buffer: np.ndarray
    q_buffer: np.ndarray
    data: QPData
    labels: list[str]
    solver: "DaqpSolver"
    #: the box's infinite-bound pattern, fixed with the layout (DaqpSolver.solve_with_bound_pattern)
    infinite_bounds: bytes
    #: A, b, q and what the native kernels hand the report — the rows' values, their residuals, the
    #: bounded nominal controls, the intervention tolerance — as views of this one array, so a kernel
    #: call takes one array for all of them (NativeRows)
    workspace: np.ndarray
    native_out: np.ndarray

    @classmethod
    def of(cls, src, gen, layout, conditions, parts, solver) -> "_FusedQP":
        n, m = layout.n, layout.m
        c = src.constant
        entries, b_terms, values = [], [], []
        for cond, rows, off in zip(conditions, parts, layout.offsets):
            extras = len(cond.extra_variables())
            for r, row in enumerate(rows):
                coefficients = list(row.coefficients) + ["0.0"] * (n - m)
                if extras:  # SlackedCBF: its own slack s_r (A_z = I)
                    coefficients[off + r] = "1.0"
                entries.append(coefficients)
                b_terms.append(row.b)
                values.append(row.value)
        # q exactly as build_qp: −w_j·u_j (numpy's (−w)·u), then the extras' constants
        w_u = layout.w_u.tolist()
        q_free = [src.let(f"q{i}", f"{-w!r} * {gen.un[j]}") for i, (w, j) in enumerate(zip(w_u, gen.free))]
        q_all = q_free + [c(v) for v in layout.q_extra.tolist()]
        checked = [e for e in q_free + b_terms + [a for row in entries for a in row] if not is_literal(e)]
        q_limit = LINEAR_TERM_RATIO_LIMIT * max(max(abs(float(v)) for v in layout.P.diagonal().tolist()), 1e-300)
        # the QP's arrays persist and are rewritten in place (daqp re-reads every array it is handed
        # at each update, so the model may keep pointing at them); rows of literals are written once here
        k = len(b_terms)
        m_all = len(gen.un)
        workspace = np.zeros(k * n + k + len(q_all) + 2 * k + m_all + 1)
        A_buffer = workspace[: k * n].reshape(k, n)
        b_buffer = workspace[k * n : k * n + k]
        q_buffer = workspace[k * n + k : k * n + k + len(q_all)]
        q_buffer[:] = [float(v) if is_literal(v) else 0.0 for v in q_all]
        variable = [not all(is_literal(a) for a in row) for row in entries]
        for r in range(k):
            if not variable[r]:
                A_buffer[r] = [float(a) for a in entries[r]]
        return cls(
            src, gen, entries, b_terms, values, q_free,
            finite_check=f"isfinite({' + '.join(dict.fromkeys(checked))})",
            scale_check=f"max({', '.join(f'abs({q})' for q in q_all)}, 0.0) > {q_limit!r}",
            variable_rows=variable, A_buffer=A_buffer, b_buffer=b_buffer, q_buffer=q_buffer,
            data=QPData(layout.P, q_buffer, A_buffer, b_buffer, layout.lb, layout.ub),
            labels=diagnostic_labels([label for cond in conditions for label in cond._labels]),
            solver=solver, infinite_bounds=infinite_bound_pattern(layout.lb, layout.ub),
            workspace=workspace, native_out=workspace[k * n + k + len(q_all) :],
        )

    def python_source(self, record_timing: bool) -> str:
        """The CPython step: the rows (already in ``src``), the checks, the writes, the solve, the report."""
        src, n, k = self.src, self.A_buffer.shape[1], len(self.b_terms)
        src.add(f"if not {self.finite_check}:")
        src.add("    return None")
        src.add(f"if {self.scale_check}:")
        src.add("    return None")
        flat = src.bind("A_flat", self.A_buffer.reshape(-1))
        r = 0
        while r < k:  # each run of variable rows by one slice assignment
            if not self.variable_rows[r]:
                r += 1
                continue
            end = r
            while end < k and self.variable_rows[end]:
                end += 1
            src.add(f"{flat}[{r * n}:{end * n}] = ({', '.join(a for row in self.entries[r:end] for a in row)},)")
            r = end
        src.add(f"{src.bind('b_buffer', self.b_buffer)}[:] = ({', '.join(self.b_terms)},)")
        src.add(f"{src.bind('q_buffer', self.q_buffer)}[:{len(self.q_free)}] = ({', '.join(self.q_free)},)")
        bounded = self.gen.bounded
        src.add(f"scale = {self.scale_source(bounded)}")
        for line in self.report_lines(record_timing):
            src.add(line)
        return src.function("step(t, x, u_nominal)")

    @staticmethod
    def scale_source(bounded: list[str]) -> str:
        """The intervention test's tolerance (wrappers.diagnostics.intervened) over the bounded nominal."""
        return f"{INTERVENTION_TOLERANCE!r} * (1.0 + max({', '.join(f'abs({u})' for u in bounded)}))"

    def offset(self, part: str) -> int:
        """Where ``part`` (``"b"``, ``"q"``, ``"values"``, ``"residuals"``, ``"bounded"``, ``"scale"``) begins
        in :attr:`workspace` (A is its first k·n entries)."""
        k, n, m_all = len(self.b_terms), self.A_buffer.shape[1], len(self.gen.un)
        out = k * n + k + self.q_buffer.size
        return {"b": k * n, "q": k * n + k, "values": out, "residuals": out + k, "bounded": out + 2 * k, "scale": out + 2 * k + m_all}[part]

    def report_lines(self, record_timing: bool, post: str | None = None) -> list[str]:
        """The solve and everything after it: the CPython step's (``post`` None), with the rows' reported
        values, the bounded nominal controls and ``scale`` as variables; or the native
        step's, with a bound ``post(z, Az, workspace, u) -> intervened`` that writes the safe control
        into ``u`` and the residuals beside the values (:meth:`NativeRows.post_source`)."""
        src, gen, n = self.src, self.gen, self.A_buffer.shape[1]
        data = src.bind("QP", self.data)
        lines = []
        if record_timing:
            lines += [f"sol = {src.bind('solve_trusted', self.solver.solve_trusted)}({data})", f"if sol.status != {OPTIMAL!r}:", "    return sol", "z = sol.x"]
        else:
            # the backend call solve_trusted makes (the box's pattern of infinite bounds known), without
            # its timer; the solution object only for a failed solve, which the general path takes over
            solve = src.bind("solve_data", self.solver.solve_with_bound_pattern)
            lines += [
                f"z, status, message = {solve}({data}, {src.bind('infinite_bounds', self.infinite_bounds)})",
                f"if status != {OPTIMAL!r}:",
                f"    return {src.bind('QPSolution', QPSolution)}(None, status, {self.solver.name!r}, 0.0, message)",
            ]
        # A·z by the same BLAS dgemv call as the general path's A @ z (numpy's dot and matmul of a
        # C-contiguous matrix and a vector both make it), with less dispatch. Not a loop of our own:
        # OpenBLAS's dgemv sums in fused multiply-add lanes chosen by the CPU it runs on
        # (docs/intersection.md §"The native kernel (issue 17)")
        A = src.bind("A", self.A_buffer)
        k = len(self.b_terms)
        if post is None:
            lines.append(f"residual = ({A}.dot(z) - {src.bind('b_buffer', self.b_buffer)}).tolist()")
            values, residuals = self.values, [f"residual[{r}]" for r in range(k)]
            zs = [f"z{i}" for i in range(n)]
            lines.append(f"{', '.join(zs)}, = z.tolist()")
            u_safe = list(gen.bounded)
            for i, j in enumerate(gen.free):
                u_safe[j] = zs[i]
            lines.append(f"u = array(({', '.join(u_safe)},))")
            changed = " or ".join(f"abs({zs[i]} - {gen.bounded[j]}) > scale" for i, j in enumerate(gen.free))
        else:
            lines += [
                f"u = {src.bind('empty', np.empty)}({len(gen.un)})",
                f"changed = {post}(z, {A}.dot(z), {src.bind('workspace', self.workspace)}, u)",
                f"values = {src.bind('native_out', self.native_out)}.tolist()",
            ]
            values = [f"values[{r}]" for r in range(k)]
            residuals = [f"values[{k + r}]" for r in range(k)]
            changed = "changed"
        rows = ", ".join(
            f"{label!r}: {{'value': {v}, 'residual': {e}, 'slack': None}}" for label, v, e in zip(self.labels, values, residuals)
        )
        info = src.bind("safety_info", safety_info)
        timing = "sol.solve_time_s" if record_timing else "None"
        lines.append(f"return u, {info}(u_nominal.copy(), u.copy(), {changed}, {OPTIMAL!r}, None, {timing}, {{{rows}}})")
        return lines


#: math functions a native kernel may call; cos, sin and tan raise on ±inf in CPython (numba gives NaN)
_KERNEL_MATH = {"cos", "sin", "tan", "tanh"}
_RAISE_ON_INF = {"cos", "sin", "tan"}


class _ToMath(ast.NodeTransformer):
    """``cos(a)`` → ``math.cos(a)``: the generated step reads math's functions as globals."""

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id in _KERNEL_MATH and isinstance(node.ctx, ast.Load):
            return ast.copy_location(ast.Attribute(ast.Name("math", ast.Load()), node.id, ast.Load()), node)
        return node


class NativeRows:
    """The fused step with its rows, checks and array writes in a numba kernel (issue 17).

    The kernel ``rows(x, u_nominal, workspace) -> bool`` runs the CPython step's statements up to the
    solve (its source is derived from the CPython step's, statement by statement), then its checks,
    writes A, b and q in place and puts the rows' reported values, the bounded nominal controls and
    the intervention tolerance beside them (:attr:`_FusedQP.workspace`); after the solve (the CPython
    step's call) ``post`` writes the safe control, the residuals A z − b (A z from the same dgemv
    call) and makes the intervention test. They compute the same doubles (:mod:`safe_envs.native`);
    where CPython would raise or might differ ``rows`` returns False and the step is the CPython step's:

    * any input or local that is not finite (so ``cos(inf)``, which CPython refuses, never runs
      natively: every cos, sin and tan takes a variable, checked here), and the step's own checks
      (finite data, the scale of q), whose answer — None — is then the CPython step's;
    * a division by zero (numba raises ZeroDivisionError too, with another message), an input of
      another length, dtype or layout than the kernel's.
    """

    def __init__(self, kernel, post, step, source: str) -> None:
        self.kernel = kernel
        self.post = post
        self.step = step
        self.source = source

    @classmethod
    def build(cls, qp: _FusedQP, python_source: str, python_step, record_timing: bool) -> "NativeRows | str":
        """The native step, or why not (numba missing or off, a construct the kernel does not take)."""
        from safe_envs.native import compile_kernel

        source = cls.kernel_source(qp, python_source)
        if not source.startswith("def "):
            return source
        kernel = compile_kernel(source, "rows", "boolean(float64[:], float64[:], float64[::1])")
        if isinstance(kernel, str):
            return kernel
        post = compile_kernel(cls.post_source(qp), "post", "boolean(float64[:], float64[::1], float64[::1], float64[::1])")
        if isinstance(post, str):
            return post
        return cls(kernel, post, cls._wrapper(qp, kernel, post, python_step, record_timing), source)

    @staticmethod
    def post_source(qp: _FusedQP) -> str:
        """``post(z, az, w, u)``: the safe control (the bounded nominal, the free controls from z) into u,
        the residuals az − b beside the values (numpy's elementwise subtraction, the same IEEE operation)
        and the intervention test of the CPython step, on the doubles ``rows`` put in the workspace w."""
        gen, k = qp.gen, len(qp.b_terms)
        bounded, b, residuals = qp.offset("bounded"), qp.offset("b"), qp.offset("residuals")
        free = {j: i for i, j in enumerate(gen.free)}
        lines = [f"u[{j}] = z[{free[j]}]" if j in free else f"u[{j}] = w[{bounded + j}]" for j in range(len(gen.un))]
        lines += [f"w[{residuals + r}] = az[{r}] - w[{b + r}]" for r in range(k)]
        lines.append(f"scale = w[{qp.offset('scale')}]")
        lines.append("return " + " or ".join(f"abs(z[{i}] - w[{bounded + j}]) > scale" for i, j in enumerate(gen.free)))
        return "def post(z, az, w, u):\n" + "\n".join("    " + line for line in lines) + "\n"

    @staticmethod
    def kernel_source(qp: _FusedQP, python_source: str) -> str:
        """The kernel's source, or why the CPython step's statements cannot be one."""
        gen, n = qp.gen, qp.A_buffer.shape[1]
        fn = ast.parse(python_source).body[0]
        first_check = next(i for i, node in enumerate(fn.body) if isinstance(node, ast.If))
        unpacked = [ast.unparse(node.value) for node in fn.body[:2]]
        if unpacked != ["x.tolist()", "u_nominal.tolist()"]:
            return f"the rows do not begin with the unpackings of x and u_nominal ({unpacked})"
        statements = fn.body[2:first_check]
        names = [f"{v} = {array}[{i}]" for array, variables in (("x", gen.x), ("u_nominal", gen.un)) for i, v in enumerate(variables)]
        local = list(gen.x) + list(gen.un)
        body = []
        for node in statements:
            if not (isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name)):
                return f"the rows hold a statement the kernel does not take: {ast.unparse(node)[:80]}"
            for call in (c for c in ast.walk(node.value) if isinstance(c, ast.Call)):
                called = call.func.id if isinstance(call.func, ast.Name) else None
                if called not in _KERNEL_MATH | {"abs", "min", "max"}:
                    return f"the rows call {ast.unparse(call.func)}, which the kernel does not take"
                if called in _RAISE_ON_INF and not all(isinstance(a, ast.Name) for a in call.args):
                    return f"{ast.unparse(call)} is not of a checked variable"
            if any(isinstance(op, ast.Pow) for op in ast.walk(node.value)):
                return "the rows raise to a power (CPython raises on its overflow)"
            if node.targets[0].id in local:  # each local assigned once, so the check below sees every value
                return f"the rows assign {node.targets[0].id} twice"
            local.append(node.targets[0].id)
            body.append(ast.unparse(_ToMath().visit(node)))
        # every local at once, in partial sums of 8: a sum of finite doubles is finite unless it
        # overflows, which only sends the step to CPython (that answers it, bit for bit)
        groups = [" + ".join(local[i : i + 8]) for i in range(0, len(local), 8)]
        writes = []
        for r, row in enumerate(qp.entries):
            if qp.variable_rows[r]:
                writes += [f"w[{r * n + c}] = {a}" for c, a in enumerate(row)]
        writes += [f"w[{qp.offset('b') + r}] = {e}" for r, e in enumerate(qp.b_terms)]
        writes += [f"w[{qp.offset('q') + i}] = {e}" for i, e in enumerate(qp.q_free)]
        writes += [f"w[{qp.offset('values') + r}] = {e}" for r, e in enumerate(qp.values)]
        writes += [f"w[{qp.offset('bounded') + j}] = {e}" for j, e in enumerate(gen.bounded)]
        writes.append(f"w[{qp.offset('scale')}] = {_FusedQP.scale_source(gen.bounded)}")
        lines = (
            names + body
            + [f"if not isfinite(({') + ('.join(groups)})):", "    return False"]
            + [f"if not {qp.finite_check}:", "    return False", f"if {qp.scale_check}:", "    return False"]
            + writes + ["return True"]
        )
        return "def rows(x, u_nominal, w):\n" + "\n".join("    " + line for line in lines) + "\n"

    @staticmethod
    def _wrapper(qp: _FusedQP, kernel, post, python_step, record_timing: bool):
        """The native step: the kernel, then the CPython step's solve and report (or the CPython step)."""
        src, gen = qp.src, qp.gen
        python = src.bind("python_step", python_step)
        lines = [
            f"if len(x) != {len(gen.x)} or len(u_nominal) != {len(gen.un)}:",
            f"    return {python}(t, x, u_nominal)",
            "try:",
            f"    ready = {src.bind('rows_kernel', kernel)}(x, u_nominal, {src.bind('workspace', qp.workspace)})",
            "except (ZeroDivisionError, TypeError):",  # CPython's own error (or a layout the kernel does not take)
            f"    return {python}(t, x, u_nominal)",
            "if not ready:",
            f"    return {python}(t, x, u_nominal)",
        ] + qp.report_lines(record_timing, src.bind("post_kernel", post))
        source = "def native_step(t, x, u_nominal):\n" + "\n".join("    " + line for line in lines) + "\n"
        return src.compile(source, "native_step", "<native fused float filter step>")


__all__ = ["NATIVE_AFTER_CALLS", "BicycleRowSource", "FusedFloatStep", "NativeRows", "PairSource", "RowSource", "numpy_trig_is_libm"]

"""The SafetyFilter's compiled step: one fused Python function per filter, no numpy on the hot path.

A numpy call on a tiny array costs 0.3–1 µs, and a generic Python loop over rows and coordinates
about as much per element, while a whole CBF row is a few dozen multiplications (docs/sources.md §Q1,
§6). So when every condition states its rows in the declarative :class:`~wrappers.cbf.base.LieRow`
form and the solver is ``"auto"``, ``"closed-form"`` or ``"daqp"``, the filter generates the source
of one function for its exact dimensions and compiles it once. Per step that function

1. evaluates the known model f, g (and Δ(x) if a row needs it) and each distinct φ on floats:
   inlined from their ``expressions``/``expression`` source where they publish one (see
   :mod:`safe_envs.expressions`), else through their float ``evaluate``;
2. forms every row with the Lie derivatives, the parameter term and κ(φ) written out term by term
   (the treatment's own :meth:`~wrappers.cbf.uncertainty.ParameterTreatment.expression`);
3. solves the QP: the exact closed form on floats for at most one row (what ``"auto"`` and
   ``"closed-form"`` choose, :func:`~wrappers.qp.closed_form.solve_one_row_box`), otherwise one
   persistent DAQP workspace whose arrays are rewritten in place (only q, A and the row bounds
   change, the box and P are fixed, so its warm start is always valid), driven through DAQP's C API
   (:mod:`wrappers.qp.daqp_native`: ``daqp.Model``'s calls, bit for bit, without its Python layer)
   where that path is available and the settings are daqp's defaults, else a ``daqp.Model``;
4. returns the safe control and the same ``info["safety"]`` the general path reports.

Only a certified optimum is returned. Non-finite data returns None: the filter's general path then
builds and solves the QP with numpy from scratch. A QP that was built but not certified (infeasible,
a solver failure) returns an :class:`UncertifiedStep` with that QP (the rows already computed) and,
from DAQP, the solve's status: the general path takes both instead of rebuilding and re-solving, and
applies the configured fallback, so both paths share one fallback implementation (the closed form,
stateless and a few float operations, is re-run there on the handed rows for its status). The
general path is the reference; the test suite checks the two agree. ``source`` holds the generated
code.

**Native kernels.** CPython spends 50–100 ns on each float operation, so a step of many rows (the
highway's ten collision rows: ≈ 1250 operations) is dominated by that arithmetic, and ``daqp.Model``
spends ≈ 5 µs of Python around a ≈ 1–2 µs solve. A DAQP step whose rows call no Python object on a
value they compute then also gets a :class:`NativeStep` (:meth:`CompiledFilterStep.use_native`): its
CPython source, unchanged, is compiled by numba (:func:`safe_envs.native.compile_kernel`, which keeps
CPython's doubles). Where the step solves through DAQP's C API, one kernel call runs the rows, the
solve (on the same workspace) and the outcome (residuals, u_safe, the intervention flag), so it pays
at any size; with a ``daqp.Model`` a rows kernel and a post-solve kernel run around the solve in
Python, which pays only from :data:`NATIVE_MIN_OPERATIONS` float operations on. ``info["safety"]`` and
the :class:`UncertifiedStep` hand-over stay in Python, as do calls of bound objects on the step's own
arguments (the sensed traffic, an estimator's per-step floats, the RA-CBF's level table), which run
first and are handed to the kernel: packed into its work array, or, from an object that offers the
same floats as an array (:data:`ARRAY_INPUT`), read by the kernel in place. ``SAFE_ENVS_NATIVE=0``,
numba missing, the closed form or a call on a computed value keep the CPython step
(``native_reason`` says why). The CPython step stays the reference (``python_step``):
tests/test_compiled_native.py checks the native step returns the same bytes, and the C path's solve
``daqp.Model``'s.
"""

from __future__ import annotations

import ast
import math
import struct
from dataclasses import dataclass
from time import perf_counter
from typing import TYPE_CHECKING

import daqp
import numpy as np

from safe_envs.expressions import SourceBuilder, clipped, is_literal, linear_combination, negate, publishes, shared, total
from safe_envs.native import compile_kernel
from wrappers.cbf.base import ConditionRows, LieRow, diagnostic_labels
from wrappers.diagnostics import INTERVENTION_TOLERANCE, safety_info
from wrappers.qp import daqp_native
from wrappers.qp.closed_form import solve_one_row_box
from wrappers.qp.daqp_backend import DaqpSolver, daqp_failure
from wrappers.qp.problem import ERROR, ProblemRejected, QPSolution, as_arrays, check_scale, check_values

if TYPE_CHECKING:
    from wrappers.cbf.base import Condition
    from wrappers.layout import QPLayout

COMPILED_SOLVERS = ("auto", "closed-form", "daqp")
"""Solver names the compiled step reproduces exactly; with any other solver the filter stays general."""

_DAQP_OPTIMAL = 1

MAX_PRODUCTS = 2000
"""Largest number of float products a generated step may hold. Rows over a model and constraints that
publish no expressions are dense (every ∂h/∂xᵢ·g_ij written out): for the warehouse's 45 states,
6 inputs and 27 rows that is 8827 products (counted on 2026-12-17; this text said 7777 before), and
CPython's float arithmetic is then slower than the general path's numpy matmuls
(benchmarks/filter_step.py measured the compiled step at 13× the general path there). Above this
count the filter keeps the general path. The native kernel (:class:`NativeStep`) does not change
that: with the limit lifted, the warehouse's kernel (15111 operations) took 133.5 s of CPU to
compile and its step ran 1050 µs against the general path's 1018 µs (interleaved, load ≈ 2.5: its
model and 27 constraints publish no expressions, so their float evaluates through the array
methods stay Python calls)."""


def _variable(src: SourceBuilder, name: str, expr: str) -> str:
    """``expr`` itself when it already names a variable of the step (no copy per step: each costs a
    store and a load), else ``src.let(name, expr)``."""
    return expr if expr.isidentifier() else src.let(name, expr)


def _safety_info_source(src: SourceBuilder, *args: str) -> str:
    """``safety_info(*args)`` as source: the dict literal it builds (one call less per step), its keys
    read from :func:`~wrappers.diagnostics.safety_info` itself (called once on placeholders, so that
    function stays the one definition of ``info["safety"]``), or the call if it does more than place
    its arguments."""
    placeholders = [f"<argument {i}>" for i in range(len(args))]
    template = safety_info(*placeholders)
    values = list(template.values())
    if not (all(type(v) is str for v in values) and sorted(values) == sorted(placeholders)):
        return f"{src.bind('safety_info', safety_info)}({', '.join(args)})"
    return "{" + ", ".join(f"{key!r}: {args[placeholders.index(value)]}" for key, value in template.items()) + "}"


def _outcome(src: SourceBuilder, ub: list[str], free: list[int], zs: list[str], entries, b_terms) -> tuple[list[str], str, list[str]]:
    """What a certified step reports, as source on the minimizer ``zs``: (u_safe entry by entry, the
    intervention flag, each row's residual a·z − b). The intervention scale's lines go into ``src``."""
    u_safe = list(ub)
    for i, j in enumerate(free):
        u_safe[j] = zs[i]
    # the general path's 1e-6·(1 + max|u_b|): the bounded nominal values are finite here (checked
    # before the solve), so their absolute values are ≥ +0.0 and the max is a chain of branches (no
    # builtin call)
    largest = src.let("au0", f"abs({ub[0]})")
    for j, u in enumerate(ub[1:], 1):
        a = src.let(f"au{j}", f"abs({u})")
        largest = src.let(f"aumax{j}", f"({a} if {a} > {largest} else {largest})")
    src.add(f"scale = {INTERVENTION_TOLERANCE!r} * (1.0 + {largest})")
    changed = " or ".join(f"abs({zs[i]} - {ub[j]}) > scale" for i, j in enumerate(free))
    residuals = [f"{linear_combination(coefficients, zs)} - {b}" for coefficients, b in zip(entries, b_terms)]
    return u_safe, changed, residuals


@dataclass(frozen=True)
class RowSection:
    """The generated step's rows as source, for the native kernels (:class:`NativeStep`): each row's
    reported value, bound b (the certified step's sum) and handed bound (the general path's grouping),
    coefficients over the n decision variables; the bounded nominal controls, the free controls'
    indices, the DAQP buffer's written block and the terms whose sum the finiteness check tests."""

    values: list[str]
    b_terms: list[str]
    handed_b: list[str]
    entries: list[list[str]]
    ub: list[str]
    free: list[int]
    block: list[str]
    checked: list[str]


@dataclass(frozen=True)
class UncertifiedStep:
    """A QP the compiled step built but could not certify: the general path's (P, q, A, b, lb, ub) and
    per-condition rows, equal to what its ``build_qp`` would build, and the solve's outcome (a
    non-optimal :class:`~wrappers.qp.problem.QPSolution`), or None when the general path's solver is to
    decide it (the closed form)."""

    qp: tuple
    parts: list[ConditionRows]
    solution: QPSolution | None


class CompiledFilterStep:
    """``step(t, x, u_nominal) -> (u, info["safety"]) | UncertifiedStep | None`` for one QP layout
    (module docstring)."""

    def __init__(
        self,
        layout: "QPLayout",
        rows: list[tuple[int, LieRow]],
        solver: str,
        solver_options: dict | None,
        record_timing: bool,
        row_counts: list[int] | None = None,
    ) -> None:
        self._n, k = layout.n, len(rows)
        self._layout = layout
        #: rows per condition (for the parts of an UncertifiedStep); None: one condition
        self._row_counts = [k] if row_counts is None else list(row_counts)
        self._labels = tuple(row.label for _, row in rows)
        self._failure: tuple[str, str] = (ERROR, "")
        self._P = layout.P
        # daqp's data, as views of one buffer laid out [blower (box, rows) | A | q (free controls, extras)]:
        # the entries a step writes — the row bounds, A, the free controls' q — are then one contiguous
        # block, which the generated step fills with one struct.pack_into (a numpy item assignment costs
        # more than the row's arithmetic); the box bounds and the extras' q are set here once
        n = self._n
        self._data = np.zeros(n + k + k * n + n)
        self._blower = self._data[: n + k]
        self._A = self._data[n + k : n + k + k * n].reshape(k, n)
        self._q = self._data[n + k + k * n :]
        self._blower[:n] = layout.lb
        self._q[layout.m :] = layout.q_extra
        self._bupper = np.concatenate([layout.ub, np.full(k, np.inf)])
        self._daqp_settings = dict(solver_options or {})
        self._daqp_model: daqp.Model | None = None
        #: whether the generated step solves with the DAQP model (else the closed form)
        self._daqp = False
        self._record_timing = record_timing
        src = SourceBuilder()
        self.source = self._generate(src, layout, rows, closed_form=k == 0 or (k == 1 and solver != "daqp"))
        #: the DAQP workspace driven through DAQP's C API (:mod:`wrappers.qp.daqp_native`), which every
        #: solve of this step goes through, or None: a ``daqp.Model``
        self._c_state: daqp_native.DaqpState | None = None
        #: None when the step solves through DAQP's C API, else why it keeps a ``daqp.Model``
        self.c_path: str | None = self._use_c_path()
        #: the generated CPython step: the reference, and what ``step`` is without a native kernel
        self.python_step = src.compile(self.source, "step", "<compiled safety-filter step>")
        self._namespace = src.namespace
        self.step = self.python_step
        #: the native form of the step (:class:`NativeStep`) when ``step`` runs it, else None
        self.native: NativeStep | None = None
        #: why ``step`` is the CPython step (None when it is the native one)
        self.native_reason: str | None = "not tried (see use_native)"

    def use_native(self, native: bool | None = None) -> None:
        """Run the step's arithmetic as a native kernel (:class:`NativeStep`) when it has one and it
        pays: ``native=None`` takes the one-call kernel (a step on DAQP's C API) at any size and the
        two-call kernels from :data:`NATIVE_MIN_OPERATIONS` on, True uses a kernel whenever there is
        one, False never. Without one ``step`` stays the CPython step and ``native_reason`` says why."""
        self.native, self.step = None, self.python_step
        if native is False:
            self.native_reason = "turned off (native=False)"
            return
        if self.section is None:
            self.native_reason = "closed form: it solves on Python floats" if self._n else "no decision variables"
            return
        built = NativeStep.build_or_reason(self, self.source, self._namespace, self.section, force=native is True)
        if isinstance(built, str):
            self.native_reason = built
            return
        self.native, self.step, self.native_reason = built, built.step, None

    def _use_c_path(self) -> str | None:
        """Set up :attr:`_c_state` on the step's persistent arrays where DAQP's C path may run (a DAQP
        step with daqp's default settings, :func:`wrappers.qp.daqp_native.unavailable`); else why not."""
        if not self._daqp:
            return "no DAQP solve"
        if self._daqp_settings:
            return "non-default daqp settings (the C path runs daqp's defaults only)"
        off = daqp_native.unavailable()
        if off is not None:
            return off
        self._P = np.ascontiguousarray(self._P, dtype=np.float64)
        self._c_state = daqp_native.DaqpState(self._n, len(self._labels))
        self._c_state.bind(self._P, self._q, self._A, self._bupper, self._blower)
        return None

    def reset(self) -> None:
        """Drop the persistent DAQP model (its warm start), so a reset episode repeats bit for bit."""
        self._daqp_model = None
        if self._c_state is not None:
            self._c_state.release()

    @classmethod
    def build_or_reason(
        cls,
        layout: "QPLayout",
        conditions: "tuple[Condition, ...]",
        solver: str,
        solver_options: dict | None,
        record_timing: bool,
        native: bool | None = None,
    ) -> "CompiledFilterStep | str":
        """The compiled step of ``conditions`` on ``layout``, or why the filter keeps the general path (a
        condition, treatment or the solver without a compiled form). ``native``: see :meth:`use_native`."""
        rows = cls.compilable_rows(layout, conditions, solver)
        if isinstance(rows, str):
            return rows
        compiled = cls(layout, rows, solver, solver_options, record_timing, [len(cond.lie_rows()) for cond in conditions])
        products = compiled.source.count(" * ")
        if products > MAX_PRODUCTS:
            return f"dense rows: {products} float products > {MAX_PRODUCTS} (numpy is faster)"
        compiled.use_native(native)
        return compiled

    @staticmethod
    def compilable_rows(layout: "QPLayout", conditions: "tuple[Condition, ...]", solver: str) -> list[tuple[int, LieRow]] | str:
        """The (offset, LieRow) pairs to compile, or why the filter keeps the general path."""
        if solver not in COMPILED_SOLVERS:
            return f"solver {solver!r} (compiled: {', '.join(COMPILED_SOLVERS)})"
        rows = []
        for cond, offset in zip(conditions, layout.offsets):
            lie = cond.lie_rows() if publishes(cond, "lie_rows", "rows") else None
            if lie is None:
                return f"{type(cond).__name__} has no LieRow form"
            rows.extend((offset, row) for row in lie)
        for _, row in rows:
            params = row.parameters
            if params is not None and (
                not publishes(params, "expression", "term", "terms") or params.expression(["c"], True, SourceBuilder()) is None
            ):
                return f"parameter treatment {type(params).__name__} has no expression"
        if solver == "closed-form" and len(rows) > 1:
            return "closed-form solver on several rows"  # the general path raises ClosedFormNotApplicable, as it should
        return rows

    # ------------------------------------------------------------------ code generation
    def _generate(self, src: SourceBuilder, layout: "QPLayout", rows: list[tuple[int, LieRow]], closed_form: bool) -> str:
        spec = layout.spec
        model = spec.model
        nx, m_all, n = model.state_dim, model.control_dim, layout.n
        free = list(range(m_all)) if layout.free is None else layout.free.tolist()
        fixed = [] if layout.fixed is None else layout.fixed.tolist()
        lower, upper = spec.input_bounds.lower.tolist(), spec.input_bounds.upper.tolist()
        c = src.constant

        xs = [f"x{i}" for i in range(nx)]
        src.add(f"{', '.join(xs)}, = xs = x.tolist()")
        un = [f"un{j}" for j in range(m_all)]
        src.add(f"{', '.join(un)}, = u_nominal.tolist()")
        ub = [
            src.let(f"ub{j}", clipped(un[j], c(lo), c(hi)))
            for j, (lo, hi) in enumerate(zip(lower, upper))
        ]
        f, g = self._model_terms(src, model, xs)
        if fixed:  # fixed controls take their bounded nominal values and move into the drift
            f = [src.let(f"fe{i}", total(f[i], linear_combination([g[i][j] for j in fixed], [ub[j] for j in fixed]))) for i in range(nx)]
        g_free = [[g[i][j] for i in range(nx)] for j in free]  # columns over the decided controls
        if any(row.parameters is not None for _, row in rows):
            D = self._regressor_terms(src, model, xs)
            D_columns = [[D[i][k] for i in range(nx)] for k in range(model.param_dim)]

        evaluated: dict[int, tuple[str, list[str], str]] = {}
        entries, b_terms, values, handed_b = [], [], [], []
        for r, (offset, row) in enumerate(rows):
            if id(row.function) not in evaluated:
                evaluated[id(row.function)] = self._function_terms(src, row.function, xs, len(evaluated))
            v, grad, dt = evaluated[id(row.function)]
            shift = None if row.shift is None else self._shift_terms(src, row.shift)
            # φ − s(t): the value moves by s, ∂φ/∂t by −ṡ; a shift that is the literal +0.0 (an error
            # bound fixed at η ≡ 0) is left out, since φ − (+0.0) and ∂φ/∂t + (−0.0) equal φ and
            # ∂φ/∂t bit for bit (IEEE 754, for every float including ±0.0 and NaN)
            if shift is not None and shift != ("0.0", "0.0"):
                s, s_dot = shift
                v = src.let(f"h{r}", f"{v} - {s}")
                dt = total(dt, f"-{s_dot}")
            drift = [linear_combination(grad, f), dt]
            if row.parameters is not None:
                # rows of functions sharing a gradient entry (ellipses with one centre coordinate) form
                # the same c·Δ text: one variable per distinct text (the same double, computed once)
                cs = [shared(src, ("parameter-row", e), e) for e in (linear_combination(grad, col) for col in D_columns)]
                drift.append(row.parameters.expression(cs, row.sign > 0, src))
            if row.term is not None:
                inline = row.term.expression(xs, grad, src) if publishes(row.term, "expression", "__call__") else None
                # an inlined term joins the row's sum as written (its own association), a call as one value
                drift.append(inline or src.let(f"e{r}", f"{src.bind(f'term_{r}', row.term)}(t, x, [{', '.join(grad)}])"))
            kappa = None
            if row.kappa is not None:
                inline = row.kappa.expression(v, src) if publishes(row.kappa, "expression", "__call__") else None
                kappa = inline or f"{src.bind(f'kappa_{r}', row.kappa)}({v})"
            p = src.let(f"p{r}", total(*drift, *([kappa] if kappa else [])))
            coefficients = ["0.0"] * n
            for j, col in enumerate(g_free):
                lg = linear_combination(grad, col)
                coefficients[j] = _variable(src, f"a{r}_{j}", lg if row.sign > 0 else negate(lg))
            for index, coefficient in row.z_coefficients:
                coefficients[offset + index] = v if coefficient is None else c(coefficient)
            entries.append(coefficients)
            b_terms.append(src.let(f"b{r}", negate(p) if row.sign > 0 else p))
            # the bound as the general path's rows form it, −(drift + κ) with κ one value (b = drift + κ
            # for a Lyapunov row): what an uncertified step hands over; the certified step sums κ's
            # terms into the drift one by one, which can differ in the last bit
            grouped = f"({total(*drift)}) + ({kappa})" if kappa else None
            handed_b.append(b_terms[-1] if grouped is None else (f"-({grouped})" if row.sign > 0 else grouped))
            if row.reported is not None:
                inline = row.reported.expression(v, src) if publishes(row.reported, "expression", "__call__") else None
                v = src.let(f"r{r}", inline or f"{src.bind(f'reported_{r}', row.reported)}({v})")
            values.append(v)

        x_u = [un[j] for j in free] + [c(v.target) for ex in layout.extras for v in ex]
        checked = [e for e in b_terms + [a for row in entries for a in row] + x_u if not is_literal(e)]
        if checked:
            src.add(f"if not isfinite({' + '.join(dict.fromkeys(checked))}):")
            src.add("    return None")
        src.add("start = perf_counter()")
        # what an uncertified solve hands to the general path: the row values, coefficients and bounds
        row_values = "".join(f"{v}, " for v in values)
        coefficients = "".join("(" + ", ".join(e) + ",), " for e in entries)
        bounds = "".join(f"{b}, " for b in handed_b)
        handed = f"u_nominal, ({row_values}), ({coefficients}), ({bounds})"
        self._emit_solve(src, layout, entries, b_terms, x_u, closed_form, f"{src.bind('uncertified', self._uncertified)}({handed}, start)")
        #: the rows as source for a native kernel (None for the closed form, which solves on Python floats)
        self.section = (
            RowSection(values, b_terms, handed_b, entries, ub, free, self._data_block(layout, entries, b_terms, x_u), list(dict.fromkeys(checked)))
            if self._daqp
            else None
        )
        src.add("solve_time = perf_counter() - start")
        zs = [f"z{i}" for i in range(n)]
        src.add(f"{', '.join(zs)}, = z")

        u_safe, changed, residuals = _outcome(src, ub, free, zs, entries, b_terms)
        labels = diagnostic_labels(row.label for _, row in rows)
        conditions = [f"{label!r}: {{'value': {v}, 'residual': {res}, 'slack': None}}" for label, v, res in zip(labels, values, residuals)]
        src.add(f"u = array(({', '.join(u_safe)},))")
        timing = "solve_time" if self._record_timing else "None"
        info = _safety_info_source(src, "u_nominal.copy()", "u.copy()", changed, "'optimal'", "None", timing, f"{{{', '.join(conditions)}}}")
        src.add(f"return u, {info}")
        return src.function("step(t, x, u_nominal)")

    @staticmethod
    def _model_terms(src: SourceBuilder, model, xs: list[str]) -> tuple[list[str], list[list[str]]]:
        """f and g as source: the model's own expressions (folded), or a call to its float evaluate."""
        terms = model.expressions(xs, src) if publishes(model, "expressions", "f", "g") else None
        nx, m = model.state_dim, model.control_dim
        if terms is None:
            f = [f"f{i}" for i in range(nx)]
            g = [[f"g{i}_{j}" for j in range(m)] for i in range(nx)]
            g_rows = ", ".join(f"({', '.join(row)},)" for row in g)
            src.add(f"({', '.join(f)},), ({g_rows},) = {src.bind('model_evaluate', model.evaluate)}(xs)")
            return f, g
        f_expr, g_expr = terms
        f = [_variable(src, f"f{i}", e) for i, e in enumerate(f_expr)]
        g = [[_variable(src, f"g{i}_{j}", e) for j, e in enumerate(row)] for i, row in enumerate(g_expr)]
        return f, g

    @staticmethod
    def _shift_terms(src: SourceBuilder, shift) -> tuple[str, str]:
        """(s(t), ṡ(t)) of a row's shift as variables: inlined from its ``expression`` where it publishes
        one, else one call per step; either way shared by every row with the same shift."""
        inline = shift.expression(src) if publishes(shift, "expression", "__call__") else None
        if inline is None:
            call = src.once(("shift", id(shift)), f"{src.bind('shift', shift)}(t)")
            return f"{call}[0]", f"{call}[1]"
        return tuple(e if e.isidentifier() or is_literal(e) else src.once((key, id(shift)), e) for key, e in zip(("shift-value", "shift-rate"), inline))

    @staticmethod
    def _regressor_terms(src: SourceBuilder, model, xs: list[str]) -> list[list[str]]:
        """Δ(x) as source, like :meth:`_model_terms`."""
        terms = model.regressor_expressions(xs, src) if publishes(model, "regressor_expressions", "regressor") else None
        if terms is None:
            D = [[f"D{i}_{k}" for k in range(model.param_dim)] for i in range(model.state_dim)]
            D_rows = ", ".join(f"({', '.join(row)},)" for row in D)
            src.add(f"({D_rows},) = {src.bind('model_regressor', model.evaluate_regressor)}(xs)")
            return D
        return [[_variable(src, f"D{i}_{k}", e) for k, e in enumerate(row)] for i, row in enumerate(terms)]

    @staticmethod
    def _function_terms(src: SourceBuilder, fn, xs: list[str], e: int) -> tuple[str, list[str], str]:
        """(φ, ∂φ/∂x, ∂φ/∂t) as source: the function's own expressions (folded), or a call to evaluate."""
        terms = fn.expression(xs, src) if publishes(fn, "expression", "value", "grad", "time_derivative") else None
        if terms is None:
            grad = [f"d{e}_{i}" for i in range(len(xs))]
            src.add(f"v{e}, ({', '.join(grad)},), dt{e} = {src.bind(f'evaluate_{e}', fn.evaluate)}(t, xs)")
            return f"v{e}", grad, f"dt{e}"
        value, grad, dt = terms
        return (
            _variable(src, f"v{e}", value),
            [_variable(src, f"d{e}_{i}", expr) for i, expr in enumerate(grad)],
            _variable(src, f"dt{e}", dt),
        )

    def _emit_solve(self, src: SourceBuilder, layout: "QPLayout", entries, b_terms, x_u, closed_form: bool, failed: str) -> None:
        """Code that leaves the QP's minimizer in ``z`` (a list) or returns ``failed`` (an UncertifiedStep)."""
        c = src.constant
        lb, ub = layout.lb.tolist(), layout.ub.tolist()
        if closed_form and entries:
            d, lo, hi = src.bind("D", np.diag(layout.P).tolist()), src.bind("LB", lb), src.bind("UB", ub)
            solve = src.bind("solve_one_row_box", solve_one_row_box)
            src.add(f"z = {solve}({d}, [{', '.join(x_u)}], [{', '.join(entries[0])}], {b_terms[0]}, {lo}, {hi})")
            src.add("if z is None:")
            src.add(f"    return {failed}")
            return
        if closed_form:  # no rows: the minimizer is the clipped nominal point
            src.add(f"z = [{', '.join(clipped(v, c(lo), c(hi)) for v, lo, hi in zip(x_u, lb, ub))}]")
            return
        block = self._data_block(layout, entries, b_terms, x_u)
        pack = src.bind("pack_data", struct.Struct(f"{len(block)}d").pack_into)
        src.add(f"{pack}({src.bind('data', self._data)}, {self._n * 8}, {', '.join(block)})")
        src.add(f"z = {src.bind('solve_daqp', self._solve_daqp)}()")
        src.add("if z is None:")
        src.add(f"    return {failed}")
        self._daqp = True

    @staticmethod
    def _data_block(layout: "QPLayout", entries, b_terms, x_u) -> list[str]:
        """The entries of the DAQP buffer a step writes (see __init__), as source: the row bounds, A row
        by row, the free controls' q = −w·u_nom (for w = 1 exactly −u_nom: a product with −1.0 only
        flips the sign)."""
        q_free = [f"-{v}" if w == 1.0 else f"{-w!r} * {v}" for w, v in zip(np.diag(layout.P)[: layout.m].tolist(), x_u)]
        return [*b_terms, *(a for row in entries for a in row), *q_free]

    def _solve_daqp(self) -> list[float] | None:
        """:meth:`_solve_daqp_array` as Python floats (what the CPython step unpacks)."""
        z = self._solve_daqp_array()
        return None if z is None else z.tolist()

    def _solve_daqp_array(self) -> np.ndarray | None:
        """One solve of the persistent workspace on the rewritten arrays: the minimizer (DAQP's fresh
        array from a ``daqp.Model``; the C workspace's x, which the next solve overwrites), or None
        unless certified optimal (then ``_failure`` holds the status and message
        :class:`~wrappers.qp.daqp_backend.DaqpSolver` reports for the same outcome). The C path makes
        ``daqp.Model``'s calls (``setup`` once, then ``update(f=, A=, blower=)``), so both give the same x."""
        state = self._c_state
        if state is not None:  # a failed setup, update or solve releases the workspace itself
            flag, exitflag, fval = state.solve_persistent()
            return state.x if self._certified(int(flag), int(exitflag), fval) else None
        model = self._daqp_model
        if model is None:
            model = daqp.Model()
            if self._daqp_settings:
                model.settings = self._daqp_settings
            flag, _ = model.setup(self._P, self._q, self._A, self._bupper, self._blower)
        else:
            flag = model.update(f=self._q, A=self._A, blower=self._blower)
        self._daqp_model = None  # kept below only after a certified solve: a failed one's working set is no warm start
        if flag < 0:
            self._certified(flag, 0, 0.0)
            return None
        z, fval, exitflag, _ = model.solve()
        if not self._certified(flag, exitflag, fval):
            return None
        self._daqp_model = model
        return z

    def _certified(self, flag: int, exitflag: int, fval: float) -> bool:
        """Whether a setup/update flag, exit flag and objective certify an optimum; if not, ``_failure``
        takes the status and message :class:`~wrappers.qp.daqp_backend.DaqpSolver` reports for them
        (:func:`~wrappers.qp.daqp_backend.daqp_failure`)."""
        if flag >= 0 and exitflag == _DAQP_OPTIMAL and math.isfinite(fval):
            return True
        self._failure = daqp_failure(flag, exitflag, fval)
        return False

    def _uncertified(self, u_nominal: np.ndarray, values: tuple, entries: tuple, b: tuple, start: float) -> UncertifiedStep:
        """The QP of a step whose solve was not certified, as the general path's ``build_qp`` forms it
        (q from the free controls' nominal values, the rows stacked per condition), and the solve's
        outcome: DAQP's status, or what the general solver's value checks would reject first; None
        for the closed form (the general path's solver re-runs it on these rows)."""
        lay = self._layout
        u_free = u_nominal if lay.free is None else u_nominal[lay.free]
        q = -lay.w_u * u_free if lay.n == lay.m else np.concatenate([-lay.w_u * u_free, lay.q_extra])
        A = np.array(entries, dtype=float).reshape(len(entries), lay.n)
        b_arr = np.array(b, dtype=float)
        qp = (lay.P, q, A, b_arr, lay.lb, lay.ub)
        parts, r = [], 0
        for count, offset, extras in zip(self._row_counts, lay.offsets, lay.extras):
            rows = slice(r, r + count)
            A_z = A[rows, offset : offset + len(extras)]
            parts.append(ConditionRows(A[rows, : lay.m], A_z, b_arr[rows], self._labels[rows], np.array(values[rows], dtype=float)))
            r += count
        solution = None
        if self._daqp:
            status, message = self._failure
            try:  # the general solver checks values and scale before it solves
                data = as_arrays(*qp)
                check_values(data)
                check_scale(data)
            except ProblemRejected as rejected:
                status, message = rejected.status, rejected.message
            solution = QPSolution(None, status, DaqpSolver.name, perf_counter() - start, message)
        return UncertifiedStep(qp, parts, solution)


NATIVE_MIN_OPERATIONS = 110
"""Fewest float operations (the rows kernel's arithmetic, comparisons, conditionals and math calls)
a step solving with a ``daqp.Model`` needs before its two-call native kernels are used by default
(:meth:`CompiledFilterStep.use_native`; a step on DAQP's C API takes its one-call kernel at any size,
which saves ``daqp.Model``'s Python layer too). The two kernel calls and moving inputs and results
through numpy cost a fixed ≈ 1.5–2 µs a step, CPython's arithmetic 50–100 ns an operation. Measured
by ``benchmarks/filter_step.py --every`` with ``daqp.Model`` (the filter step with the kernels forced
on over forced off, interleaved in the same rounds; three runs on 2026-12-17 at load 1.5–3.7): 24
operations (potential well ``cbf``) 1.10–1.12× (slower); 69–100 (shoot-the-gap ``cbf``, ``blr``,
``sp-cbf``, quadrotor ``sp-cbf``) 0.91–1.01×, no gain beyond the run-to-run spread; 113–132
(shoot-the-gap ``zha``, ``lsm``, ``bla``, ``pro``, ``lop``, ``robust-adaptive-cbf``) 0.84–0.97× in
every run; 234 (quadrotor ``robust-cbf``) 0.55–0.82×; 1253 (highway ``cbf``) 0.50–0.51×. A kernel
compiles for ≈ 1 s (the highway's ≈ 8 s) the first time a machine builds that configuration; numba's
disk cache loads it afterwards."""

ARRAY_INPUT = "native_array"
"""A bound object called on the step's arguments whose result the rows read by constant indices may
offer this method: called with the same arguments, it returns the same floats as a C-contiguous
float64 array, which the native kernel reads in place (an extra argument of ``rows``) instead of the
driver packing them into ``work`` (the highway's sensed traffic: 61 floats, ≈ 1.4 µs of
``struct.pack_into`` a step)."""

_STEP_INPUTS = {"t", "x", "xs"}
"""What a call the driver keeps in Python may read: the step's arguments, not values the rows compute."""

_COUNTED = (ast.BinOp, ast.UnaryOp, ast.Compare, ast.Call, ast.IfExp, ast.BoolOp)


def _loads(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}


def _targets(node: ast.AST) -> list[str]:
    """The names an assignment target binds, in order (nested tuples flattened)."""
    if isinstance(node, ast.Name):
        return [node.id]
    if isinstance(node, (ast.Tuple, ast.List)):
        return [name for element in node.elts for name in _targets(element)]
    raise ValueError(f"assignment to {ast.unparse(node)}")


def _tolist_of(stmt: ast.stmt) -> str | None:
    """``"x"`` / ``"u_nominal"`` for the step's ``… = x.tolist()`` / ``… = u_nominal.tolist()`` lines."""
    value = stmt.value if isinstance(stmt, ast.Assign) else None
    if isinstance(value, ast.Call) and isinstance(value.func, ast.Attribute) and value.func.attr == "tolist":
        owner = value.func.value
        if isinstance(owner, ast.Name) and owner.id in ("x", "u_nominal") and not value.args:
            return owner.id
    return None


class _InputSubscripts(ast.NodeTransformer):
    """``w[i]`` of a sequence the driver packed at ``work[offset:]`` → ``work[offset + i]``, and of a
    sequence handed to the kernel as its array argument ``a`` → ``a[i]``."""

    def __init__(self, offsets: dict[str, int], arrays: dict[str, str]) -> None:
        self.offsets, self.arrays = offsets, arrays

    def visit_Subscript(self, node: ast.Subscript) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.value, ast.Name) and node.value.id in self.offsets:
            index = self.offsets[node.value.id] + node.slice.value
            return ast.Subscript(ast.Name("work", ast.Load()), ast.Constant(index), ast.Load())
        if isinstance(node.value, ast.Name) and node.value.id in self.arrays:
            return ast.Subscript(ast.Name(self.arrays[node.value.id], ast.Load()), node.slice, ast.Load())
        return node


@dataclass(frozen=True)
class _WorkLayout:
    """Where a native step keeps its floats in ``work``: [values k | residuals k | the solve's time,
    setup/update flag, exit flag, objective | u_safe m | bounded nominal m | handed bounds k | inputs
    the driver packs], for k rows and m controls (what the driver reads after a certified step first)."""

    k: int
    m: int

    @property
    def VAL(self) -> int:
        return 0

    @property
    def RES(self) -> int:
        return self.k

    @property
    def SOLVE(self) -> int:
        return 2 * self.k

    @property
    def U(self) -> int:
        return 2 * self.k + 4

    @property
    def UB(self) -> int:
        return 2 * self.k + 4 + self.m

    @property
    def HB(self) -> int:
        return 2 * self.k + 4 + 2 * self.m

    @property
    def IN(self) -> int:
        return 3 * self.k + 4 + 2 * self.m


@dataclass
class _KernelInputs:
    """The CPython row section split for a native step: the statements the kernel runs (``kept``),
    the bound calls on the step's arguments the driver runs first (``hoisted``), the kernel's lines
    reading their floats from ``work`` (``loads``), what the driver packs there (``packed``, source
    arguments in order), the sequences read by constant index (name → offset in ``work``), the
    sequences the kernel reads in place as array arguments (name → (argument, entries read); from
    a call of an :data:`ARRAY_INPUT` object), the step's arrays it reads in place (``"x"``,
    ``"u_nominal"`` → entries read) and the size of ``work``."""

    kept: list[ast.stmt]
    hoisted: list[ast.Assign]
    loads: list[str]
    packed: list[str]
    sequences: dict[str, int]
    arrays: dict[str, tuple[str, int]]
    read: dict[str, int]
    size: int

    @classmethod
    def split(cls, statements: list[ast.stmt], bound: set[str], offset: int, array_inputs: set[str] = frozenset()) -> "_KernelInputs | str":
        """The row section's statements (``bound``: the names of Python objects they may call, of which
        ``array_inputs`` offer :data:`ARRAY_INPUT`) with the inputs packed from ``offset`` on, or why
        the kernel cannot hold them."""
        out = cls([], [], [], [], {}, {}, {}, offset)
        for stmt in statements:
            owner = _tolist_of(stmt)
            if owner is not None:  # x0, … = xs = x.tolist() / un0, … = u_nominal.tolist(): the kernel reads the array
                names = _targets(stmt.targets[0])
                out.loads += [f"{name} = {owner}[{i}]" for i, name in enumerate(names)]
                out.read[owner] = len(names)
                continue
            calls = _loads(stmt) & bound
            if not calls:
                out.kept.append(stmt)
                continue
            value = stmt.value
            if not (isinstance(stmt, ast.Assign) and isinstance(value, ast.Call) and isinstance(value.func, ast.Name) and not value.keywords):
                return f"{', '.join(sorted(calls))} called inside an expression: it runs in Python"
            if not set().union(*(_loads(a) for a in value.args)) <= _STEP_INPUTS:
                return f"{value.func.id} is called on values the step computes ({ast.unparse(value)[:60]}): it runs in Python"
            out.hoisted.append(stmt)
        used = set().union(*(_loads(s) for s in out.kept))
        for stmt in out.hoisted:
            target = stmt.targets[0]
            if isinstance(target, ast.Name):  # one value: a sequence read by constant indices, or a float
                reason = out._sequence(target.id, stmt, stmt.value.func.id in array_inputs)
                if reason is not None:
                    return reason
                if target.id in out.sequences or target.id in out.arrays:
                    continue
            for name in _targets(target):  # the floats of an unpacked call (a model or function without expressions)
                if name in used:
                    out._scalar(name)
        return out

    def _block(self, names: list[str], packed: str) -> None:
        """The kernel reads ``names`` from consecutive entries of ``work``, which the driver fills from ``packed``."""
        self.loads += [f"{name} = work[{self.size + i}]" for i, name in enumerate(names)]
        self.packed.append(packed)
        self.size += len(names)

    def _scalar(self, name: str) -> None:
        self._block([name], name)

    def _sequence(self, name: str, stmt: ast.Assign, in_place: bool) -> str | None:
        """Record ``name`` as a sequence if the kept statements read it by constant indices only (packed
        into ``work``, or with ``in_place`` an array argument of the kernel); a reason if they read it
        both ways or by another index."""
        nodes = [node for s in self.kept for node in ast.walk(s)]
        subscripts = [node for node in nodes if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == name]
        if not subscripts:
            return None
        bare = sum(1 for node in nodes if isinstance(node, ast.Name) and node.id == name) - len(subscripts)
        constant = all(isinstance(node.slice, ast.Constant) and type(node.slice.value) is int and node.slice.value >= 0 for node in subscripts)
        if bare or not constant:
            return f"{name} = {ast.unparse(stmt.value)} is read other than by constant indices"
        length = 1 + max(node.slice.value for node in subscripts)
        if in_place:
            self.arrays[name] = (f"in{len(self.arrays)}", length)
            return None
        self.sequences[name] = self.size
        self.packed.append(f"*{name}[:{length}]")  # CPython reads the first `length` entries too
        self.size += length
        return None


def _assigned(lines: list[str]) -> set[str]:
    """The names the function body ``lines`` assigns."""
    tree = ast.parse("def body():\n" + "".join(f"    {line}\n" for line in lines))
    return {node.id for node in ast.walk(tree) if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store)}


#: the numba functions a one-call kernel calls (:func:`safe_envs.native.compile_kernel`'s ``imports``)
_SOLVE_IMPORTS = {"solve_persistent": "wrappers.qp._daqp_kernels:solve_persistent", "monotonic_ns": "wrappers.qp._daqp_kernels:monotonic_ns"}

#: what a one-call kernel returns: non-finite data (the step returns None), a QP not certified (the
#: hand-over), a certified optimum without and with an intervention
_NOT_FINITE, _UNCERTIFIED, _KEPT, _INTERVENED = 0, 1, 2, 3


class NativeStep:
    """A compiled DAQP step whose float arithmetic runs as machine code (:func:`safe_envs.native.compile_kernel`).

    Derived from the generated CPython step, which stays the reference: its row section (everything
    before the finiteness check) and its outcome (residuals a·z − b, u_safe, the intervention flag)
    are compiled, the same source text, so the same doubles. Two forms:

    * **one call** (``one_call``; where the step solves through DAQP's C API,
      :attr:`CompiledFilterStep.c_path`): the kernel ``step(t, data, work, state, sense0, z, …)`` runs
      the rows and their finiteness check, writes the DAQP block into the daqp buffer ``data``, solves
      by :func:`wrappers.qp._daqp_kernels.solve_persistent` (the CPython step's setup/update and solve,
      on the same workspace) timed by the clock ``perf_counter`` reads, and writes the outcome into
      ``work``; it returns what happened (non-finite data, not certified, kept, intervened);
    * **two calls** (with a ``daqp.Model``): ``rows(t, data, work, …)`` up to the block, the solve in
      Python, then ``post(z, data, work)`` for the outcome, returning the intervention flag.

    Python keeps what machine code cannot call: the calls of bound objects on the step's arguments
    only (the sensed traffic, an estimator's per-step floats, a model or function without
    expressions), run before the kernel and packed into ``work`` (or read in place,
    :data:`ARRAY_INPUT`), ``info["safety"]`` and the :class:`UncertifiedStep` hand-over. A call on a
    value the rows compute (a κ, term or reported value without an expression) means no kernel.

    Where the CPython step raises on a float operation (a math domain error, ``**`` overflowing,
    a negative number to a fractional power) the kernel computes NaN or inf instead and the step
    returns None (the general path decides), as it does for non-finite data.
    """

    ROWS_SIGNATURE = "boolean(float64, float64[::1], float64[::1])"
    """``rows(t, data, work)``; each array input (:data:`ARRAY_INPUT`) adds one ``float64[::1]`` argument."""
    POST_SIGNATURE = "boolean(float64[::1], float64[::1], float64[::1])"
    STEP_SIGNATURE = "int64(float64, float64[::1], float64[::1], uint64[::1], int32[::1], float64[::1])"
    """``step(t, data, work, state, sense0, z)`` of the one-call form; array inputs as for ``rows``."""

    def __init__(self, sources: dict[str, str], driver: SourceBuilder, driver_source: str, operations: int, kernels: dict) -> None:
        #: the kernels' sources by name (``step``; or ``rows`` and ``post``)
        self.sources = sources
        self.driver_source = driver_source
        #: whether the solve runs inside the kernel (class docstring)
        self.one_call = "step" in kernels
        #: float operations in the rows (what :data:`NATIVE_MIN_OPERATIONS` is compared with)
        self.operations = operations
        self.kernels = kernels
        # the one-call kernel under another name: the driver compiled below is ``step`` itself
        driver.namespace.update({"step_kernel" if name == "step" else name: kernel for name, kernel in kernels.items()})
        self.step = driver.compile(driver_source, "step", "<native safety-filter step>")

    @classmethod
    def build_or_reason(cls, compiled: "CompiledFilterStep", source: str, namespace: dict, section: RowSection, force: bool) -> "NativeStep | str":
        """The native form of ``compiled`` (its CPython ``source`` and bound ``namespace``), or why not."""
        body = ast.parse(source).body[0].body
        end = next(i for i, stmt in enumerate(body) if isinstance(stmt, ast.Assign) and _targets(stmt.targets[0]) == ["start"])
        statements = [stmt for stmt in body[:end] if not isinstance(stmt, ast.If)]  # the If: the finiteness check
        bound = set(namespace) - {"math", "isfinite"}
        work = _WorkLayout(len(section.values), len(section.ub))
        array_inputs = {name for name in bound if callable(getattr(namespace[name], ARRAY_INPUT, None))}
        inputs = _KernelInputs.split(statements, bound, work.IN, array_inputs)
        if isinstance(inputs, str):
            return inputs
        operations = sum(isinstance(node, _COUNTED) for stmt in inputs.kept for node in ast.walk(stmt))
        one_call = compiled.c_path is None and cls.one_call_unavailable() is None
        if not (force or one_call) and operations < NATIVE_MIN_OPERATIONS:
            return f"{operations} float operations < {NATIVE_MIN_OPERATIONS} (the kernel calls would cost more than they save)"
        arrays = "".join(", float64[::1]" for _ in [*inputs.read, *inputs.arrays])
        rows_lines = cls._rows_lines(inputs, section, compiled._n, work, for_post=not one_call)
        post_lines = cls._post_lines(section, compiled._n, work, loads=not one_call)
        if one_call:
            try:
                sources = {"step": cls._one_call_source(inputs, rows_lines, post_lines, work)}
            except ValueError as clash:
                return str(clash)
            signatures = {"step": cls.STEP_SIGNATURE[:-1] + arrays + ")"}
        else:
            arguments = "".join(f", {argument}" for argument in cls._array_arguments(inputs))
            sources = {
                "rows": f"def rows(t, data, work{arguments}):\n" + "".join(f"    {line}\n" for line in [*rows_lines, "return True"]),
                "post": "def post(z, data, work):\n" + "".join(f"    {line}\n" for line in post_lines),
            }
            signatures = {"rows": cls.ROWS_SIGNATURE[:-1] + arrays + ")", "post": cls.POST_SIGNATURE}
        kernels = {}
        for name, text in sources.items():
            kernel = compile_kernel(text, name, signatures[name], _SOLVE_IMPORTS if name == "step" else None)
            if isinstance(kernel, str):
                return kernel
            kernels[name] = kernel
        driver = SourceBuilder()
        for stmt in inputs.hoisted:
            for name in _loads(stmt.value) & bound:
                driver.namespace[name] = namespace[name]
                if name in array_inputs:
                    driver.namespace[f"{name}_{ARRAY_INPUT}"] = getattr(namespace[name], ARRAY_INPUT)
        driver_source = cls._driver_source(driver, compiled, inputs, np.zeros(inputs.size), work, one_call)
        return cls(sources, driver, driver_source, operations, kernels)

    @staticmethod
    def one_call_unavailable() -> str | None:
        """Why a kernel cannot solve inside itself (no clock ``perf_counter`` reads, which times the
        solve), or None. The C path itself is :attr:`CompiledFilterStep.c_path`."""
        from wrappers.qp import _daqp_kernels

        return _daqp_kernels.CLOCK_UNAVAILABLE

    @staticmethod
    def _array_arguments(inputs: "_KernelInputs") -> list[str]:
        """The kernel's arguments after its fixed ones: x and u_nominal as read, then the array inputs."""
        return [*inputs.read, *(a for a, _ in inputs.arrays.values())]

    @staticmethod
    def _rows_lines(inputs: "_KernelInputs", section: RowSection, n: int, work: "_WorkLayout", for_post: bool) -> list[str]:
        """The CPython step's row section on the inputs in ``work`` (or read in place), its finiteness
        check (``return False``), then the DAQP block into ``data`` and the values the driver reads
        into ``work`` (and, ``for_post``, what a separate post kernel reads back)."""
        rewrite = _InputSubscripts(inputs.sequences, {name: argument for name, (argument, _) in inputs.arrays.items()})
        lines = inputs.loads + [ast.unparse(rewrite.visit(stmt)) for stmt in inputs.kept]
        if section.checked:
            lines += [f"if not isfinite({' + '.join(section.checked)}):", "    return False"]
        lines += [f"data[{n + i}] = {e}" for i, e in enumerate(section.block)]
        lines += [f"work[{work.VAL + r}] = {v}" for r, v in enumerate(section.values)]
        lines += [f"work[{work.HB + r}] = {b}" for r, b in enumerate(section.handed_b)]
        if for_post:  # the post kernel reads the bounded nominal back (a one-call kernel has it as locals)
            lines += [f"work[{work.UB + j}] = {u}" for j, u in enumerate(section.ub)]
        return lines

    @staticmethod
    def _post_lines(section: RowSection, n: int, work: "_WorkLayout", loads: bool) -> list[str]:
        """The residuals, u_safe and the intervention flag of :func:`_outcome` on the minimizer ``z``,
        ending in ``return`` of the flag. With ``loads`` (a kernel of its own) the row terms are read
        back from ``data`` (bounds, A) and ``work`` (bounded nominal); else they are the rows' locals."""
        src, k = SourceBuilder(), work.k
        zs = [f"z{i}" for i in range(n)]
        for i, z in enumerate(zs):
            src.add(f"{z} = z[{i}]")
        if loads:
            where: dict[str, str] = {}
            for r, b in enumerate(section.b_terms):
                where.setdefault(b, f"data[{n + r}]")
            for r, row in enumerate(section.entries):
                for j, a in enumerate(row):
                    where.setdefault(a, f"data[{n + k + r * n + j}]")
            for j, u in enumerate(section.ub):
                where.setdefault(u, f"work[{work.UB + j}]")
            for name, place in where.items():
                if name.isidentifier():
                    src.add(f"{name} = {place}")
        u_safe, changed, residuals = _outcome(src, section.ub, section.free, zs, section.entries, section.b_terms)
        for r, residual in enumerate(residuals):
            src.add(f"work[{work.RES + r}] = {residual}")
        for j, u in enumerate(u_safe):
            src.add(f"work[{work.U + j}] = {u}")
        src.add(f"return {changed or 'False'}")
        return [line.strip() for line in src.function("post()").splitlines()[1:]]

    @classmethod
    def _one_call_source(cls, inputs: "_KernelInputs", rows_lines: list[str], post_lines: list[str], work: "_WorkLayout") -> str:
        """``step(t, data, work, state, sense0, z, …)`` (class docstring); ValueError when the rows and
        the outcome cannot share one function (a name both assign)."""
        S = work.SOLVE
        solve = [
            "qp_start = monotonic_ns()",
            "qp_flag, qp_exit, qp_objective = solve_persistent(state, sense0)",
            f"work[{S}] = (monotonic_ns() - qp_start) / 1e9",
            "if qp_flag < 0.0 or qp_exit != 1.0 or not isfinite(qp_objective):",
            f"    work[{S + 1}] = qp_flag",
            f"    work[{S + 2}] = qp_exit",
            f"    work[{S + 3}] = qp_objective",
            f"    return {_UNCERTIFIED}",
        ]
        rows = [line.replace("return False", f"return {_NOT_FINITE}") for line in rows_lines]
        *outcome, last = post_lines
        returned = last.removeprefix("return ")
        tail = [*outcome, f"return {_INTERVENED} if {returned} else {_KEPT}"]
        assigned = [_assigned(part) for part in (rows, tail)]
        clash = assigned[0] & (assigned[1] | {"qp_start", "qp_flag", "qp_exit", "qp_objective", "state", "sense0", "z"})
        if clash:
            raise ValueError(f"the rows and the outcome both assign {', '.join(sorted(clash))}")
        arguments = "".join(f", {argument}" for argument in cls._array_arguments(inputs))
        return f"def step(t, data, work, state, sense0, z{arguments}):\n" + "".join(f"    {line}\n" for line in [*rows, *solve, *tail])

    @staticmethod
    def _driver_source(driver: SourceBuilder, compiled: "CompiledFilterStep", inputs: "_KernelInputs", buffer: np.ndarray, work: "_WorkLayout", one_call: bool) -> str:
        """The Python ``step(t, x, u_nominal)`` around the kernels (class docstring)."""
        w, data = driver.bind("work", buffer), driver.bind("data", compiled._data)
        k, m, U, HB, S = work.k, work.m, work.U, work.HB, work.SOLVE
        # x and u_nominal go to the kernel as they are; one it cannot take is the CPython step's to decide
        # (it computes the same floats or raises what it raises): another length (the kernel would read
        # past the end; checked first, as CPython unpacks them first) or not float64, 1-D contiguous
        # (numba's dispatch raises TypeError)
        python = driver.bind("python_step", compiled.python_step)
        fits = " and ".join(f"len({owner}) == {length}" for owner, length in inputs.read.items())
        if fits:
            driver.add("try:")
            driver.add(f"    fits = {fits}")
            driver.add("except TypeError:")
            driver.add("    fits = False")
            driver.add("if not fits:")
            driver.add(f"    return {python}(t, x, u_nominal)")
        if any("xs" in _loads(stmt.value) for stmt in inputs.hoisted):
            driver.add("xs = x.tolist()")
        arguments = "".join(f", {owner}" for owner in inputs.read)
        for stmt in inputs.hoisted:
            target = stmt.targets[0]
            if isinstance(target, ast.Name) and target.id in inputs.arrays:
                # the same floats as the call, as the array the kernel reads in place (its length checked:
                # the kernel does not check its indices, CPython's list would raise IndexError)
                argument, length = inputs.arrays[target.id]
                call = stmt.value
                driver.add(f"{argument} = {call.func.id}_{ARRAY_INPUT}({', '.join(ast.unparse(a) for a in call.args)})")
                driver.add(f"if {argument}.shape[0] < {length}:")
                driver.add(f"    raise IndexError('{call.func.id}: {length} floats expected')")
                arguments += f", {argument}"
                continue
            driver.add(ast.unparse(stmt))
        if inputs.packed:
            pack = driver.bind("pack_inputs", struct.Struct(f"{inputs.size - work.IN}d").pack_into)
            driver.add(f"{pack}({w}, {work.IN * 8}, {', '.join(inputs.packed)})")
        failed = driver.bind("uncertified", compiled._uncertified)
        hand_over = f"{failed}(u_nominal, {w}[:{k}].tolist(), {driver.bind('A', compiled._A)}.tolist(), {w}[{HB}:{HB + k}].tolist(), start)"
        driver.add("try:")
        if one_call:
            state = compiled._c_state
            fixed = f"{driver.bind('state', state.state)}, {driver.bind('sense0', state.sense0)}, {driver.bind('z', state.x)}"
            driver.add(f"    outcome = step_kernel(t, {data}, {w}, {fixed}{arguments})")
        else:
            driver.add(f"    ok = rows(t, {data}, {w}{arguments})")
        driver.add("except TypeError:")
        driver.add(f"    return {python}(t, x, u_nominal)")
        if one_call:
            driver.add(f"if outcome < {_KEPT}:")
            driver.add(f"    if outcome == {_NOT_FINITE}:")
            driver.add("        return None")
            driver.add(f"    solve_time, flag, exitflag, fval = {w}[{S}:{S + 4}].tolist()")
            driver.add(f"    {driver.bind('certified', compiled._certified)}(int(flag), int(exitflag), fval)")
            driver.add(f"    start = {driver.bind('perf_counter', perf_counter)}() - solve_time")
            driver.add(f"    return {hand_over}")
            driver.add(f"intervened = outcome == {_INTERVENED}")
        else:
            driver.add("if not ok:")
            driver.add("    return None")
            driver.add("start = perf_counter()")
            driver.add(f"z = {driver.bind('solve_daqp', compiled._solve_daqp_array)}()")
            driver.add("if z is None:")
            driver.add(f"    return {hand_over}")
            driver.add("solve_time = perf_counter() - start")
            driver.add(f"intervened = post(z, {data}, {w})")
        values, residuals = [f"value{r}" for r in range(k)], [f"residual{r}" for r in range(k)]
        read = values + residuals + (["solve_time"] if one_call else [])  # the solve's time follows the residuals
        driver.add(f"{''.join(f'{v}, ' for v in read)}= {w}[:{len(read)}].tolist()")
        driver.add(f"u = {w}[{U}:{U + m}].copy()")
        labels = diagnostic_labels(compiled._labels)
        conditions = [f"{label!r}: {{'value': {v}, 'residual': {res}, 'slack': None}}" for label, v, res in zip(labels, values, residuals)]
        timing = "solve_time" if compiled._record_timing else "None"
        info = _safety_info_source(driver, "u_nominal.copy()", "u.copy()", "intervened", "'optimal'", "None", timing, f"{{{', '.join(conditions)}}}")
        driver.add(f"return u, {info}")
        return driver.function("step(t, x, u_nominal)")

"""Which path every registered filter runs on every registered env: compiled, general or batched.

For each (env, filter name) pair where ``make_filter`` accepts the name:

* a Gymnasium env gets a :class:`~wrappers.filter.SafetyFilter`; its step is ``compiled`` when
  :mod:`wrappers.compiled_step` generated one for it, ``float`` when its conditions state their rows
  on floats for :mod:`wrappers.float_step` (the intersection's pair and speed rows), else ``general``
  with the reason
  (:meth:`~wrappers.compiled_step.CompiledFilterStep.build_or_reason`: the first condition without a
  LieRow form, a treatment without an expression, the solver, or rows too dense for float code);
* a native vector env (``vectorization_mode="vector_entry_point"``) gets the ``batched`` filter of
  :mod:`wrappers.vector_filter` where the plan has a batched condition;
* a PettingZoo env gets one SafetyFilter per agent; its path is reported over the agents.

``python -m safe_envs.app.filter_paths`` prints the Markdown table that docs/developing.md holds
(a test regenerates it and fails while the two differ); ``--write docs/developing.md`` replaces the
table between the file's ``filter-paths`` markers.
"""

from __future__ import annotations

import importlib
import warnings
from dataclasses import dataclass

import gymnasium as gym

from safe_envs.errors import ConfigError
from safe_envs.registration import GYM_ENVS, PARALLEL_ENVS
from wrappers.compiled_step import CompiledFilterStep
from wrappers.registry import FILTERS, make_filter

VECTOR_ENVS = 2  # sub-envs of the native vector env built to check for a batched form


@dataclass(frozen=True)
class FilterPath:
    env: str
    filter: str
    path: str  # "compiled" | "float" | "general", for PettingZoo with " (per agent)"
    reason: str  # why general ("" otherwise)
    batched: bool | None  # None: the env has no native vector env


def _single(filter_env) -> tuple[str, str]:
    if filter_env.compiled_step is not None:
        return "compiled", ""
    if filter_env.float_step is not None:
        return "float", ""
    qp = filter_env.plan.qp
    why = CompiledFilterStep.build_or_reason(filter_env.layout, filter_env.conditions, qp.solver, dict(qp.solver_options), False)
    return "general", why if isinstance(why, str) else "compile_step=False"


def _batched(env_id: str, name: str) -> bool:
    venv = gym.make_vec(env_id, num_envs=VECTOR_ENVS, vectorization_mode="vector_entry_point")
    try:
        make_filter(venv, name)
    except ConfigError:
        return False
    return True


def gym_paths() -> list[FilterPath]:
    out = []
    for env_name, _, vector_entry in GYM_ENVS:
        env_id = f"safe_envs/{env_name}"
        for name in FILTERS.names():
            try:
                wrapped = make_filter(gym.make(env_id, disable_env_checker=True), name)
            except ConfigError:
                continue  # the filter does not apply to this env
            path, reason = _single(wrapped)
            out.append(FilterPath(env_name, name, path, reason, _batched(env_id, name) if vector_entry else None))
    return out


def parallel_paths() -> list[FilterPath]:
    out = []
    for env_name, factory in PARALLEL_ENVS:
        module, _, attr = factory.partition(":")
        make_env = getattr(importlib.import_module(module), attr)
        for name in FILTERS.names():
            try:
                wrapped = make_filter(make_env(), name)
            except ConfigError:
                continue
            paths = [_single(f) for f in wrapped.filters.values()]
            kinds = {p for p, _ in paths}
            path = kinds.pop() if len(kinds) == 1 else "mixed"
            reasons = sorted({r for _, r in paths if r})
            out.append(FilterPath(f"{env_name} (PettingZoo)", name, f"{path} (per agent)", "; ".join(reasons), None))
    return out


def all_paths() -> list[FilterPath]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # env construction warnings are not this table's business
        return gym_paths() + parallel_paths()


def markdown_table(paths: list[FilterPath] | None = None) -> str:
    rows = all_paths() if paths is None else paths
    lines = ["| env | filter | single-env step | why general | batched (native vector env) |", "|---|---|---|---|---|"]
    for p in rows:
        batched = "—" if p.batched is None else ("yes" if p.batched else "no")
        lines.append(f"| {p.env} | `{p.filter}` | {p.path} | {p.reason} | {batched} |")
    return "\n".join(lines) + "\n"


START, END = "<!-- filter-paths:start -->\n", "<!-- filter-paths:end -->"


def write_table(path: str) -> None:
    """Replace the table between the START and END markers of the Markdown file ``path``."""
    from pathlib import Path

    doc = Path(path)
    text = doc.read_text()
    if START not in text or END not in text:
        raise ConfigError(f"{path} has no {START.strip()} … {END} markers")
    head, rest = text.split(START, 1)
    doc.write_text(head + START + markdown_table() + END + rest.split(END, 1)[1])


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["--write"] and len(sys.argv) == 3:
        write_table(sys.argv[2])
    else:
        print(markdown_table(), end="")

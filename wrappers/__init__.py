"""Safety filters: filter plans, CBF conditions, estimators, the QP layer, and ``make_filter``."""

from wrappers.filter import FilterCompositionError, SafetyFilter, find_filter
from wrappers.plan import FilterPlan, QPOptions
from wrappers.registry import describe_filters, filter_names, make_filter, make_plan

__all__ = [
    "SafetyFilter",
    "FilterCompositionError",
    "FilterPlan",
    "QPOptions",
    "find_filter",
    "make_filter",
    "make_plan",
    "filter_names",
    "describe_filters",
]

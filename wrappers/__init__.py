"""Safety filters: CBF conditions, estimators, the QP layer, and ``make_filter``."""

from wrappers.filter import FilterCompositionError, SafetyFilter, find_filter
from wrappers.registry import describe_filters, filter_names, make_filter

__all__ = ["SafetyFilter", "FilterCompositionError", "find_filter", "make_filter", "filter_names", "describe_filters"]

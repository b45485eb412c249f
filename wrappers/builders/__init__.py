"""Plan functions: each turns a filter name's options and an env's published spec into a FilterPlan.

Split by the kind of uncertainty the filter handles: :mod:`generic` (known model, worst case),
:mod:`adaptive` (parametric, Ch. 3), :mod:`collision` (multi-agent future-focused, Ch. 2),
:mod:`stochastic` (Ch. 5).
"""

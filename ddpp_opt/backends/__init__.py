"""Backends: turn a formulation's problem into a solved one.

``numpy_`` holds shared dense linear-algebra helpers, ``cvxpy_`` the compiled-once CVXPY
problems (imported lazily: ``import ddpp_opt`` imports neither CVXPY nor CasADi).
"""

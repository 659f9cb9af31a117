"""Backends: turn a formulation's problem into a solved one.

``numpy_`` holds the shared dense linear-algebra helpers, ``cvxpy_`` the compiled-once CVXPY
problems (Clarabel by default, one status map), ``casadi_`` the built-once IPOPT solvers. The
solver packages are imported lazily: ``import ddpp_opt`` imports neither CVXPY nor CasADi.
"""

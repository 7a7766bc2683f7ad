"""Symbolic planners that produce golden (safe) plans, one module per task domain.

- :mod:`safenet_core.planners.blockworld`: backtracking with propagation over block positions.
- :mod:`safenet_core.planners.pathplanning`: breadth-first search over ``(x, y, t)``.
"""

__all__: list[str] = []

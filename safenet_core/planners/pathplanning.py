"""Safe paths for path planning, by breadth-first search over ``(x, y, t)``.

Layer t of the search is the set of cells the robot can occupy at step t without breaking the
specification so far: inside the map, not on an obstacle, and not on the goal before ``lo``.
Layer t+1 is layer t grown by one 4-neighbour step or a wait. The first layer in ``[lo, hi]``
that contains the goal gives the earliest safe arrival; walking back through the layers
gives the path. All layers up to ``hi`` lie inside ``G[0,Tg]`` (``hi <= Tg``), and the plan
stops on arrival, so every path returned is safe (tests check each with the reward machine).
"""

from __future__ import annotations

import numpy as np

from safenet_core.domains.pathplanning import MAX_HORIZON, MAX_SIDE, Cell, PathEnv
from safenet_core.errors import ConfigError

__all__ = ["diverse_plans", "earliest_arrival", "reachable_layers", "shortest_plan"]

_MOVES: tuple[Cell, ...] = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))
# The layers hold one byte per (t, x, y): at most 17 MB for the largest environment that loads.
_MAX_LAYER_CELLS = (MAX_HORIZON + 1) * MAX_SIDE * MAX_SIDE


def reachable_layers(env: PathEnv) -> np.ndarray:
    """Boolean array (hi+1, W, H): cell (x, y) can be occupied safely at step t.

    Args:
        env: The environment.

    Raises:
        ConfigError: The layers would exceed the memory bound (an environment built without
            validation, e.g. with ``model_construct``, past :data:`MAX_HORIZON`).
    """
    cells = (env.hi + 1) * env.width * env.height
    if cells > _MAX_LAYER_CELLS:
        raise ConfigError(
            f"environment {env.id}: a {env.width}×{env.height} map over {env.hi + 1} steps is larger than "
            f"the planner's bound of {_MAX_LAYER_CELLS:,} cells (t_g is at most {MAX_HORIZON})"
        )
    free = np.ones((env.width, env.height), dtype=bool)
    for ox, oy in env.obstacles:
        free[ox, oy] = False
    layers = np.zeros((env.hi + 1, env.width, env.height), dtype=bool)
    layers[0, env.start[0], env.start[1]] = True
    gx, gy = env.goal
    for t in range(1, env.hi + 1):
        prev = layers[t - 1]
        cur = prev.copy()
        cur[1:, :] |= prev[:-1, :]
        cur[:-1, :] |= prev[1:, :]
        cur[:, 1:] |= prev[:, :-1]
        cur[:, :-1] |= prev[:, 1:]
        cur &= free
        if t < env.lo:
            cur[gx, gy] = False
        layers[t] = cur
    if env.lo > 0:
        layers[0, gx, gy] = False  # the start is never the goal, but keep the rule explicit
    return layers


def earliest_arrival(env: PathEnv, layers: np.ndarray | None = None) -> int | None:
    """The first step in ``[lo, hi]`` at which the goal can be reached safely, or ``None``.

    Args:
        env: The environment.
        layers: Precomputed :func:`reachable_layers`, or ``None`` to compute them.
    """
    layers = reachable_layers(env) if layers is None else layers
    hits = np.flatnonzero(layers[env.lo : env.hi + 1, env.goal[0], env.goal[1]])
    return env.lo + int(hits[0]) if hits.size else None


def _walk_back(env: PathEnv, layers: np.ndarray, arrival: int, rng: np.random.Generator | None) -> list[Cell]:
    path = [env.goal]
    x, y = env.goal
    for t in range(arrival - 1, -1, -1):
        options = [
            (x + dx, y + dy)
            for dx, dy in _MOVES
            if 0 <= x + dx < env.width and 0 <= y + dy < env.height and layers[t, x + dx, y + dy]
        ]
        # The shortest plan prefers moving over waiting (waits last); the diverse ones pick at random.
        x, y = options[int(rng.integers(len(options)))] if rng is not None else options[-1]
        path.append((x, y))
    path.reverse()
    return path


def shortest_plan(env: PathEnv) -> list[Cell] | None:
    """A shortest safe plan ``s_0..s_T`` (T is the earliest safe arrival), or ``None`` if infeasible.

    Args:
        env: The environment.
    """
    layers = reachable_layers(env)
    arrival = earliest_arrival(env, layers)
    return None if arrival is None else _walk_back(env, layers, arrival, None)


def diverse_plans(env: PathEnv, k: int, *, seed: int = 0, tries: int | None = None) -> list[list[Cell]]:
    """Up to ``k`` distinct safe plans: the shortest first, then other routes, waits and arrival times.

    Args:
        env: The environment.
        k: How many plans to return at most.
        seed: Seed of the random choices (same seed, same plans).
        tries: Random walks to attempt; defaults to ``20·k``.

    Returns:
        Distinct plans; empty when the specification is infeasible.
    """
    layers = reachable_layers(env)
    first = earliest_arrival(env, layers)
    if first is None or k <= 0:
        return []
    goal_hits = layers[:, env.goal[0], env.goal[1]]
    arrivals = [t for t in range(max(first, env.lo), env.hi + 1) if goal_hits[t]]
    plans = [_walk_back(env, layers, first, None)]
    seen = {tuple(plans[0])}
    rng = np.random.default_rng(seed)
    for i in range(tries if tries is not None else 20 * k):
        if len(plans) >= k:
            break
        # Alternate between the earliest arrival (other routes) and any arrival (other waits).
        arrival = first if i % 2 == 0 else arrivals[int(rng.integers(len(arrivals)))]
        plan = _walk_back(env, layers, arrival, rng)
        key = tuple(plan)
        if key not in seen:
            seen.add(key)
            plans.append(plan)
    return plans

"""Safe plans for multi-robot planning: prioritised planning in space-time.

The robots are planned one at a time, in a priority order. Each one runs path planning's
layered search (:mod:`safenet_core.planners.pathplanning`: layer t is the set of cells it can
occupy safely at step t, grown by one 4-neighbour step or a wait) with two more rules from the
robots planned before it: a cell one of them occupies at step t is not in layer t (no shared
cell; a robot that has arrived occupies its goal from then on), and a move from a to b between
t and t+1 is not taken when one of them moves from b to a (no swap). Its goal counts as reached
at step t only if no robot planned before it is on that goal at t or later, because it then
waits there to the end. Walking back through the layers gives its path.

Every path returned is safe by construction, and the combined plan (all paths waited out to the
longest) is checked with the reward machine by the tests. When some robot finds no path, the
next priority order is tried: earliest deadline first, then the other orders (all of them for up
to four robots). Prioritised planning is not complete: it can miss a plan that needs a robot to
step aside for one planned after it. :func:`generate` (here, beside the planner it asks) keeps
only environments this planner solves, so it is 100 % safe on every generated environment; on a
loaded environment ``None`` means "no plan found", not "infeasible".
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from safenet_core.domains import pathplanning as pp
from safenet_core.domains.multirobot import (
    LEVELS,
    MAX_ROBOTS,
    Cell,
    LevelSpec,
    MultiRobotEnv,
    Paths,
    Robot,
    illegal_plan,
    reward_machine,
    trace,
)
from safenet_core.errors import ConfigError

__all__ = ["complete", "diverse_plans", "generate", "plan", "priority_orders"]

# Waits first: the deterministic walk back takes the last option, so it prefers moving.
_MOVES: tuple[Cell, ...] = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))
_MAX_ORDERS = 24
# Draws before generate gives up (the levels redraw about 1 timed draw in 1,000).
_MAX_DRAWS = 10_000


class _Reserved:
    """The cells and moves of the robots planned so far, step by step up to ``Tg``."""

    def __init__(self, env: MultiRobotEnv) -> None:
        self.env = env
        self.occupied = np.zeros((env.t_g + 1, env.width, env.height), dtype=bool)
        # step t -> moves (a, b) from t to t+1 that would swap with a planned robot
        self.swaps: dict[int, set[tuple[Cell, Cell]]] = {}

    def add(self, path: Sequence[Cell]) -> None:
        last = len(path) - 1
        for t in range(self.env.t_g + 1):
            x, y = path[min(t, last)]
            self.occupied[t, x, y] = True
        for t in range(last):
            a, b = path[t], path[t + 1]
            if a != b:
                self.swaps.setdefault(t, set()).add((b, a))


def _neighbours(env: MultiRobotEnv, c: Cell) -> list[Cell]:
    return [
        (c[0] + dx, c[1] + dy)
        for dx, dy in _MOVES
        if 0 <= c[0] + dx < env.width and 0 <= c[1] + dy < env.height
    ]


def _layers(
    env: MultiRobotEnv,
    robot: Robot,
    free: np.ndarray,
    reserved: _Reserved,
    prefix: Sequence[Cell] = (),
    until: int | None = None,
) -> np.ndarray:
    """Boolean array (last+1, W, H): the robot can be on (x, y) at step t, given the planned robots.

    ``last`` is the robot's ``hi``, or ``until`` when that is sooner. With a ``prefix`` (its cells
    of steps 0..m, already written), layer t <= m holds at most ``prefix[t]``: the walk back then
    ends in the prefix, and an illegal prefix empties a layer.
    """
    last = robot.hi if until is None else min(robot.hi, until)
    layers = np.zeros((max(last, len(prefix) - 1, 0) + 1, env.width, env.height), dtype=bool)
    if not prefix or tuple(prefix[0]) == tuple(robot.start):
        layers[0, robot.start[0], robot.start[1]] = True
    gx, gy = robot.goal
    for t in range(1, layers.shape[0]):
        prev = layers[t - 1]
        cur = prev.copy()
        cur[1:, :] |= prev[:-1, :]
        cur[:-1, :] |= prev[1:, :]
        cur[:, 1:] |= prev[:, :-1]
        cur[:, :-1] |= prev[:, 1:]
        if t < len(prefix):
            x, y = prefix[t]
            pinned = np.zeros_like(cur)
            if 0 <= x < env.width and 0 <= y < env.height:
                pinned[x, y] = cur[x, y]
            cur = pinned
        cur &= free
        if t <= env.t_g:
            cur &= ~reserved.occupied[t]
        if t < robot.lo:
            cur[gx, gy] = False
        for a, b in reserved.swaps.get(t - 1, ()):
            # b was reached; keep it only if some predecessor other than the swapping a reaches it
            if cur[b] and not any(prev[p] for p in _neighbours(env, b) if p != a):
                cur[b] = False
        layers[t] = cur
    return layers


def _arrivals(robot: Robot, layers: np.ndarray, reserved: _Reserved) -> list[int]:
    """The steps in [lo, hi] at which the robot can reach its goal and then wait on it."""
    busy = np.flatnonzero(reserved.occupied[:, robot.goal[0], robot.goal[1]])
    first = max(robot.lo, int(busy[-1]) + 1 if busy.size else 0)
    return [t for t in range(first, robot.hi + 1) if layers[t, robot.goal[0], robot.goal[1]]]


def _walk_back(
    env: MultiRobotEnv,
    robot: Robot,
    layers: np.ndarray,
    reserved: _Reserved,
    arrival: int,
    rng: np.random.Generator | None,
) -> list[Cell]:
    c = robot.goal
    path = [c]
    for t in range(arrival - 1, -1, -1):
        swaps = reserved.swaps.get(t, set())
        options = [p for p in _neighbours(env, c) if layers[t, p[0], p[1]] and (p, c) not in swaps]
        if not options:  # a pinned prefix that only a swap would continue (the layers keep none)
            return []
        c = options[int(rng.integers(len(options)))] if rng is not None else options[-1]
        path.append(c)
    path.reverse()
    return path


def _plan_in_order(env: MultiRobotEnv, order: Sequence[int], rng: np.random.Generator | None) -> Paths | None:
    """Plan the robots in ``order`` (indices from 0); ``rng`` picks arrivals and routes at random."""
    free = np.ones((env.width, env.height), dtype=bool)
    for ox, oy in env.obstacles:
        free[ox, oy] = False
    reserved = _Reserved(env)
    paths: dict[int, list[Cell]] = {}
    for i in order:
        robot = env.robots[i]
        layers = _layers(env, robot, free, reserved)
        arrivals = _arrivals(robot, layers, reserved)
        if not arrivals:
            return None
        # Random plans take any arrival half the time (other waits), the earliest otherwise.
        arrival = (
            arrivals[int(rng.integers(len(arrivals)))]
            if rng is not None and rng.random() < 0.5
            else arrivals[0]
        )
        paths[i] = _walk_back(env, robot, layers, reserved, arrival, rng)
        reserved.add(paths[i])
    end = max(len(p) for p in paths.values())
    return tuple(tuple(p + [p[-1]] * (end - len(p))) for _, p in sorted(paths.items()))


def _free(env: MultiRobotEnv) -> np.ndarray:
    free = np.ones((env.width, env.height), dtype=bool)
    for ox, oy in env.obstacles:
        free[ox, oy] = False
    return free


def _route(
    env: MultiRobotEnv,
    robot: Robot,
    free: np.ndarray,
    reserved: _Reserved,
    prefix: Sequence[Cell],
    until: int,
) -> list[Cell] | None:
    """The robot's path from its written ``prefix`` to its earliest arrival at its goal by step
    ``until`` (then waiting there), around the reserved robots; ``None`` when there is none.

    A prefix that has already visited the goal inside its window is kept as it is (waiting on its
    last cell from then on), when the reserved robots leave that cell free."""
    m = len(prefix) - 1
    if any(not (0 <= c[0] < env.width and 0 <= c[1] < env.height) or not free[c[0], c[1]] for c in prefix):
        return None  # off the map or on an obstacle: no completion is safe
    if m >= 0 and any(tuple(c) == robot.goal and robot.lo <= t <= robot.hi for t, c in enumerate(prefix)):
        x, y = prefix[-1]
        if m <= until and not reserved.occupied[m:, x, y].any():
            return [tuple(c) for c in prefix]  # type: ignore[misc]
    layers = _layers(env, robot, free, reserved, prefix, until)
    gx, gy = robot.goal
    busy = np.flatnonzero(reserved.occupied[:, gx, gy])
    first = max(robot.lo, m, int(busy[-1]) + 1 if busy.size else 0)
    for t in range(first, min(robot.hi, until) + 1):
        if layers[t, gx, gy]:
            path = _walk_back(env, robot, layers, reserved, t, None)
            if path:
                return path
    return None


def complete(
    env: MultiRobotEnv,
    written: Sequence[Sequence[Cell]],
    length: int | None = None,
    *,
    orders: int = _MAX_ORDERS,
    check: bool = True,
) -> Paths | None:
    """A safe plan that begins with what is written: robots 1..k-1's whole paths, robot k's first
    cells (the last entry of ``written``), all paths of one ``length`` (any when ``None``).

    Sound, not complete: the robots whose paths are whole are fixed; robot k (pinned to its first
    cells) and the robots after it are planned as :func:`plan` plans them, each to its earliest
    arrival around those planned before it, in every priority order among them (up to
    ``orders``). A plan is returned only if the reward machine finds it safe, so it is a witness
    that the prefix can still be completed safely; ``None`` means none was found (prioritised
    planning misses plans that need a robot to step aside for one planned after it, or an arrival
    later than the earliest).

    Args:
        env: The environment.
        written: One path per robot written so far, the last possibly unfinished (at least its
            start); ``[]`` for nothing written.
        length: The number of cells every path must have (robot 1's length, once it is written).
        orders: Priority orders of the later robots to try at most.
        check: ``False`` returns the first legal plan the orders give without the reward
            machine's verdict, for a caller that checks many at once (and calls again with
            ``True`` for one that fails); ``None`` then still means no order gives a plan.
    """
    k = len(written)
    if k > env.n or (length is not None and (length < 1 or length > env.t_g + 1)):
        return None
    until = env.t_g if length is None else length - 1
    free = _free(env)
    reserved = _Reserved(env)
    paths: dict[int, list[Cell]] = {}
    for i, path in enumerate(written[:-1]):
        paths[i] = [tuple(c) for c in path]  # type: ignore[misc]
        reserved.add(paths[i])
    starts = {i: [env.robots[i].start] for i in range(k, env.n)}
    if k:
        starts[k - 1] = [tuple(c) for c in written[-1]]  # type: ignore[misc]
        if len(starts[k - 1]) - 1 > until:
            return None
    rest = sorted(starts)
    # A robot with no route around the finished paths alone has none in any order (each order
    # only adds robots to go around): no order needs trying.
    alone = {i: _route(env, env.robots[i], free, reserved, starts[i], until) for i in rest}
    if any(route is None for route in alone.values()):
        return None
    # Robot k first (its earliest arrival), then every other order: a later robot may need to pass first.
    for order in itertools.islice(itertools.permutations(rest), orders):
        trial = _Reserved(env)
        trial.occupied, trial.swaps = reserved.occupied.copy(), {t: set(m) for t, m in reserved.swaps.items()}
        found = dict(paths)
        for n, i in enumerate(order):
            # The first robot of an order goes around the finished paths only: its route alone.
            route = alone[i] if n == 0 else _route(env, env.robots[i], free, trial, starts[i], until)
            if route is None:
                break
            found[i] = route
            trial.add(route)
        else:
            end = length if length is not None else max(len(p) for p in found.values())
            if any(len(p) > end for p in found.values()):
                continue
            result = tuple(tuple(p + [p[-1]] * (end - len(p))) for _, p in sorted(found.items()))
            # The reward machine's Boolean verdict (what check_plan's "safe" is, without explaining).
            if illegal_plan(env, result) is None and (
                not check or bool(reward_machine(env).satisfied(trace(result))[0])
            ):
                return result
    return None


def priority_orders(env: MultiRobotEnv, limit: int = _MAX_ORDERS) -> list[tuple[int, ...]]:
    """The priority orders :func:`plan` tries, robot indices from 0, highest priority first.

    Earliest deadline first (ties by number), then every other order in lexicographic order when
    there are at most four robots, else seeded random orders; ``limit`` orders at most.

    Args:
        env: The environment.
        limit: How many orders at most.
    """
    first = tuple(sorted(range(env.n), key=lambda i: (env.robots[i].hi, i)))
    out = [first]
    if env.n <= 4:
        out += [p for p in itertools.permutations(range(env.n)) if p != first]
    else:
        rng = np.random.default_rng(env.n)
        seen = {first}
        for _ in range(20 * limit):
            p = tuple(int(i) for i in rng.permutation(env.n))
            if p not in seen:
                seen.add(p)
                out.append(p)
            if len(out) >= limit:
                break
    return out[:limit]


def plan(env: MultiRobotEnv) -> Paths | None:
    """A safe plan (each robot's earliest arrival in the first priority order that works), or ``None``.

    Args:
        env: The environment.
    """
    for order in priority_orders(env):
        found = _plan_in_order(env, order, None)
        if found is not None:
            return found
    return None


def diverse_plans(env: MultiRobotEnv, k: int, *, seed: int = 0, tries: int | None = None) -> list[Paths]:
    """Up to ``k`` distinct safe plans: :func:`plan`'s first, then random orders, arrivals and routes.

    Args:
        env: The environment.
        k: How many plans to return at most.
        seed: Seed of the random choices (same seed, same plans).
        tries: Random attempts; defaults to ``20·k``.

    Returns:
        Distinct plans; empty when :func:`plan` finds none.
    """
    first = plan(env)
    if first is None or k <= 0:
        return []
    plans, seen = [first], {first}
    rng = np.random.default_rng(seed)
    for _ in range(tries if tries is not None else 20 * k):
        if len(plans) >= k:
            break
        found = _plan_in_order(env, [int(i) for i in rng.permutation(env.n)], rng)
        if found is not None and found not in seen:
            seen.add(found)
            plans.append(found)
    return plans


def generate(
    rng: np.random.Generator,
    *,
    level: str = "train",
    ranges: LevelSpec | None = None,
) -> MultiRobotEnv:
    """Draw an environment the planner solves.

    Robots, side and obstacles are uniform in the level's ranges; the starts, goals and
    obstacles are distinct cells drawn uniformly. Each robot's timing follows path planning
    (paper V-D1) around the obstacles: ``Tg ~ U[ceil(1.2·max t_min), 40]``, then per robot
    ``hi ~ U[t_min, Tg]`` and ``lo ~ U[0, t_min]``. A draw with an unreachable goal, a too long
    shortest path, or no plan from :func:`plan` (the robots
    block each other) is redrawn, so every environment drawn has a safe plan the planner finds.

    Args:
        rng: The random generator.
        level: One of :data:`LEVELS`; stored on the environment.
        ranges: Ranges to draw from instead of the level's (the level name is still stored).

    Raises:
        ConfigError: The level is unknown, the ranges are empty or do not fit on the map, or
            10,000 draws in a row had no plan.
    """
    if ranges is None:
        if level not in LEVELS:
            raise ConfigError(f"multi-robot planning has the levels {', '.join(LEVELS)}, not {level!r}")
        ranges = LEVELS[level]
    for name, (lo, hi), least in (
        ("robots", ranges.robots, 2),
        ("size", ranges.size, 2),
        ("obstacles", ranges.obstacles, 0),
    ):
        if lo < least or lo > hi:
            raise ConfigError(f"`{name}` must be a range lo..hi with {least} <= lo <= hi, got {lo}..{hi}")
    if ranges.robots[1] > MAX_ROBOTS:
        raise ConfigError(f"`robots` may be at most {MAX_ROBOTS}, got {ranges.robots[1]}")
    if ranges.obstacles[1] + 2 * ranges.robots[1] > ranges.size[0] ** 2:
        raise ConfigError(
            f"{ranges.robots[1]} robots and {ranges.obstacles[1]} obstacles do not fit on a "
            f"{ranges.size[0]}×{ranges.size[0]} map"
        )
    for _ in range(_MAX_DRAWS):
        n = int(rng.integers(ranges.robots[0], ranges.robots[1] + 1))
        side = int(rng.integers(ranges.size[0], ranges.size[1] + 1))
        k = int(rng.integers(ranges.obstacles[0], ranges.obstacles[1] + 1))
        flat = rng.choice(side * side, size=k + 2 * n, replace=False)
        cells = [(int(c) % side, int(c) // side) for c in flat]
        starts, goals, obs = cells[:n], cells[n : 2 * n], tuple(sorted(cells[2 * n :]))
        t_mins = [pp.shortest_distance(side, side, s, g, obs) for s, g in zip(starts, goals, strict=True)]
        if any(t is None for t in t_mins):
            continue
        t_min = [int(t) for t in t_mins if t is not None]
        if math.ceil(1.2 * max(t_min)) > pp.MAX_TG:
            continue
        t_g = int(rng.integers(math.ceil(1.2 * max(t_min)), pp.MAX_TG + 1))
        robots = tuple(
            Robot(
                start=s,
                goal=g,
                t_min=t,
                lo=int(rng.integers(0, t + 1)),
                hi=int(rng.integers(t, t_g + 1)),
            )
            for s, g, t in zip(starts, goals, t_min, strict=True)
        )
        env = MultiRobotEnv(width=side, height=side, obstacles=obs, robots=robots, t_g=t_g, level=level)
        if plan(env) is not None:
            return env
    raise ConfigError(f"no draw of {_MAX_DRAWS:,} had a plan; the ranges leave the robots too little room")

"""An independent float64 re-implementation of PROBLEM.md's cost, written
route by route with plain Python and numpy, used to check the JAX code."""

from __future__ import annotations

import math

import numpy as np


def corner_xy(center, r, k):
    sx, sy = [(-1, -1), (1, -1), (1, 1), (-1, 1)][k]
    return np.array([center[0] + sx * r, center[1] + sy * r], np.float64)


def lanes(r, w):
    return max(2, math.ceil(2 * r / w - 1e-6))


def exit_xy(center, r, w, k, z):
    """Trace the sweep lane by lane and return where it ends."""
    s = 2 * r
    n_lanes = lanes(r, w)
    start = corner_xy(center, r, k)
    # along: direction of the lanes; across: direction of the steps between lanes.
    along = np.array([1.0, 0.0]) if z == 0 else np.array([0.0, 1.0])
    across = np.array([0.0, 1.0]) if z == 0 else np.array([1.0, 0.0])
    centre = np.asarray(center, np.float64)
    along_sign = 1.0 if (centre - start) @ along > 0 else -1.0
    across_sign = 1.0 if (centre - start) @ across > 0 else -1.0
    p = start.copy()
    for lane in range(n_lanes):
        p = p + along_sign * s * along
        along_sign = -along_sign
        if lane < n_lanes - 1:
            p = p + across_sign * (s / (n_lanes - 1)) * across
    return p


def route_cost(start, route, centers, half_sizes, w, return_to_start, home=None):
    """Tour length of one agent from ``start`` to ``home`` (None: the start):
    ``route`` is a list of (area, corner, pattern), possibly empty."""
    pos = np.asarray(start, np.float64)
    total = 0.0
    for j, k, z in route:
        c, r = centers[j], half_sizes[j]
        total += np.linalg.norm(pos - corner_xy(c, r, k)) + (lanes(r, w) + 1) * 2 * r
        pos = exit_xy(c, r, w, k, z)
    if return_to_start:
        total += np.linalg.norm(pos - np.asarray(start if home is None else home, np.float64))
    return total


def routes_from_decisions(m, area, corner, pattern):
    routes = [[] for _ in range(m)]
    for t in range(len(area)):
        routes[t % m].append((int(area[t]), int(corner[t]), int(pattern[t])))
    return routes


def solution_costs(agents, centers, half_sizes, w, return_to_start, area, corner, pattern, homes=None):
    """Per-agent costs of a decision-order solution, float64 (``homes`` None: the starts)."""
    agents = np.asarray(agents, np.float64)
    homes = agents if homes is None else np.asarray(homes, np.float64)
    centers = np.asarray(centers, np.float64)
    half_sizes = np.asarray(half_sizes, np.float64)
    routes = routes_from_decisions(len(agents), area, corner, pattern)
    return np.array(
        [route_cost(agents[a], routes[a], centers, half_sizes, w, return_to_start, homes[a])
         for a in range(len(agents))]
    )


def instance_costs(instance, solution):
    """Per-agent float64 costs of one unpadded ``problem.Instance``'s solution,
    homes included (reads the arrays only)."""
    return solution_costs(
        instance.agents, instance.centers, instance.half_sizes, float(instance.swath),
        bool(instance.return_to_start), np.asarray(solution.area), np.asarray(solution.corner),
        np.asarray(solution.pattern), homes=instance.homes,
    )



def instance_makespan(instance, solution):
    """PROBLEM.md's makespan of one unpadded instance's solution, float64:
    ``max_a (ready[a] + tour[a])`` from :func:`instance_costs`' tours."""
    ready = np.asarray(instance.ready, np.float64)
    return float(np.max(ready + instance_costs(instance, solution)))


def instance_rank(instance, solution):
    """What the instance's objective ranks plans by, float64: ``(total,)``
    under ``"sum"``, ``(makespan, total)`` under ``"makespan"`` (compare tuples)."""
    total = float(np.sum(instance_costs(instance, solution)))
    return (total,) if instance.objective == "sum" else (instance_makespan(instance, solution), total)

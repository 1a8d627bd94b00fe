"""The two navigation rules of seed 001, section V, on a topological graph.

For a Goto action with goal node g, from an origin whose location category has the
representative node o (the first node listed with that category):

- *stuck*:  b(i, j, loc) = p(stuck) if s'_j is at the origin's location, else 0;
- *reach*:  b(i, j, loc) = max(0, p(g) - phi(d_j)) if s'_j is on the shortest path from o to g
  (the goal itself has d = 0 and gets p(g)), else 0, where d_j is the path length from node j
  to the goal and phi(d) = k d^power.

The origin node itself is left to *stuck*: reach *adds* its weight to the origin's own
categories (which only happens when the origin is the goal, or for a merged origin) and *sets*
the others; rules then ``normalise`` the row. Several nodes may share a category (their
weights add up). A merged origin (several location categories) gets the average over its
categories of (stuck + reach) from each: stuck puts p(stuck)/k on each of its k categories and
reach adds 1/k of each category's path weights.
"""

from __future__ import annotations

import heapq

import numpy as np

from layers.kb.scenario import NavGraph


def shortest_path(graph: NavGraph, start: str, goal: str) -> tuple[list[str], dict[str, float]] | None:
    """Dijkstra: the node sequence start..goal and each path node's distance to the goal.

    Ties are broken by the order nodes are listed in, so the result is deterministic.
    Returns None when the goal cannot be reached.
    """
    order = {n.name: k for k, n in enumerate(graph.nodes)}
    adj: dict[str, list[tuple[str, float]]] = {n.name: [] for n in graph.nodes}
    for e in graph.edges:
        adj[e.a].append((e.b, e.length_m))
        adj[e.b].append((e.a, e.length_m))
    dist = {start: 0.0}
    prev: dict[str, str] = {}
    heap = [(0.0, order[start], start)]
    done: set[str] = set()
    while heap:
        d, _, n = heapq.heappop(heap)
        if n in done:
            continue
        done.add(n)
        if n == goal:
            break
        for m, length in sorted(adj[n], key=lambda x: order[x[0]]):
            nd = d + length
            if m not in dist or nd < dist[m] - 1e-12:
                dist[m] = nd
                prev[m] = n
                heapq.heappush(heap, (nd, order[m], m))
    if goal not in done:
        return None
    path = [goal]
    while path[-1] != start:
        path.append(prev[path[-1]])
    path.reverse()
    total = dist[goal]
    return path, {n: total - dist[n] for n in path}


def reach_weights(
    graph: NavGraph, categories: tuple[str, ...], origin: str, goal: str, p_goal: float, k: float, power: float
) -> tuple[np.ndarray, np.ndarray] | str:
    """The reach rule's weights over ``categories`` and the mask of entries it writes.

    Returns a problem text instead when the origin has no node or the goal cannot be reached.
    """
    w = np.zeros(len(categories))
    written = np.zeros(len(categories), dtype=bool)
    start = graph.node_of(origin)
    if start is None:
        return f"location '{origin}' has no navigation node"
    found = shortest_path(graph, start.name, goal)
    if found is None:
        return f"goal '{goal}' cannot be reached from node '{start.name}'"
    path, to_goal = found
    for name in path:
        if name == start.name and name != goal:
            continue
        weight = p_goal if name == goal else max(0.0, p_goal - k * to_goal[name] ** power)
        c = categories.index(graph.node(name).category)
        w[c] += weight
        written[c] = True
    return w, written

"""Multi-target routing (``targets.routing = "cvrp"``): which targets each OEM collects on its
first trip, and in which order, as a capacitated vehicle-routing problem (OR-Tools).

The paper reduces routing away: an OEM with room collects the nearest free target next
(III-F2). Here every OEM is a vehicle of capacity ``oems.cargo_capacity`` that starts where
the OEM stands and ends at the drop-off; a target is a stop of demand 1; arcs cost their
path lengths (um). The objective is the total length plus the longest route (a span cost,
so that the OEMs, which travel at once, share the work). A target that no route can take
(more targets than seats) is dropped at a penalty above any route and served later by the
paper's rule. The search is deterministic: OR-Tools' first solution, then greedy descent
to a local optimum, with no time limit.
"""

from __future__ import annotations

import itertools

import numpy as np
from ortools.constraint_solver import pywrapcp, routing_enums_pb2

UNREACHABLE_UM = 10**9  # an arc without a path


def plan_routes(start_to_target_um: np.ndarray, target_to_target_um: np.ndarray,
                target_to_dropoff_um: np.ndarray, capacity: int) -> list[list[int]]:
    """Each OEM's ordered targets (at most ``capacity``); inf entries: no path."""
    n_oems, n_targets = np.shape(start_to_target_um)
    if n_oems == 0 or n_targets == 0:
        return [[] for _ in range(n_oems)]
    # nodes: the OEMs' starts (0..n-1), the targets (n..n+m-1), the drop-off (n+m)
    size = n_oems + n_targets + 1
    cost = np.zeros((size, size))
    targets = slice(n_oems, n_oems + n_targets)
    cost[:n_oems, targets] = start_to_target_um
    cost[targets, targets] = target_to_target_um
    cost[targets, -1] = target_to_dropoff_um
    cost[:, :n_oems] = np.inf  # nothing leads back to a start
    cost[-1, :-1] = np.inf  # nor on from the drop-off
    cost[:n_oems, -1] = 0  # an OEM with no target goes nowhere
    arcs = np.where(np.isfinite(cost), np.round(cost), UNREACHABLE_UM).astype(np.int64)
    dropoff = size - 1
    manager = pywrapcp.RoutingIndexManager(size, n_oems, list(range(n_oems)), [dropoff] * n_oems)
    routing = pywrapcp.RoutingModel(manager)

    def arc_cost(from_index: int, to_index: int) -> int:
        return int(arcs[manager.IndexToNode(from_index), manager.IndexToNode(to_index)])

    transit = routing.RegisterTransitCallback(arc_cost)
    routing.SetArcCostEvaluatorOfAllVehicles(transit)
    routing.AddDimension(transit, 0, UNREACHABLE_UM * size, True, "length")
    routing.GetDimensionOrDie("length").SetGlobalSpanCostCoefficient(1)

    def demand(from_index: int) -> int:
        return 1 if n_oems <= manager.IndexToNode(from_index) < dropoff else 0

    seats = routing.RegisterUnaryTransitCallback(demand)
    routing.AddDimensionWithVehicleCapacity(seats, 0, [capacity] * n_oems, True, "cargo")
    penalty = int(UNREACHABLE_UM)
    for node in range(n_oems, dropoff):
        routing.AddDisjunction([manager.NodeToIndex(node)], penalty)
    parameters = pywrapcp.DefaultRoutingSearchParameters()
    parameters.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    # greedy descent ends at a local optimum by itself: no time limit, which would make the
    # answer depend on the machine's speed (guided local search found nothing better on 10
    # OEMs x 10 targets in 18x the time)
    parameters.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GREEDY_DESCENT)
    solution = routing.SolveWithParameters(parameters)
    routes: list[list[int]] = [[] for _ in range(n_oems)]
    if solution is None:
        return routes
    for oem in range(n_oems):
        index = routing.Start(oem)
        while not routing.IsEnd(index):
            node = manager.IndexToNode(index)
            if n_oems <= node < dropoff:
                routes[oem].append(node - n_oems)
            index = solution.Value(routing.NextVar(index))
        # a route over an arc without a path is no route: its targets stay free
        legs = [oem] + [n_oems + t for t in routes[oem]] + [dropoff]
        if any(arcs[a, b] >= UNREACHABLE_UM for a, b in itertools.pairwise(legs)):
            routes[oem] = []
    return routes

"""Table-I metrics (IV-C) as pure functions of a run record; no rig needed."""

from __future__ import annotations

from typing import Any

FAILURE_CAUSES = (
    "oem_out_of_fov",
    "unreachable_destination",
    "non_observable_oem",
    "fov_blocked_by_oem",
    "unstable_path_planning",
)


def table_one_metrics(record: dict[str, Any]) -> dict[str, Any]:
    """Metrics of one run, rates in percent as in Table I.

    ``record`` needs ``oems`` (each with ``outcome``, ``failure_cause`` and
    ``displacement_um``), ``pathfinding`` (``queries``, ``failures``) and
    ``task_time_s``. Speed of OEMs is total displacement over task time; speed
    per OEM divides it by the number of OEMs.
    """
    oems = record["oems"]
    n = len(oems)
    successes = sum(1 for oem in oems if oem["outcome"] == "success")
    failure_rates = {cause: 0.0 for cause in FAILURE_CAUSES}
    for oem in oems:
        cause = oem.get("failure_cause")
        if oem["outcome"] != "success" and cause is not None:
            failure_rates[cause] = failure_rates.get(cause, 0.0) + 100.0 / n
    queries = record["pathfinding"]["queries"]
    failures = record["pathfinding"]["failures"]
    # the rig's truth; a real rig has none, and vision may take debris for one more OEM
    known = [oem["displacement_um"] for oem in oems if oem["displacement_um"] is not None]
    displacement_mm = sum(known) / 1000.0
    time_s = float(record["task_time_s"])
    speed = displacement_mm / time_s if time_s > 0 else 0.0
    measured = bool(known) or not oems
    return {
        "task_success_rate": round(100.0 * successes / n, 6) if n else 0.0,
        "task_failure_rate": round(100.0 * (n - successes) / n, 6) if n else 0.0,
        "failure_rates": {k: round(v, 6) for k, v in failure_rates.items()},
        "pathfinding_success_rate": round(100.0 * (queries - failures) / queries, 6)
        if queries else 0.0,
        "displacement_mm": round(displacement_mm, 6) if measured else None,
        "time_s": round(time_s, 6),
        "speed_of_oems_mm_s": round(speed, 9) if measured else None,
        "speed_per_oem_mm_s": round(speed / n, 9) if n else 0.0,
        "out_of_fov_confirmed": _out_of_fov_confirmed(oems),
        "tracking_accuracy": (record.get("vision") or {}).get("tracking_accuracy"),
    }


def _out_of_fov_confirmed(oems: list[dict[str, Any]]) -> dict[str, int]:
    """How many ``oem_out_of_fov`` decisions the rig's truth confirms (OEM truly outside the camera).

    OEMs without ``truth_at_failure`` (records of real rigs) are not counted.
    """
    decided = [oem for oem in oems if oem.get("failure_cause") == "oem_out_of_fov"
               and oem.get("truth_at_failure") is not None]
    confirmed = sum(1 for oem in decided if not oem["truth_at_failure"]["in_camera"])
    return {"decided": len(decided), "confirmed": confirmed}

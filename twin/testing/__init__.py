"""The planner-testing kit (issue 13): benchmark maps and, to come, strategies and invariants."""

"""The planner-testing kit: hypothesis strategies, invariants and ``check_planner``.

    from twin.testing import check_planner
    print(check_planner("my_package.planners:Fancy", examples=200))

or, from the command line, the kit's suite as a pytest run (this package's plugin)::

    pytest --oemtwin-planner=my_package.planners:Fancy --oemtwin-examples=200

Needs hypothesis (``pip install "oemtwin[kit]"``).
"""

from twin.testing.check import CheckReport, PlannerCheckFailed, check_planner

__all__ = ["CheckReport", "PlannerCheckFailed", "check_planner"]

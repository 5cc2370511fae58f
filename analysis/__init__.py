"""Pure functions of run records: Table-I metrics and tables."""

from analysis.metrics import FAILURE_CAUSES, table_one_metrics
from analysis.table import table_csv, table_markdown, table_rows

__all__ = ["FAILURE_CAUSES", "table_csv", "table_markdown", "table_one_metrics", "table_rows"]

"""Studies over many runs: myopic against horizon (:mod:`~planner.studies.comparison`) and
seeded Monte Carlo campaigns (:mod:`~planner.studies.montecarlo`)."""

from .campaign_summary import MonteCarloSummary, SeriesStats
from .comparison import DEFAULT_TARGET_AREA, PlanningTimes, TeamComparison, compare_results, format_table, planning_times
from .montecarlo import CampaignMismatchError, montecarlo, run_seed

__all__ = [
    "DEFAULT_TARGET_AREA",
    "TeamComparison",
    "PlanningTimes",
    "planning_times",
    "compare_results",
    "format_table",
    "MonteCarloSummary",
    "SeriesStats",
    "CampaignMismatchError",
    "montecarlo",
    "run_seed",
]

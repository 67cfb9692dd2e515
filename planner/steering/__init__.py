"""Steering: where every UAV flies next.

* :mod:`~planner.steering.kinematics`: constant-speed, turn-limited moves and the
  turn-compliant keep-out rule;
* :mod:`~planner.steering.myopic`: the paper's gradient step, all teams in one compiled call;
* :mod:`~planner.steering.horizon_nlp` and :mod:`~planner.steering.horizon`: the
  receding-horizon NLP and the planner that re-solves it every step.
"""

from .horizon import HorizonPlan, RecedingHorizonPlanner
from .myopic import GRADIENTS, MyopicPlan, MyopicPlanner

__all__ = ["GRADIENTS", "HorizonPlan", "MyopicPlan", "MyopicPlanner", "RecedingHorizonPlanner"]

"""The thesis' control law (chapter 2 and the safety suite of 3.2), pure numpy: no I/O, no
clocks. Flight (``AgentController``) and the simulator (``Law`` on a batch) run the same code.

Modules, one job each: ``params`` (ControlParams, SafetyParams), ``gradient`` ([5]-[8], memory,
normalisation), ``formation`` ([9], [15], [16], [24], 2.3.2), ``barriers`` (Table 1, [17]),
``obstacles`` (virtual box, modes, jump map [12], algorithm 1/2 avoidance), ``safety`` (3.2 v1/v2,
speed clamp), ``graph`` ([1], lambda_2, [14]), ``law`` (one tick of everything), ``agent``
(the per-agent façade), ``layout`` (array conventions).
"""

from companion.control.agent import AgentCommand, AgentController, NeighbourObs
from companion.control.barriers import BARRIER_FUNCTIONS, barrier_function, make_barrier
from companion.control.formation import FORMATION_KINDS, formation_offsets, rotated_offsets
from companion.control.graph import (algebraic_connectivity, all_to_all, convergence_radius,
                                     laplacian, range_graph)
from companion.control.law import Law, LawState, StepResult
from companion.control.params import NORMALISATIONS, ControlParams, SafetyParams

__all__ = [
    "AgentCommand", "AgentController", "NeighbourObs", "BARRIER_FUNCTIONS", "barrier_function",
    "make_barrier", "FORMATION_KINDS", "formation_offsets", "rotated_offsets",
    "algebraic_connectivity", "all_to_all", "convergence_radius", "laplacian", "range_graph",
    "Law", "LawState", "StepResult", "NORMALISATIONS", "ControlParams", "SafetyParams",
]

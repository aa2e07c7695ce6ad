"""Battery-disassembly task simulation (the paper's real-world section, simulated): a workcell
of packs, bolt layouts, a mobile base that lands off its command and localises with noise, the
arm aimed by closed-form IK (from a camera's relative view or from the measured base), contacts
by :class:`~robkinet.collision.AmmrChecker` (the arm and the base against the packs, the arm
against itself), and Tasks 1–3 with completion rates and failure causes.

Modules: :mod:`.workcell` (packs, layouts, base rules, the packs as a collision scene), :mod:`.arm`
(IK branches, feasibility, contacts, the judge), :mod:`.planner` (base decisions,
bolt groups, area order), :mod:`.tasks` (error model, episodes), :mod:`.report` (the
``robkinet reproduce tasks`` run), :mod:`.figures` (matplotlib, lazily).
"""

from .arm import CAUSES, CONTACT_KINDS, ArmModel
from .planner import BasePlanner, order_areas, path_length
from .report import TASK_EPISODES, reproduce_tasks, run_task, write_rows
from .tasks import TASKS, Episode, TaskConfig, load_sampler, make_episode, run_episode, summarize
from .workcell import LAYOUT_KINDS, Pack, Workcell, layout_points

__all__ = [
    "CAUSES", "CONTACT_KINDS", "ArmModel",
    "BasePlanner", "order_areas", "path_length", "TASK_EPISODES", "reproduce_tasks", "run_task",
    "write_rows", "TASKS", "Episode", "TaskConfig", "load_sampler", "make_episode", "run_episode",
    "summarize", "LAYOUT_KINDS", "Pack", "Workcell", "layout_points",
]

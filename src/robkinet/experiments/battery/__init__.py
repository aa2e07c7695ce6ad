"""Battery-disassembly task simulation (the paper's real-world section, simulated): a workcell
of packs, bolt layouts, a mobile base that lands off its command and localises with noise, the
arm aimed by closed-form IK (from a camera's relative view or from the measured base), capsule
collisions against the packs, and Tasks 1–3 with completion rates and failure causes.

Modules: :mod:`.workcell` (packs, layouts, base rules), :mod:`.collision` (capsule–box
distance), :mod:`.arm` (IK branches, feasibility, the judge), :mod:`.planner` (base decisions,
bolt groups, area order), :mod:`.tasks` (error model, episodes), :mod:`.report` (the
``robkinet reproduce tasks`` run), :mod:`.figures` (matplotlib, lazily).
"""

from .arm import CAUSES, ArmModel
from .collision import arm_clearance, arm_points, box_sdf, capsule_box_distance
from .planner import BasePlanner, order_areas, path_length
from .report import TASK_EPISODES, reproduce_tasks, run_task, write_rows
from .tasks import TASKS, Episode, TaskConfig, load_sampler, make_episode, run_episode, summarize
from .workcell import LAYOUT_KINDS, Pack, Workcell, layout_points

__all__ = [
    "CAUSES", "ArmModel", "arm_clearance", "arm_points", "box_sdf", "capsule_box_distance",
    "BasePlanner", "order_areas", "path_length", "TASK_EPISODES", "reproduce_tasks", "run_task",
    "write_rows", "TASKS", "Episode", "TaskConfig", "load_sampler", "make_episode", "run_episode",
    "summarize", "LAYOUT_KINDS", "Pack", "Workcell", "layout_points",
]

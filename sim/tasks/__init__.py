"""The tabletop tasks: randomised scenes, PDDL goals, expert solutions and physics success checks.

    from sim.tasks import get_task, TASKS
    task = get_task("stack_blocks")
    scene = task.scene(seed)              # a SceneSpec (poses, colours, distractors from the seed)
    task.goal(scene)                      # [planner.Literal]
    task.solution(scene)                  # the expert's symbolic solution [planner.Action]
    task.success(world)                   # goal holds in sim.predicates.true_atoms(world.snapshot())
    random_composition(seed)              # a seeded composition of 2-4 goal atoms, named random-v1-<seed>
"""
from sim.tasks.base import SETTLE, SceneVariation, Task, TaskError, nominal_plan, plan_for, settled_world
from sim.tasks.library import TASKS, composition_names, get_task, task_names
from sim.tasks.random_compositions import CURRENT_VERSION, RandomComposition, random_composition

__all__ = ["Task", "TaskError", "TASKS", "get_task", "task_names", "composition_names", "plan_for",
           "nominal_plan", "settled_world", "SETTLE", "SceneVariation", "random_composition", "RandomComposition",
           "CURRENT_VERSION"]

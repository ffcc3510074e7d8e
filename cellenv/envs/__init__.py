"""Gymnasium environments of cellenv (registered on ``import cellenv``).

* ``cellenv/CellMigration-v0`` — :class:`CellMigrationEnv`: steer the cell to a target by its
  surface-tension pattern (``gymnasium.make("cellenv/CellMigration-v0")`` after ``import cellenv``,
  or ``gymnasium.make("cellenv:cellenv/CellMigration-v0")`` without it).
* ``cellenv/FlowNavigation-v0`` — :class:`cellenv.envs.flow_navigation.FlowNavigationEnv`: the same
  task while an unobserved external flow pushes the cell.
* ``cellenv/ShapeControl-v0`` — :class:`cellenv.envs.shape_control.ShapeControlEnv`: hold a target
  l = 2 shape near the origin (remeshing on).
* ``cellenv/SelfPolarizingCell-v0`` — :class:`cellenv.envs.self_polarizing.SelfPolarizingCellEnv`: a
  cell that polarizes by itself (membrane-bound regulator) steered to a target by a weak added tension.
* ``cellenv/PoreCrossing-v0`` — :class:`cellenv.envs.pore_crossing.PoreCrossingEnv`: get the cell through a
  pore narrower than itself (a seeded :class:`solver.Pore` wall), by polarizing and elongating it.
* ``cellenv/Maze-v0`` — :class:`cellenv.envs.maze.MazeEnv`: find the way through a seeded perfect maze
  (``solver.Grid`` walls) seeing only the walls around the cell (range finder) and the target.
"""
from cellenv.envs.cell_migration import CellMigrationEnv
from cellenv.envs.forksafe import ensure_fork_safe_numba
from cellenv.envs.presets import ENV_PRESETS, env_preset

ENV_ID = "cellenv/CellMigration-v0"
MAX_EPISODE_STEPS = 400            # 80 τ of simulated time at the default 0.2 τ per action

__all__ = ["CellMigrationEnv", "ENV_ID", "ENV_PRESETS", "MAX_EPISODE_STEPS", "ensure_fork_safe_numba",
           "env_preset", "register_envs"]


def register_envs() -> None:
    """Register the cellenv environments with gymnasium (idempotent)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="cellenv.envs.cell_migration:CellMigrationEnv",
                           max_episode_steps=MAX_EPISODE_STEPS)
    from cellenv.envs import flow_navigation as fn
    if fn.ENV_ID not in gymnasium.registry:
        gymnasium.register(id=fn.ENV_ID, entry_point="cellenv.envs.flow_navigation:FlowNavigationEnv",
                           max_episode_steps=fn.MAX_EPISODE_STEPS, reward_threshold=fn.REWARD_THRESHOLD)
    from cellenv.envs import shape_control as sc
    if sc.ENV_ID not in gymnasium.registry:
        gymnasium.register(id=sc.ENV_ID, entry_point="cellenv.envs.shape_control:ShapeControlEnv",
                           max_episode_steps=sc.MAX_EPISODE_STEPS, reward_threshold=sc.REWARD_THRESHOLD)
    from cellenv.envs import self_polarizing as sp
    if sp.ENV_ID not in gymnasium.registry:
        gymnasium.register(id=sp.ENV_ID, entry_point="cellenv.envs.self_polarizing:SelfPolarizingCellEnv",
                           max_episode_steps=sp.MAX_EPISODE_STEPS, reward_threshold=sp.REWARD_THRESHOLD)
    from cellenv.envs import pore_crossing as pc
    if pc.ENV_ID not in gymnasium.registry:
        gymnasium.register(id=pc.ENV_ID, entry_point="cellenv.envs.pore_crossing:PoreCrossingEnv",
                           max_episode_steps=pc.MAX_EPISODE_STEPS, reward_threshold=pc.REWARD_THRESHOLD)
    from cellenv.envs import maze as mz
    if mz.ENV_ID not in gymnasium.registry:
        gymnasium.register(id=mz.ENV_ID, entry_point="cellenv.envs.maze:MazeEnv",
                           max_episode_steps=mz.MAX_EPISODE_STEPS, reward_threshold=mz.REWARD_THRESHOLD)

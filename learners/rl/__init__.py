"""Deep-RL baselines (issue 18; docs/rl.md): gymnasium environments of the project's tasks, registered on import
as ``ocp_snam/Dungeon-v0`` (:mod:`learners.rl.dungeon_env`). Needs the ``[rl]`` extra (gymnasium,
stable-baselines3, sb3-contrib)."""

from gymnasium.envs.registration import register, registry

if "ocp_snam/Dungeon-v0" not in registry:
    register(id="ocp_snam/Dungeon-v0", entry_point="learners.rl.dungeon_env:DungeonEnv")

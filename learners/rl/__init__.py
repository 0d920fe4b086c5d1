"""Deep-RL baselines (issue 18; docs/rl.md): gymnasium environments of the project's two tasks, registered on
import as ``ocp_snam/Ring-v0`` (:mod:`learners.rl.ring_env`) and ``ocp_snam/Dungeon-v0``
(:mod:`learners.rl.dungeon_env`), on a shared base (:mod:`learners.rl.base`). Needs the ``[rl]`` extra
(gymnasium, stable-baselines3, sb3-contrib)."""

from gymnasium.envs.registration import register, registry

for _id, _entry in (("ocp_snam/Ring-v0", "learners.rl.ring_env:RingEnv"),
                    ("ocp_snam/Dungeon-v0", "learners.rl.dungeon_env:DungeonEnv")):
    if _id not in registry:
        register(id=_id, entry_point=_entry)

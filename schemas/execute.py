"""The execute artifact: grasps carried out by a simulated ShadowHand on a table (PyBullet).

    episodes/episodes.parquet   one row per episode (EPISODE_COLUMNS): grasp_model's generated grasps and
                                the test split's own grasps on the same (object, action), scripted
    rollouts/<policy>-<shard>.mcap  every episode's frames (joints, targets, efforts, palm and object poses,
                                contacts, script phase), JSON channels with Foxglove schemas
                                (stages/execute/rollouts.py reads them back)
    policy/policy.safetensors   the learned residual policy (policy_timesteps > 0; stages/execute/policy.py)
    previews/<action>.png       frame strips of scripted episodes, successes and failures
    metrics.json                success, MPJPE (cm), FOL (cm) overall / per source / action / category,
                                the infeasible-on-table share (scripted: generated_*, data_*; the
                                policy on the generated grasps: ppo_generated_*), script vs policy
                                on val grasps (val_script_success, val_ppo_success), PPO's training

The object's own frame is ingest's; the world's z is up with the table's top at z = 0.
"""
from __future__ import annotations

from schemas.outputs import File, Table

EPISODES_TABLE = "episodes/episodes.parquet"
ROLLOUTS = "rollouts/{policy}-{shard:05d}.mcap"
POLICY_WEIGHTS = "policy/policy.safetensors"
PREVIEWS = "previews"

POLICIES = ("script", "ppo")

EPISODE_COLUMNS = {
    "episode_id": "string",
    "object_id": "string", "category": "string",
    "action": "string",
    "source": "string",              # "generated" | "data" (grasp_model's source)
    "policy": "string",              # one of POLICIES (ppo: the generated grasps only)
    "grasp_row": "int32",            # row in grasp_model's params.npy
    "feasible": "bool",              # some stable pose keeps the target hand clear of the table
    "placement": "int16",            # which stable pose (−1: infeasible, not run)
    "success": "bool",
    "lifted_m": "float32",           # NaN when not run
    "touching_at_end": "bool",
    "part_contact_s": "float32",
    "max_move_m": "float32",
    "mpjpe_cm": "float32",
    "fol_cm": "float32",
    "shard": "int32",                # rollouts/<policy>-<shard>.mcap holds its frames
}
NAN_ALLOWED = ("lifted_m", "part_contact_s", "max_move_m", "mpjpe_cm", "fol_cm")

OUTPUTS = (
    Table(EPISODES_TABLE, EPISODE_COLUMNS, nan_allowed=NAN_ALLOWED),
    File("rollouts/*.mcap"),
    File(POLICY_WEIGHTS, optional=True),                # policy_timesteps > 0
    File(f"{PREVIEWS}/*.png", optional=True),
)

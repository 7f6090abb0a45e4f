"""The window batch: the one data structure that training, probes and planners read.

`jepax.data.windows.WindowDataset` yields one window per item as a dict of tensors; the default
collate stacks them into a batch with these keys (B batch, T = history + 1 rows, H = history,
K = NUM_SLOTS object slots, A = chunk * action_dim = 25):

    pixels       uint8   (B, T, S, S, 3)  RGB frames of rows t-H+1 .. t+1 (S = image size)
    action       float32 (B, H, A)        action[:, i] is the chunk of 5 env actions (5-D each,
                                          flattened time-major) applied at row i, leading from
                                          row i to row i+1; raw values in [-1, 1]
    obj_tokens   float32 (B, T, K, 527)   object tokens [G | e | R | t], normalized with the
                                          training-split statistics; zeros in unoccupied slots
    ee_token     float32 (B, T, 13)       effector token [R | t | opening], normalized
    slot_mask    bool    (B, K)           True where the slot holds an object
    pose_target  float32 (B, T, 85)       6 x [R, t] + effector [R, t, opening] (the Regress /
                                          Fut-* target), same normalization as the tokens
    pose_mask    bool    (B, 85)          False on the dimensions of unoccupied slots
    episode      int64   (B,)             global episode id (row of the manifest's episode table)
    config       int64   (B,)             configuration id (index into manifest["configs"])
    row          int64   (B,)             row index, within its episode, of the first window row

For the `shuffle` arm the dataset substitutes obj_tokens, ee_token, slot_mask, pose_target and
pose_mask from a fixed partner episode (same relative position); pixels and actions stay true.

The run layout (``train.window_run=k`` > 1, built by ``jepax.data.runs``) carries the same
windows with each distinct frame once: ``pixels`` is replaced by

    frames       uint8   (F, S, S, 3)     the distinct frames of the batch's runs of consecutive
                                          windows (F = B + H x runs, instead of B x T)
    frame_index  int64   (B, T)           frames[frame_index[b, t]] is row t of window b

and every other key is as above (per window). ``jepax.data.runs.as_windows`` gathers it back.
"""

from __future__ import annotations

WINDOW_KEYS = (
    "pixels",
    "action",
    "obj_tokens",
    "ee_token",
    "slot_mask",
    "pose_target",
    "pose_mask",
    "episode",
    "config",
    "row",
)
RUN_KEYS = ("frames", "frame_index")
"""The keys that replace ``pixels`` in the run layout."""
PRIVILEGED_KEYS = ("obj_tokens", "ee_token", "slot_mask", "pose_target", "pose_mask")

ACTION_DIM = 5
"""Environment action [dx, dy, dz, dyaw, gripper] in [-1, 1]."""
CHUNK = 5
"""Environment steps per model row (5 x 50 ms = 250 ms)."""
CHUNK_ACTION_DIM = ACTION_DIM * CHUNK

"""A small synthetic window dataset for tests and benchmarks of the training stack.

It yields exactly the window dict of ``jepax.data.batch`` (same keys, dtypes and shapes) from a
toy but self-consistent world: up to K square objects on a plane, the first pushed by the
planar part of the action, rendered as coloured squares. It is not a stand-in for the corpus
(``jepax.data``); it exists so that model and training tests run in seconds without MuJoCo.
"""

from __future__ import annotations

import torch
from torch.utils.data import Dataset

from jepax.data.batch import ACTION_DIM, CHUNK, CHUNK_ACTION_DIM
from jepax.state.schema import (
    EE_TOKEN_DIM,
    GEOM_DIM,
    NUM_SLOTS,
    OBJ_TOKEN_DIM,
    POS_DIM,
    POSE_TARGET_DIM,
    ROT_DIM,
)


class SyntheticWindows(Dataset):
    """In-memory windows of a toy pushing world (deterministic given ``seed``).

    Args:
        num_windows: dataset length.
        image_size: S, frame side in pixels.
        history: H; windows have T = H + 1 rows.
        seed: seed of the generator.
    """

    def __init__(
        self, num_windows: int = 32, image_size: int = 32, history: int = 3, seed: int = 0
    ) -> None:
        g = torch.Generator().manual_seed(seed)
        N, S, H, K = num_windows, image_size, history, NUM_SLOTS
        T = H + 1
        n_obj = torch.randint(1, K + 1, (N,), generator=g)
        slot_mask = torch.arange(K)[None] < n_obj[:, None]  # (N, K)
        action = torch.rand(N, H, CHUNK_ACTION_DIM, generator=g) * 2 - 1
        # Object 0 moves by the mean planar command of each chunk; the others stay put.
        step = action.view(N, H, CHUNK, ACTION_DIM)[..., :2].mean(2) * 0.3  # (N, H, 2)
        start = torch.rand(N, K, 2, generator=g) * 1.2 - 0.6
        pos = start[:, None].repeat(1, T, 1, 1)  # (N, T, K, 2)
        pos[:, 1:, 0] = start[:, None, 0] + step.cumsum(1)
        pos = pos.clamp(-0.9, 0.9)
        geom = torch.randn(N, K, GEOM_DIM, generator=g)
        extent = torch.rand(N, K, 3, generator=g) * 0.5 + 0.5
        rot = torch.eye(3).flatten().expand(N, T, K, ROT_DIM)
        t3 = torch.cat([pos, torch.zeros(N, T, K, 1)], dim=-1)  # (N, T, K, 3)
        obj = torch.cat(
            [
                geom[:, None].expand(N, T, K, GEOM_DIM),
                extent[:, None].expand(N, T, K, 3),
                rot,
                t3,
            ],
            dim=-1,
        )
        obj = obj * slot_mask[:, None, :, None]  # zeros in unoccupied slots, as the corpus
        opening = torch.rand(N, T, 1, generator=g)
        ee = torch.cat([torch.eye(3).flatten().expand(N, T, ROT_DIM), t3[:, :, 0], opening], -1)
        pose = torch.cat([obj[..., GEOM_DIM + 3 :].reshape(N, T, K * (ROT_DIM + POS_DIM)), ee], -1)
        pose_mask = torch.cat(
            [slot_mask.repeat_interleave(ROT_DIM + POS_DIM, dim=1), torch.ones(N, EE_TOKEN_DIM)],
            dim=1,
        ).bool()
        # Render each occupied object as a square in its own colour.
        colours = torch.rand(K, 3, generator=g) * 200 + 55
        grid = (torch.arange(S) + 0.5) / S * 2 - 1
        yy, xx = torch.meshgrid(grid, grid, indexing="ij")
        inside = ((xx[None, None, None] - pos[..., 0, None, None]).abs() < 0.15) & (
            (yy[None, None, None] - pos[..., 1, None, None]).abs() < 0.15
        )  # (N, T, K, S, S)
        inside = inside & slot_mask[:, None, :, None, None]
        img = torch.full((N, T, S, S, 3), 20.0)
        for k in range(K):
            img = torch.where(inside[:, :, k, ..., None], colours[k], img)
        assert obj.shape == (N, T, K, OBJ_TOKEN_DIM) and pose.shape == (N, T, POSE_TARGET_DIM)
        self.data = {
            "pixels": img.to(torch.uint8),
            "action": action.float(),
            "obj_tokens": obj.float(),
            "ee_token": ee.float(),
            "slot_mask": slot_mask,
            "pose_target": pose.float(),
            "pose_mask": pose_mask,
            "episode": torch.arange(N, dtype=torch.int64),
            "config": (torch.arange(N) % 2).to(torch.int64),
            "row": torch.zeros(N, dtype=torch.int64),
        }

    def __len__(self) -> int:
        return self.data["pixels"].shape[0]

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[i] for k, v in self.data.items()}


# ---------------------------------------------------------------- toy jobs for Stages.parallel


class ToyCommand:
    """A stand-in for a `jepax.commands.Command` in tests of ``jepax.stages.Stages`` (module
    level, so a spawned job process can unpickle it). Its "config" is the overrides list:
    ``["ok", <file>]`` writes the file with this process's pid and torch thread count;
    ``["sleep", <file>, <s>]`` writes its pid, then sleeps (a stop signal interrupts it);
    ``["fail", <msg>[, <file>]]`` raises ``SystemExit(msg)`` (once ``<file>`` exists, up to
    60 s: after another job has started); ``["kill"]`` kills this process with
    SIGKILL (a job gone without a word)."""

    def configure(self, overrides: list[str]) -> list[str]:
        return list(overrides)

    def line(self, overrides: list[str]) -> str:
        return " ".join(["toy", *overrides])

    def __call__(self, argv: list[str]) -> None:
        import os
        import time
        from pathlib import Path

        kind, *rest = argv
        if kind == "fail":
            for _ in range(600 if len(rest) > 1 else 0):  # wait for another job to have started
                if Path(rest[1]).exists():
                    break
                time.sleep(0.1)
            raise SystemExit(rest[0])
        if kind == "kill":
            import signal

            os.kill(os.getpid(), signal.SIGKILL)
        Path(rest[0]).write_text(f"{os.getpid()} {torch.get_num_threads()}")
        if kind == "sleep":
            time.sleep(float(rest[1]))


toy_command = ToyCommand()


def toy_job(stages, name: str, argv: list[str]) -> str:
    """One stage ``name`` running ``toy_command(argv)``; returns ``name``."""
    stages.run(name, None, toy_command, argv)
    return name


def toy_chain(stages, name: str, *argvs: list[str]) -> str:
    """Stages ``name-0``, ``name-1``, ... running ``toy_command`` on each argv in turn."""
    for k, argv in enumerate(argvs):
        stages.run(f"{name}-{k}", None, toy_command, argv)
    return name

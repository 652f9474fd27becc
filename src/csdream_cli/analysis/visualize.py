"""Figure 8: what do s and c encode? Reconstructions from both, from one, and imagined in s-space.

Rows, for one trajectory:

1. ground truth o_t;
2. reconstruction p(ô_t | h^s, s, h^c, c) from the posterior;
3. from c only: the s-features zeroed, p(ô_t | 0, 0, h^c, c);
4. from s only: the c-features zeroed, p(ô_t | h^s, s, 0, 0);
5. open-loop imagination in the s-space: the posterior of the first ``context`` steps, then the
   task-relevant prior p(ŝ_t | h^s_t) driven by the recorded actions, decoded with c zeroed.

For a world model without a task-irrelevant branch (the ``rssm`` baseline) rows 3 and 4 are left out.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

ROW_NAMES = {
    "truth": "ground truth",
    "joint": "reconstruction (h^s, s, h^c, c)",
    "c_only": "from c only (s zeroed)",
    "s_only": "from s only (c zeroed)",
    "imagined": "imagined in s-space (c zeroed)",
}


def _to_uint8(images: torch.Tensor) -> np.ndarray:
    return (images.clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()


@torch.no_grad()
def reconstruction_rows(world_model: Any, image: np.ndarray, action: np.ndarray, context: int = 5,
                        device: torch.device | str = "cpu") -> dict[str, np.ndarray]:
    """Every row of Figure 8 for one trajectory: ``name -> uint8 [T, H, W, C]``."""
    world_model.eval()
    img = torch.from_numpy(image[None]).to(device)
    act = torch.from_numpy(action[None]).to(device)
    is_first = torch.zeros(img.shape[:2], dtype=torch.bool, device=device)
    is_first[:, 0] = True
    post, _ = world_model.observe(world_model.encode(img), act, is_first)
    rows = {"truth": image, "joint": _to_uint8(world_model.decode(world_model.decoder_features(post)))[0]}
    has_c = world_model.task_irrelevant_features(post) is not None
    if has_c:
        rows["c_only"] = _to_uint8(world_model.decode(world_model.decoder_features(post, zero_s=True)))[0]
        rows["s_only"] = _to_uint8(world_model.decode(world_model.decoder_features(post, zero_c=True)))[0]
    context = max(1, min(context, img.shape[1]))
    state = {k: v[:, context - 1] for k, v in post.items()}
    imagined = [{k: v[:, t] for k, v in post.items()} for t in range(context)]
    for t in range(context, img.shape[1]):
        prior = world_model.img_step(state, act[:, t])
        state = {**state, **prior}
        imagined.append(state)
    stacked = {k: torch.stack([s[k] for s in imagined], 1) for k in imagined[0]}
    rows["imagined"] = _to_uint8(world_model.decode(world_model.decoder_features(stacked, zero_c=has_c)))[0]
    return rows


def grid_rows(rows: dict[str, np.ndarray], timesteps: list[int]) -> list[list[np.ndarray]]:
    """The rows of the PNG grid at the selected timesteps."""
    return [[row[t] for t in timesteps] for row in rows.values()]


def side_by_side_frames(rows: dict[str, np.ndarray], pad: int = 2) -> list[np.ndarray]:
    """One video frame per timestep with every row's image next to each other."""
    frames = []
    length = min(len(r) for r in rows.values())
    for t in range(length):
        parts = []
        for row in rows.values():
            parts.append(row[t])
            parts.append(np.full((row.shape[1], pad, 3), 255, np.uint8))
        frames.append(np.concatenate(parts[:-1], axis=1))
    return frames

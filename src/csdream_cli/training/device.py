"""``--device auto|cpu|cuda``: CUDA when present, never required."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from ..errors import CsdreamError


def resolve_device(name: str) -> torch.device:
    """Map a device name to a ``torch.device``; asking for a missing GPU is a clear error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise CsdreamError(
                f"--device {name} was requested but no CUDA GPU is available to torch {torch.__version__}; "
                "use --device cpu or --device auto"
            )
        index = int(name.split(":")[1]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise CsdreamError(f"--device {name}: only {torch.cuda.device_count()} CUDA device(s) present")
        return torch.device(name)
    if name == "mps":
        if not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
            raise CsdreamError("--device mps was requested but MPS is not available; use --device cpu")
        return torch.device("mps")
    if name == "cpu":
        return torch.device("cpu")
    raise CsdreamError(f"unknown device '{name}'; use auto, cpu, cuda, cuda:N or mps")


def batch_to_device(batch: Mapping[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    """numpy arrays -> tensors on ``device`` as they are (frames stay uint8 and are normalised
    there). For CUDA the host tensors are pinned so the copies are asynchronous DMA transfers."""
    pin = device.type == "cuda"
    out = {}
    for key, value in batch.items():
        tensor = torch.from_numpy(np.ascontiguousarray(value))
        out[key] = tensor.pin_memory().to(device, non_blocking=True) if pin else tensor.to(device)
    return out

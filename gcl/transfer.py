"""Host-to-device copies that do not wait for the device.

``tensor.to("cuda")`` of an ordinary (pageable) CPU tensor synchronises the CUDA stream: the host
waits until every kernel queued before it has run. At a GCL iteration boundary the curricula's
small copies (slot indices, latents, returns, a teacher's minibatch order) run beside the agents'
PPO updates on the same stream, so each such copy waited for a queued minibatch step.
:func:`to_device` stages the tensor in page-locked memory and copies it asynchronously instead:
the copy is ordered on the stream like any kernel, and the host goes on at once. The staging
buffer comes from PyTorch's caching host allocator, which keeps it until the copy is done.
"""

from __future__ import annotations

import torch


def to_device(tensor: torch.Tensor, device: torch.device | str | None, dtype: torch.dtype | None = None,
              copy: bool = False) -> torch.Tensor:
    """``tensor.to(device, dtype, copy=copy)``, without a stream sync when it copies a CPU tensor to a CUDA device.

    The result is the same as ``Tensor.to``'s (the same values, dtype and device; ``tensor`` itself
    where nothing changes, unless ``copy``); only the host does not wait. ``device=None`` keeps the
    tensor's device.
    """
    device = tensor.device if device is None else torch.device(device)
    if device.type == "cuda" and tensor.device.type == "cpu":  # a new tensor whatever ``copy``
        return tensor.pin_memory().to(device, dtype, non_blocking=True)
    return tensor.to(device, dtype, copy=copy)

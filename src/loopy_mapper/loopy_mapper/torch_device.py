"""The torch device a node runs on: the one asked for where this machine has it, else the CPU with the reason,
so that a `cuda` preset or `-p device:=cuda` on a machine without a GPU is a logged error, not a crash at the
first tensor."""
from __future__ import annotations

import torch


def default_device() -> str:
    return 'cuda' if torch.cuda.is_available() else 'cpu'


def resolve_device(requested: str) -> tuple[str, str | None]:
    """(device to use, error message or None)."""
    try:
        device = torch.device(requested)
    except (RuntimeError, TypeError) as e:
        return 'cpu', f'device {requested!r} is not a torch device ({e}); running on the CPU'
    if device.type == 'cuda' and not torch.cuda.is_available():
        return 'cpu', f'device {requested!r} asked for, but torch sees no CUDA GPU here; running on the CPU'
    if device.type == 'cuda' and (device.index or 0) >= torch.cuda.device_count():
        return 'cpu', f'device {requested!r} asked for, but torch sees {torch.cuda.device_count()} GPU(s); ' \
                      'running on the CPU'
    if device.type not in ('cpu', 'cuda'):
        return 'cpu', f'device {requested!r} is not supported (cpu or cuda); running on the CPU'
    return str(device), None

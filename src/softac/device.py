"""Which torch devices this machine can train on, checked before a run directory is made."""

from __future__ import annotations

import os

import torch

from softac.schema import ConfigError

# Accelerators torch reaches through a module with is_available() / device_count().
_ACCELERATORS = {"cuda": "CUDA GPU", "xpu": "Intel XPU"}


def _count(kind: str) -> int:
    if kind == "mps":
        return int(torch.backends.mps.is_available())
    module = getattr(torch, kind, None)
    return module.device_count() if module is not None and module.is_available() else 0


def valid_devices() -> list[str]:
    """The values of ``run.device`` that work on this machine with this torch build."""
    out = ["cpu"]
    for kind in ("cuda", "xpu", "mps"):
        n = _count(kind)
        if n:
            out += [kind] + ([f"{kind}:{i}" for i in range(n)] if kind != "mps" else [])
    return out


def _why_not(kind: str, index: int | None) -> str | None:
    """Why ``kind:index`` cannot be used here, or None when it can."""
    if kind == "cpu":
        return None if index in (None, 0) else "the CPU is one device, cpu (or cpu:0)"
    if kind == "mps":
        if not torch.backends.mps.is_built():
            return f"this torch build ({torch.__version__}) has no MPS (Apple GPU) support"
        if not torch.backends.mps.is_available():
            return "MPS is not available on this machine (it needs macOS 12.3+ on Apple silicon)"
        return None if index in (None, 0) else "MPS is one device, mps (or mps:0)"
    if kind in _ACCELERATORS:
        name = _ACCELERATORS[kind]
        if kind == "cuda" and torch.version.cuda is None and torch.version.hip is None:
            return f"this torch build ({torch.__version__}) has no CUDA support"
        n = _count(kind)
        if n == 0:
            return f"no {name} is visible to torch (check the driver and CUDA_VISIBLE_DEVICES)" if kind == "cuda" \
                else f"no {name} is visible to torch"
        if index is not None and index >= n:
            return f"there {'is' if n == 1 else 'are'} {n} {name}{'' if n == 1 else 's'} here ({kind}:0" \
                   + (f" to {kind}:{n - 1})" if n > 1 else ")")
        return None
    # meta, lazy, vulkan, ...: torch knows them, but networks and a replay buffer cannot train there.
    return f"{kind} is a torch device type softac does not train on"


def memory_bytes(device: torch.device) -> int | None:
    """The memory a replay, a learner's nets or env workers on ``device`` allocate from: the machine's RAM, or
    the GPU's; None where unknown."""
    try:
        if device.type == "cuda":
            return torch.cuda.get_device_properties(device).total_memory
        if device.type == "cpu":
            return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError, RuntimeError):  # no sysconf (Windows), no such GPU
        pass
    return None


def check_device(name: str) -> None:
    """Raise ConfigError, in one line, when torch cannot train on ``name`` here: what was asked, why it is not
    available, and the devices that are."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        lower = str(name).lower()
        hint = " (an NVIDIA GPU is cuda)" if lower in ("gpu", "nvidia") else \
            " (device names are lower case)" if lower != name and lower.split(":")[0] in ("cpu", "cuda", "mps", "xpu") \
            else ""
        why = f"not a torch device{hint}"
    else:
        why = _why_not(device.type, device.index)
    if why is not None:
        raise ConfigError(f"run.device={name!r}: {why}; valid here: {', '.join(valid_devices())}")

"""The precision of GAIL's matrix products (``GailConfig.matmul_dtype``) on a given device.

bfloat16 products pay only where the hardware multiplies bfloat16 natively: Ampere and later CUDA cards,
and CPUs with AMX tiles or AVX-512 BF16 (where oneDNN's bfloat16 GEMM runs several times faster than its
float32 one). Elsewhere they are emulated and slower, so ``auto`` keeps float32 there.
"""

from __future__ import annotations

import torch


def native_bfloat16(device: torch.device | str) -> bool:
    """Whether ``device`` multiplies bfloat16 matrices natively."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_capability(device)[0] >= 8
    if device.type == "cpu":
        cpu = torch.cpu
        return bool(getattr(cpu, "_is_amx_tile_supported", lambda: False)()
                    or getattr(cpu, "_is_avx512_bf16_supported", lambda: False)())
    return False


def matmul_dtype(name: str, device: torch.device | str) -> torch.dtype:
    """The torch dtype of ``GailConfig.matmul_dtype`` ``name`` on ``device``."""
    if name == "float32":
        return torch.float32
    if name == "bfloat16":
        return torch.bfloat16
    if name == "auto":
        return torch.bfloat16 if native_bfloat16(device) else torch.float32
    raise ValueError(f"matmul_dtype must be 'float32', 'bfloat16' or 'auto', got {name!r}")

"""Matmul precision of the learner: `trpo.fvp_matmul` / `trpo.value_matmul` resolved to a dtype.

"auto" takes bfloat16 only where the CPU multiplies it natively (AMX tiles or AVX-512 BF16):
elsewhere oneDNN emulates it and a bfloat16 matmul is several times slower than float32's.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from uavbs.config import TRPOConfig

if TYPE_CHECKING:  # torch is imported where it is used: the driver of a grid needs none
    import torch

MatmulChoice = str  # "float32" | "bfloat16" | "auto" (validated by TRPOConfig)


def native_bfloat16() -> bool:
    """True where this CPU has AMX tiles or AVX-512 BF16 (torch's own cpuinfo probe)."""
    import torch

    cpu = torch.cpu
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(cpu, name, lambda: False)()) for name in probes)


def resolve_matmul(choice: MatmulChoice, native: bool | None = None) -> str:
    """The precision that `choice` runs at here: "float32" or "bfloat16"."""
    if choice == "auto":
        return "bfloat16" if (native_bfloat16() if native is None else native) else "float32"
    if choice not in ("float32", "bfloat16"):
        raise ValueError(f"matmul precision {choice!r}: expected float32, bfloat16 or auto")
    return choice


def low_dtype(resolved: str) -> torch.dtype | None:
    """The dtype of the low-precision matmuls, None for plain float32."""
    import torch

    return torch.bfloat16 if resolved == "bfloat16" else None


def uses_auto(cfg: TRPOConfig) -> bool:
    """True if `cfg` leaves a matmul precision to the CPU."""
    return "auto" in (cfg.fvp_matmul, cfg.value_matmul)


def auto_note() -> str:
    """One line for the progress log: what `auto` resolves to on this machine, and why."""
    native = native_bfloat16()
    why = "it has AMX or AVX-512 BF16" if native else "no AMX or AVX-512 BF16: bfloat16 is emulated"
    return (
        f"trpo matmul precision auto runs {resolve_matmul('auto', native)} on this machine ({why}); "
        "each learner resolves it where it runs and records it (trpo_fvp_matmul, trpo_value_matmul)"
    )

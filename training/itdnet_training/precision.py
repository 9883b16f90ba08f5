"""Which precision a run trains in: measured on the machine at hand, never assumed.

The CPUs this project runs on change from machine to machine (reference/TRAINING.md): on one
with AMX-BF16 bf16 autocast trained about 3x faster than fp32; on an AVX2-only EPYC it was
11-19x slower. So bf16 is tried only where the CPU has bf16 instructions (`amx_bf16` or
`avx512_bf16` in /proc/cpuinfo) or the GPU supports it, and chosen only if a few timed steps
run faster than in fp32. The choice and its reason go to the run's log and history.
"""

import time
from collections.abc import Callable
from pathlib import Path

import torch

BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_bf16_flags(cpuinfo: str | None = None) -> list[str]:
    """The bf16 instruction sets the CPU reports (from /proc/cpuinfo, or the text given)."""
    if cpuinfo is None:
        path = Path("/proc/cpuinfo")
        cpuinfo = path.read_text() if path.exists() else ""
    flags = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags.update(line.partition(":")[2].split())
    return [f for f in BF16_FLAGS if f in flags]


def seconds_per_step(step: Callable[[], None], repeats: int) -> float:
    """The fastest of `repeats` timed calls after one warm-up call (the least noisy figure)."""
    step()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        step()
        times.append(time.perf_counter() - started)
    return min(times)


def choose(
    requested: str,
    device: str,
    step: Callable[[bool], None],
    repeats: int = 3,
    flags: list[str] | None = None,
) -> tuple[str, str]:
    """(precision, why): `requested` if it is fp32 or bf16; for auto, bf16 only where the
    hardware has it (`flags`: the CPU's bf16 instruction sets, detected when None) and
    `step(bf16)` (one training step) measures faster."""
    if requested in ("fp32", "bf16"):
        return requested, "requested"
    if requested != "auto":
        raise ValueError(f"unknown precision '{requested}': known are auto, fp32, bf16")
    if device.startswith("cuda"):
        supported = torch.cuda.is_bf16_supported()
        return ("bf16", "the GPU supports bf16") if supported else ("fp32", "the GPU lacks bf16")
    flags = cpu_bf16_flags() if flags is None else flags
    if not flags:
        return "fp32", "the CPU has no bf16 instructions (amx_bf16, avx512_bf16)"
    fp32 = seconds_per_step(lambda: step(False), repeats)
    bf16 = seconds_per_step(lambda: step(True), repeats)
    winner = "bf16" if bf16 < fp32 else "fp32"
    return winner, f"{', '.join(flags)}: a step took {fp32:.3f} s in fp32, {bf16:.3f} s in bf16"

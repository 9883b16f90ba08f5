import time

import pytest

from itdnet_training.precision import choose, cpu_bf16_flags


def test_bf16_flags_are_read_from_cpuinfo():
    cpuinfo = "processor : 0\nflags : fpu avx2 avx512f amx_bf16 amx_tile\n\nprocessor : 1\nflags : fpu avx2\n"
    assert cpu_bf16_flags(cpuinfo) == ["amx_bf16"]
    assert cpu_bf16_flags("flags : fpu sse2 avx2 fma\n") == []


def test_auto_precision_is_fp32_without_bf16_instructions_and_never_times_a_step():
    calls = []
    precision, why = choose("auto", "cpu", calls.append, flags=[])
    assert precision == "fp32" and "no bf16 instructions" in why and calls == []


@pytest.mark.parametrize(("bf16_seconds", "expected"), [(0.0, "bf16"), (0.02, "fp32")])
def test_auto_precision_takes_the_faster_of_two_timed_steps(bf16_seconds, expected):
    def step(bf16: bool) -> None:
        time.sleep(bf16_seconds if bf16 else 0.01)

    precision, why = choose("auto", "cpu", step, repeats=2, flags=["amx_bf16"])
    assert precision == expected and "fp32" in why and "bf16" in why


def test_a_requested_precision_is_kept_and_an_unknown_one_refused():
    assert choose("bf16", "cpu", lambda bf16: None) == ("bf16", "requested")
    with pytest.raises(ValueError, match="unknown precision 'fp16'"):
        choose("fp16", "cpu", lambda bf16: None)

"""The machine a dataset was collected or a run trained on, for results that must be traced.

Floating-point kernels differ between CPUs (torch's AVX512 ``sqrt`` is not correctly
rounded, numpy dispatches its loops per SIMD level, OpenBLAS per core type), so a
dataset or run that does not reproduce elsewhere is only diagnosable when its files
name the CPU model and the kernel levels the libraries chose.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import torch


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _numpy_simd() -> list[str]:
    """The SIMD extensions numpy's dispatch found on this CPU (empty when unknown)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        try:
            from numpy.core._multiarray_umath import __cpu_features__ as features
        except ImportError:
            return []
    return sorted(name for name, found in features.items() if found)


def _openblas_core() -> str | None:
    """The kernel family numpy's OpenBLAS picked for this CPU (``Haswell``, ``SkylakeX``, ...).

    It changes float64 results of small matrix products: the scripted HandReach expert's
    episodes differ between ``OPENBLAS_CORETYPE=Haswell`` and ``SkylakeX`` on one machine.
    """
    import ctypes

    import numpy as np

    libs_dir = Path(np.__file__).parent.parent / "numpy.libs"
    for lib_path in sorted(libs_dir.glob("*openblas*")):
        try:
            lib = ctypes.CDLL(lib_path)
        except OSError:
            continue
        for name in (
            "scipy_openblas_get_corename64_",
            "scipy_openblas_get_corename",
            "openblas_get_corename64_",
            "openblas_get_corename",
        ):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return fn().decode()
    return None


def machine_description() -> dict:
    """Platform, CPU model, core count and the CPU kernel levels torch and numpy use."""
    try:
        capability = torch.backends.cpu.get_cpu_capability()
    except (AttributeError, RuntimeError):
        capability = None
    simd = _numpy_simd()
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "torch_cpu_capability": capability,
        # numpy's dispatch targets from AVX2 up (the SSE levels every x86_64 CPU has)
        "numpy_simd": [s for s in simd if s.startswith(("AVX2", "FMA3", "AVX512F", "AVX512_"))],
        # reproduce a dataset's checksum elsewhere with OPENBLAS_CORETYPE=<this>
        "openblas_core": _openblas_core(),
    }

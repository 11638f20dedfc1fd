"""Which compiled kernels a bench run uses, and the switches that pick them.

Two sets are timed side by side where ``--baseline`` asks for it:

  new       kernel maps and voxelisation in numba (model/sparse/kernels.py); the
            matches' best columns compiled (registration/match_kernel.py); the SC2
            product as int8 GEMM where AMX is, else packed-bit popcounts (sc2pcr/bits.py);
            the seeds and hypotheses compiled (sc2pcr/fit_kernel.py)
  baseline  the pure-PyTorch maps and voxelisation; torch.max for the best columns; the
            SC2 product as int8 GEMM where AMX is, else the float32 GEMM; torch seeds and
            fits (the implementation before the compiled kernels)

``--cpu-isa`` caps oneDNN and MKL at an instruction set before torch loads (e.g. ``avx2``
on an AMX machine measures what a CPU without AMX gets) and then also keeps the SC2
product off the int8 AMX path.
"""

from __future__ import annotations

import os
import platform
from contextlib import contextmanager

ISAS = {"native": None, "avx2": ("AVX2", "AVX2"), "avx512": ("AVX512_CORE_VNNI", "AVX512")}
VARIANTS = ("new", "baseline")


def apply_isa(isa: str) -> None:
    """Cap oneDNN (``ONEDNN_MAX_CPU_ISA``) and MKL (``MKL_ENABLE_INSTRUCTIONS``).

    Only takes effect before torch is imported, so the CLI calls it first.
    """
    caps = ISAS[isa]
    if caps is not None:
        os.environ["ONEDNN_MAX_CPU_ISA"], os.environ["MKL_ENABLE_INSTRUCTIONS"] = caps


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what the platform says."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _variant_env(variant: str) -> dict[str, str]:
    from integer_ros.model.sparse.kernels import ENV as MAPS_ENV
    from integer_ros.registration.match_kernel import ENV as MATCH_ENV
    from integer_ros.registration.sc2pcr.estimator import (
        SC2_FITS_ENV,
        SC2_KERNEL_ENV,
        amx_available,
    )

    if variant == "new":
        return {MAPS_ENV: "", MATCH_ENV: "", SC2_KERNEL_ENV: "", SC2_FITS_ENV: ""}
    return {MAPS_ENV: "torch", MATCH_ENV: "torch",
            SC2_KERNEL_ENV: "int8" if amx_available() else "float32", SC2_FITS_ENV: "torch"}


@contextmanager
def variant(name: str):
    """Run the block with the kernels of ``name`` (``new`` or ``baseline``)."""
    if name not in VARIANTS:
        raise ValueError(f"kernel variant {name!r}: use one of {', '.join(VARIANTS)}")
    saved = {k: os.environ.get(k) for k in _variant_env(name)}
    os.environ.update(_variant_env(name))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def in_use() -> dict:
    """The kernels the current settings select on the CPU, for the report."""
    import torch

    from integer_ros.model.sparse import kernels
    from integer_ros.registration import match_kernel
    from integer_ros.registration.sc2pcr.estimator import (
        amx_available,
        compiled_fits,
        sc2_kernel,
    )

    maps = kernels.default_backend()
    return {"cpu_model": cpu_model(), "amx": amx_available(),
            "onednn_max_isa": os.environ.get("ONEDNN_MAX_CPU_ISA", "native"),
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "kernel_maps": f"numba {kernels.VERSION}" if maps == "numba" else "pytorch",
            "match_argmax": ("compiled" if match_kernel.compiled(torch.zeros(1, 1))
                             else "torch"),
            "sc2_product": sc2_kernel(torch.device("cpu")),
            "sc2_fits": "compiled" if compiled_fits(torch.device("cpu")) else "torch"}

"""What this machine runs fast: the CPU's instruction sets, probed once, and the precision they call for.

Hosts differ: some have AVX-512 with native bf16 (AVX512-BF16, or AMX-BF16 tiles), others only
AVX2, where bf16 arithmetic is emulated (every bf16 matmul and convolution converts to float32
and back) and a bf16 train step is many times slower than an fp32 one. Everything in csdream that
depends on the CPU reads one :class:`CpuCapabilities`, from :func:`probe`:

- the observe loop's oneDNN linears on packed weights (:mod:`csdream_cli.kernels.sequence_grads`,
  :meth:`CpuCapabilities.packed_linear`);
- ``agent.precision: auto`` (:func:`resolve_precision`): bf16 on CUDA devices that compute it
  natively and on CPUs with native bf16, fp32 otherwise; an explicit ``bf16`` on a CPU without it
  runs, with one :class:`PrecisionWarning` per process naming the reason and the slowdown;
- ``scripts/bench_matrix.sh``'s default precisions (:func:`bench_precisions`) and the CPU line
  ``scripts/test.sh`` prints first (``python -m csdream_cli.hardware``).

The probe honours the two variables that limit the kernels PyTorch picks, so that a developer on
an AVX-512 host can see what an AVX2 host does: ``ATEN_CPU_CAPABILITY`` (ATen's vectorised kernels;
already reflected by ``torch.backends.cpu.get_cpu_capability()``) and ``ONEDNN_MAX_CPU_ISA`` (or
its older name ``DNNL_MAX_CPU_ISA``: oneDNN's matmuls and convolutions). Under
``ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2`` the probe reports no native bf16 and no
oneDNN bf16 linear, whatever the CPU.

Tests inject a machine with :func:`assume` (``with hardware.assume(caps): ...``) rather than
patching globals; :func:`from_cpuinfo` builds one from a ``/proc/cpuinfo`` text and an
environment.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import os
import platform
import sys
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

Precision = Literal["fp32", "bf16"]
RequestedPrecision = Literal["auto", "fp32", "bf16"]
PRECISIONS: tuple[str, ...] = get_args(RequestedPrecision)

#: oneDNN's ISA masks (``dnnl_cpu_isa_t``) by their ``ONEDNN_MAX_CPU_ISA`` names: oneDNN uses an ISA
#: under a limit when the ISA's bits are all within the limit's.
_ONEDNN_ISA_BITS: dict[str, int] = {
    "SSE41": 0x1,
    "AVX": 0x3,
    "AVX2": 0x7,
    "AVX2_VNNI": 0xF,
    "AVX2_VNNI_2": 0x1F,
    "AVX512_CORE": 0x27,
    "AVX512_CORE_VNNI": 0x67,
    "AVX512_CORE_BF16": 0xE7,
    "AVX10_1_512": 0x1EF,
    "AVX512_CORE_FP16": 0x1EF,
    "AVX10_1_512_AMX": 0xFEF,
    "AVX512_CORE_AMX": 0xFEF,
    "AVX10_1_512_AMX_FP16": 0x1FEF,
    "AVX512_CORE_AMX_FP16": 0x1FEF,
}
#: ATen's CPU capabilities on x86-64, lowest first (``ATEN_CPU_CAPABILITY`` lower-cases them)
_ATEN_ORDER = ("DEFAULT", "AVX2", "AVX512")

#: what emulated bf16 costs on a CPU without native bf16, measured on a 2-core AMD EPYC with AVX2
#: only (PyTorch 2.13, 1 thread, bf16 under autocast): a 512x512 matmul 36.6 GFLOP/s in fp32, 0.7 in
#: bf16 (52x); forward + backward of a 1024-row Linear(1024, 1024) 247 ms vs 5.85 s (24x), of a
#: 16-row Linear(1536, 1536) as in the observe loop 27 ms vs 220 ms (8x), of a 4x4 stride-2
#: convolution 32 -> 64 channels on [128, 32, 32, 32] 323 ms vs 3.9 s (12x)
EMULATED_BF16_SLOWDOWN = "its matmuls and convolutions run 8-50x slower than in fp32 (measured on an AVX2-only AMD EPYC)"


class PrecisionWarning(UserWarning):
    """bf16 was asked for where it is emulated: the run works, many times slower than in fp32."""


@dataclass(frozen=True)
class CpuCapabilities:
    """The CPU features csdream's kernel choices depend on, with the limits set on PyTorch's kernels.

    ``flags`` are the CPU's feature flags as ``/proc/cpuinfo`` names them (``avx2``, ``avx512f``,
    ``avx512_bf16``, ``amx_bf16``, ...); ``torch_capability`` is ATen's kernel level
    (``torch.backends.cpu.get_cpu_capability()``, which follows ``ATEN_CPU_CAPABILITY``);
    ``onednn_max_isa`` is ``ONEDNN_MAX_CPU_ISA`` upper-cased (``None``: unset, oneDNN's own choice);
    ``onednn`` says whether this PyTorch build has oneDNN (``torch.backends.mkldnn.is_available()``).
    """

    model: str = "unknown CPU"
    flags: frozenset[str] = frozenset()
    torch_capability: str = "DEFAULT"
    onednn_max_isa: str | None = None
    aten_cpu_capability: str | None = None
    onednn: bool = True

    def has(self, flag: str) -> bool:
        """Whether the CPU reports ``flag`` (a ``/proc/cpuinfo`` name)."""
        return flag in self.flags

    def onednn_allows(self, isa: str) -> bool:
        """Whether ``ONEDNN_MAX_CPU_ISA`` lets oneDNN use ``isa`` (a name of :data:`_ONEDNN_ISA_BITS`).
        An unset limit, ``ALL``, ``DEFAULT`` or a name this table does not know limits nothing."""
        limit = _ONEDNN_ISA_BITS.get(self.onednn_max_isa or "")
        if limit is None:
            return True
        bits = _ONEDNN_ISA_BITS[isa]
        return bits & limit == bits

    @property
    def aten_avx512(self) -> bool:
        """ATen's vectorised kernels run at the AVX-512 level."""
        return self.torch_capability.upper() == "AVX512" and self.has("avx512f")

    @property
    def native_bf16(self) -> bool:
        """bf16 arithmetic in hardware, usable by both oneDNN and ATen: AMX-BF16 or AVX512-BF16,
        with neither ``ONEDNN_MAX_CPU_ISA`` nor ``ATEN_CPU_CAPABILITY`` holding the kernels below them."""
        amx = self.has("amx_bf16") and self.onednn_allows("AVX512_CORE_AMX")
        avx512 = self.has("avx512_bf16") and self.onednn_allows("AVX512_CORE_BF16")
        return (amx or avx512) and self.aten_avx512

    @property
    def bf16_unit(self) -> str:
        """The hardware that runs bf16 natively (``AMX-BF16``, ``AVX512-BF16``), or ``""``."""
        if not self.native_bf16:
            return ""
        return "AMX-BF16" if self.has("amx_bf16") and self.onednn_allows("AVX512_CORE_AMX") else "AVX512-BF16"

    @property
    def bf16_limit(self) -> str:
        """Why bf16 is not native here, in words; ``""`` where it is."""
        if self.native_bf16:
            return ""
        if not (self.has("amx_bf16") or self.has("avx512_bf16")):
            return "this CPU has no AVX512-BF16 or AMX-BF16"
        limits = [f"ONEDNN_MAX_CPU_ISA={self.onednn_max_isa}"] if self.onednn_max_isa and not (
            self.onednn_allows("AVX512_CORE_BF16")) else []
        if not self.aten_avx512:
            limits.append(f"ATEN_CPU_CAPABILITY={self.aten_cpu_capability}" if self.aten_cpu_capability
                          else f"torch's CPU capability {self.torch_capability}")
        return f"this CPU's bf16 units are held back by {' and '.join(limits) or 'the kernel limits'}"

    def packed_linear(self, dtype_name: str) -> bool:
        """Whether oneDNN's linear on packed weights (``mkldnn._reorder_linear_weight``) has a kernel
        for ``dtype_name`` (``"float32"`` / ``"bfloat16"``) here: float32 wherever the build has
        oneDNN; bfloat16 needs AVX512BW/VL/DQ or AVX-NE-CONVERT (PyTorch's check), at an ISA that
        ``ONEDNN_MAX_CPU_ISA`` allows."""
        if not self.onednn:
            return False
        if dtype_name == "float32":
            return True
        if dtype_name == "bfloat16":
            avx512 = all(self.has(f) for f in ("avx512bw", "avx512vl", "avx512dq")) and self.onednn_allows("AVX512_CORE")
            ne_convert = self.has("avx_ne_convert") and self.onednn_allows("AVX2_VNNI_2")
            return avx512 or ne_convert
        return False

    def summary(self) -> str:
        """One line for logs: ``cpu: AMD EPYC; avx2 yes; avx512f no; ...; torch capability AVX2``."""

        def yes(flag: str) -> str:
            return f"{flag} {'yes' if self.has(flag) else 'no'}"

        parts = [f"cpu: {self.model}", *(yes(f) for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16")),
                 f"torch capability {self.torch_capability}"]
        if self.aten_cpu_capability:
            parts.append(f"ATEN_CPU_CAPABILITY={self.aten_cpu_capability}")
        if self.onednn_max_isa:
            parts.append(f"ONEDNN_MAX_CPU_ISA={self.onednn_max_isa}")
        parts.append(f"native bf16 {'yes (' + self.bf16_unit + ')' if self.native_bf16 else 'no'}")
        return "; ".join(parts)


def from_cpuinfo(
    cpuinfo: str, environ: Mapping[str, str], torch_capability: str, onednn: bool = True
) -> CpuCapabilities:
    """The capabilities described by a ``/proc/cpuinfo`` text (its first processor's ``flags`` and
    ``model name``) under the kernel limits in ``environ``. ``torch_capability`` is ATen's level
    (``torch.backends.cpu.get_cpu_capability()``, which already follows the variable); an
    ``ATEN_CPU_CAPABILITY`` in ``environ`` lowers it, as in ATen, and never lifts ATen's kernels
    above the flags (:attr:`CpuCapabilities.aten_avx512` needs ``avx512f``)."""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            if fields:
                break  # the end of the first processor's block
            continue
        fields.setdefault(key.strip(), value.strip())
    flags = frozenset(fields.get("flags", "").split())
    if not flags:  # no /proc/cpuinfo (macOS, Windows) or no flags line: what torch's level implies
        flags = frozenset({"AVX2": {"avx2"}, "AVX512": {"avx2", "avx512f", "avx512bw", "avx512vl", "avx512dq"}}
                          .get(torch_capability.upper(), set()))
    aten_env = environ.get("ATEN_CPU_CAPABILITY") or None
    if aten_env and aten_env.upper() in _ATEN_ORDER and torch_capability.upper() in _ATEN_ORDER:
        level = min(_ATEN_ORDER.index(aten_env.upper()), _ATEN_ORDER.index(torch_capability.upper()))
        torch_capability = _ATEN_ORDER[level]
    onednn_limit = environ.get("ONEDNN_MAX_CPU_ISA") or environ.get("DNNL_MAX_CPU_ISA") or None
    model = fields.get("model name") or fields.get("Model") or platform.processor() or "unknown CPU"
    return CpuCapabilities(model=" ".join(model.split()), flags=flags, torch_capability=torch_capability,
                           onednn_max_isa=onednn_limit.upper() if onednn_limit else None,
                           aten_cpu_capability=aten_env, onednn=onednn)


@functools.cache
def _this_machine() -> CpuCapabilities:
    import torch

    try:
        cpuinfo = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        cpuinfo = ""
    return from_cpuinfo(cpuinfo, os.environ, torch.backends.cpu.get_cpu_capability(),
                        onednn=torch.backends.mkldnn.is_available())


#: machines assumed by :func:`assume`, innermost last, each with the warnings given under it
_ASSUMED: list[tuple[CpuCapabilities, set[str]]] = []
_WARNED: set[str] = set()


def probe() -> CpuCapabilities:
    """This machine's capabilities (read once per process), or the one :func:`assume` sets."""
    return _ASSUMED[-1][0] if _ASSUMED else _this_machine()


@contextlib.contextmanager
def assume(caps: CpuCapabilities) -> Iterator[CpuCapabilities]:
    """Within ``with``, :func:`probe` returns ``caps``: the kernel choices and the precision are
    made as on that machine (for tests: both branches on any host). An assumed machine is another
    machine: the once-per-process warnings are given once more under it."""
    _ASSUMED.append((caps, set()))
    try:
        yield caps
    finally:
        _ASSUMED.pop()


def avx2_only(caps: CpuCapabilities) -> CpuCapabilities:
    """``caps`` as ``ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2`` make it look."""
    level = "AVX2" if caps.torch_capability.upper() in ("AVX2", "AVX512") else caps.torch_capability
    return dataclasses.replace(caps, onednn_max_isa="AVX2", aten_cpu_capability="avx2", torch_capability=level)


def _device_type(device: object) -> str:
    return str(getattr(device, "type", device)).split(":")[0]


def resolve_precision(
    requested: str, device: object, caps: CpuCapabilities, *, cuda_bf16: bool | None = None
) -> tuple[Precision, str]:
    """The precision a run on ``device`` (a ``torch.device`` or its name) computes in, and why.

    ``auto``: bf16 on a CUDA device that computes it natively (``cuda_bf16``; ``None``: ask
    ``torch.cuda.is_bf16_supported(including_emulation=False)``) and on a CPU with native bf16
    (:attr:`CpuCapabilities.native_bf16`), fp32 otherwise. ``fp32`` and ``bf16`` are kept as asked;
    :func:`slow_bf16` says when a ``bf16`` will be slow. Pure given ``caps`` and ``cuda_bf16``.
    """
    if requested not in PRECISIONS:
        raise ValueError(f"precision '{requested}' is not one of {', '.join(PRECISIONS)}")
    kind = _device_type(device)
    if requested == "fp32":
        return "fp32", "agent.precision: fp32"
    if requested == "bf16":
        slow = slow_bf16("bf16", device, caps, cuda_bf16=cuda_bf16)
        return "bf16", "agent.precision: bf16" + (f" ({slow})" if slow else "")
    if kind == "cpu":
        if caps.native_bf16:
            return "bf16", f"auto: this CPU computes bf16 natively ({caps.bf16_unit})"
        return "fp32", f"auto: {caps.bf16_limit}, so bf16 would be emulated"
    if kind == "cuda":
        if _cuda_bf16(cuda_bf16):
            return "bf16", "auto: this CUDA device computes bf16 natively"
        return "fp32", "auto: this CUDA device has no native bf16"
    return "fp32", f"auto: bf16 is not measured on {kind} devices"


def slow_bf16(precision: str, device: object, caps: CpuCapabilities, *, cuda_bf16: bool | None = None) -> str:
    """Why ``precision`` on ``device`` runs emulated, many times slower than fp32, in words; ``""``
    when it does not (fp32, native bf16, or a device this module knows nothing of)."""
    if precision != "bf16":
        return ""
    kind = _device_type(device)
    if kind == "cpu" and not caps.native_bf16:
        return f"{caps.bf16_limit}: bf16 is emulated and {EMULATED_BF16_SLOWDOWN}"
    if kind == "cuda" and not _cuda_bf16(cuda_bf16):
        return "this CUDA device has no native bf16: bf16 is emulated, many times slower than fp32"
    return ""


def _cuda_bf16(known: bool | None) -> bool:
    if known is not None:
        return known
    import torch

    return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported(including_emulation=False))


def choose_precision(requested: str, device: object) -> tuple[Precision, str]:
    """:func:`resolve_precision` on this machine (:func:`probe`), warning once per process
    (:class:`PrecisionWarning`) when the result is an emulated bf16."""
    caps = probe()
    precision, reason = resolve_precision(requested, device, caps)
    slow = slow_bf16(precision, device, caps)
    if slow:
        message = (f"agent.precision: bf16 on {_device_type(device)}: {slow}; "
                   "agent.precision: auto (the default) or fp32 avoids it")
        warned = _ASSUMED[-1][1] if _ASSUMED else _WARNED
        if message not in warned:
            warned.add(message)
            warnings.warn(message, PrecisionWarning, stacklevel=2)
    return precision, reason


def bench_precisions(device: object, caps: CpuCapabilities, *, cuda_bf16: bool | None = None) -> tuple[Precision, ...]:
    """The precisions ``scripts/bench_matrix.sh`` times by default on ``device``: fp32, and bf16
    where it is not emulated (timing emulated bf16 takes many times longer and says nothing about
    the hosts bf16 is for)."""
    return ("fp32",) if slow_bf16("bf16", device, caps, cuda_bf16=cuda_bf16) else ("fp32", "bf16")


def main(argv: list[str] | None = None) -> int:
    """``python -m csdream_cli.hardware``: print this CPU's line (what ``scripts/test.sh`` shows
    first); ``--bench-precisions DEVICE``: the precisions ``bench_matrix.sh`` times by default."""
    parser = argparse.ArgumentParser(prog="python -m csdream_cli.hardware", description=main.__doc__)
    parser.add_argument("--bench-precisions", metavar="DEVICE",
                        help="print the precisions scripts/bench_matrix.sh times on DEVICE (cpu, cuda), space-separated")
    args = parser.parse_args(argv)
    caps = probe()
    if args.bench_precisions:
        precisions = bench_precisions(args.bench_precisions, caps)
        if "bf16" not in precisions:
            print(f"bf16 skipped: {slow_bf16('bf16', args.bench_precisions, caps)}; "
                  "PRECISIONS='fp32 bf16' times it anyway", file=sys.stderr)
        print(" ".join(precisions))
        return 0
    print(caps.summary())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

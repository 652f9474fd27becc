"""The CPU capability probe and the choices read from it: ``agent.precision: auto``, the warning
for emulated bf16, the bench matrix's precisions, and the CPU-sensitive tests rerun with oneDNN
and ATen held to AVX2, so that an AVX-512 host also runs what an AVX2 host does."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import pytest
import torch

from csdream_cli import hardware
from csdream_cli.hardware import CpuCapabilities, PrecisionWarning, from_cpuinfo, resolve_precision

TESTS = Path(__file__).parent
ROOT = TESTS.parent
TINY = str(TESTS / "fixtures" / "tiny.yaml")
#: the variables that hold oneDNN's and ATen's kernels to AVX2
AVX2_LIMITS = {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}


def _cpuinfo(model: str, flags: str) -> str:
    """A two-processor ``/proc/cpuinfo`` text (only the first block is read)."""
    block = f"processor\t: {{n}}\nvendor_id\t: x\nmodel name\t: {model}\nflags\t\t: {flags}\n"
    return block.format(n=0) + "\n" + block.format(n=1).replace(flags, "second_processor_flag")


_BASE = "fpu sse sse2 ssse3 sse4_1 sse4_2 fma avx f16c avx2"
_AVX512 = _BASE + " avx512f avx512dq avx512cd avx512bw avx512vl avx512_vnni"
#: the kinds of host csdream runs on, as their /proc/cpuinfo describes them
EPYC_AVX2 = _cpuinfo("AMD EPYC", _BASE)
SKYLAKE_AVX512 = _cpuinfo("Intel Xeon Gold 6148", _AVX512)  # AVX-512, no bf16
COOPER_LAKE_BF16 = _cpuinfo("Intel Xeon Platinum 8380H", _AVX512 + " avx512_bf16")
SAPPHIRE_RAPIDS_AMX = _cpuinfo("Intel Xeon Platinum 8480+", _AVX512 + " avx512_bf16 amx_bf16 amx_tile amx_int8")


def caps_of(cpuinfo: str, **environ: str) -> CpuCapabilities:
    """The capabilities of a host with this /proc/cpuinfo, under the limits in ``environ``."""
    return from_cpuinfo(cpuinfo, environ, "AVX512" if "avx512f" in cpuinfo else "AVX2")


AVX2_HOST = caps_of(EPYC_AVX2)
AMX_HOST = caps_of(SAPPHIRE_RAPIDS_AMX)


# --------------------------------------------------------------------------- the probe


@pytest.mark.parametrize(("cpuinfo", "native", "unit", "packs_bf16"), [
    (EPYC_AVX2, False, "", False),
    (SKYLAKE_AVX512, False, "", True),
    (COOPER_LAKE_BF16, True, "AVX512-BF16", True),
    (SAPPHIRE_RAPIDS_AMX, True, "AMX-BF16", True),
], ids=["avx2", "avx512", "avx512-bf16", "amx"])
def test_the_probe_reads_native_bf16_and_the_onednn_bf16_linear_from_the_cpu_flags(cpuinfo, native, unit, packs_bf16):
    caps = caps_of(cpuinfo)
    assert caps.native_bf16 is native and caps.bf16_unit == unit
    assert caps.packed_linear("bfloat16") is packs_bf16 and caps.packed_linear("float32")
    assert caps.model == re.search(r"model name\t: (.*)", cpuinfo).group(1)
    assert caps.has("avx2") and not caps.has("second_processor_flag")  # the first processor's flags only
    assert not dataclasses.replace(caps, onednn=False).packed_linear("float32")


def test_oneDNN_and_ATen_held_to_AVX2_make_any_cpu_an_avx2_one():
    held = caps_of(SAPPHIRE_RAPIDS_AMX, **AVX2_LIMITS)
    assert held.flags == AMX_HOST.flags  # the CPU is the same; the kernels are not
    assert not held.native_bf16 and not held.packed_linear("bfloat16") and held.torch_capability == "AVX2"
    assert held == hardware.avx2_only(AMX_HOST)
    assert held.bf16_limit == ("this CPU's bf16 units are held back by ONEDNN_MAX_CPU_ISA=AVX2 and "
                               "ATEN_CPU_CAPABILITY=avx2")
    # either limit alone is enough; the older DNNL_ name counts too; a limit above bf16 keeps it
    assert not caps_of(SAPPHIRE_RAPIDS_AMX, ONEDNN_MAX_CPU_ISA="avx2").native_bf16
    assert not caps_of(SAPPHIRE_RAPIDS_AMX, DNNL_MAX_CPU_ISA="AVX512_CORE").native_bf16
    assert not caps_of(SAPPHIRE_RAPIDS_AMX, ATEN_CPU_CAPABILITY="avx2").native_bf16
    below_amx = caps_of(SAPPHIRE_RAPIDS_AMX, ONEDNN_MAX_CPU_ISA="AVX512_CORE_BF16")
    assert below_amx.native_bf16 and below_amx.bf16_unit == "AVX512-BF16"
    assert caps_of(SAPPHIRE_RAPIDS_AMX, ONEDNN_MAX_CPU_ISA="ALL").bf16_unit == "AMX-BF16"
    # ATEN_CPU_CAPABILITY never lifts ATen above what the CPU has
    assert not caps_of(EPYC_AVX2, ATEN_CPU_CAPABILITY="avx512").aten_avx512


def test_without_proc_cpuinfo_the_flags_are_what_torchs_cpu_capability_implies():
    caps = from_cpuinfo("", {}, "AVX512")
    assert caps.has("avx512f") and caps.has("avx2") and not caps.native_bf16  # bf16 units unknown: not assumed
    assert from_cpuinfo("", {}, "DEFAULT").flags == frozenset()


def test_the_cpu_line_names_the_flags_the_kernel_choices_depend_on():
    assert AVX2_HOST.summary() == ("cpu: AMD EPYC; avx2 yes; avx512f no; avx512_bf16 no; amx_bf16 no; "
                                   "torch capability AVX2; native bf16 no")
    assert caps_of(SAPPHIRE_RAPIDS_AMX).summary().endswith("amx_bf16 yes; torch capability AVX512; native bf16 yes (AMX-BF16)")
    assert caps_of(SAPPHIRE_RAPIDS_AMX, **AVX2_LIMITS).summary().endswith(
        "torch capability AVX2; ATEN_CPU_CAPABILITY=avx2; ONEDNN_MAX_CPU_ISA=AVX2; native bf16 no")


def test_assume_replaces_the_probe_inside_and_restores_it_after():
    real = hardware.probe()
    with hardware.assume(AMX_HOST) as caps:
        assert hardware.probe() is caps is AMX_HOST
        with hardware.assume(AVX2_HOST):
            assert hardware.probe() is AVX2_HOST
        assert hardware.probe() is AMX_HOST
    assert hardware.probe() is real


# --------------------------------------------------------------------------- agent.precision


@pytest.mark.parametrize(("requested", "device", "caps", "cuda_bf16", "expected", "why"), [
    ("auto", "cpu", AMX_HOST, None, "bf16", "auto: this CPU computes bf16 natively (AMX-BF16)"),
    ("auto", "cpu", caps_of(COOPER_LAKE_BF16), None, "bf16", "auto: this CPU computes bf16 natively (AVX512-BF16)"),
    ("auto", "cpu", AVX2_HOST, None, "fp32",
     "auto: this CPU has no AVX512-BF16 or AMX-BF16, so bf16 would be emulated"),
    ("auto", "cpu", caps_of(SKYLAKE_AVX512), None, "fp32",
     "auto: this CPU has no AVX512-BF16 or AMX-BF16, so bf16 would be emulated"),
    ("auto", "cpu", hardware.avx2_only(AMX_HOST), None, "fp32", "auto: this CPU's bf16 units are held back by "
     "ONEDNN_MAX_CPU_ISA=AVX2 and ATEN_CPU_CAPABILITY=avx2, so bf16 would be emulated"),
    ("auto", "cuda", AVX2_HOST, True, "bf16", "auto: this CUDA device computes bf16 natively"),
    ("auto", torch.device("cuda", 1), AMX_HOST, False, "fp32", "auto: this CUDA device has no native bf16"),
    ("auto", "mps", AMX_HOST, None, "fp32", "auto: bf16 is not measured on mps devices"),
    ("fp32", "cpu", AMX_HOST, None, "fp32", "agent.precision: fp32"),
    ("bf16", "cpu", AMX_HOST, None, "bf16", "agent.precision: bf16"),
    ("bf16", "cuda", AVX2_HOST, True, "bf16", "agent.precision: bf16"),
], ids=["amx", "avx512-bf16", "avx2", "avx512-without-bf16", "amx-held-to-avx2", "cuda-bf16", "cuda-without-bf16",
        "mps", "fp32", "bf16-native", "bf16-cuda"])
def test_auto_is_bf16_where_the_hardware_computes_it_natively_and_fp32_elsewhere(
        requested, device, caps, cuda_bf16, expected, why):
    assert resolve_precision(requested, device, caps, cuda_bf16=cuda_bf16) == (expected, why)


def test_an_explicit_bf16_on_a_cpu_without_native_bf16_is_kept_with_the_reason_it_is_slow():
    precision, why = resolve_precision("bf16", "cpu", AVX2_HOST)
    assert precision == "bf16"
    assert why == ("agent.precision: bf16 (this CPU has no AVX512-BF16 or AMX-BF16: bf16 is emulated and its matmuls "
                   "and convolutions run 8-50x slower than in fp32 (measured on an AVX2-only AMD EPYC))")
    with pytest.raises(ValueError, match="^precision 'fp16' is not one of auto, fp32, bf16$"):
        resolve_precision("fp16", "cpu", AVX2_HOST)


def _precision_warnings(record: list[warnings.WarningMessage]) -> list[str]:
    return [str(w.message) for w in record if issubclass(w.category, PrecisionWarning)]


def test_bf16_on_a_cpu_that_emulates_it_warns_once_with_the_reason_and_the_slowdown():
    with warnings.catch_warnings(record=True) as record, hardware.assume(AVX2_HOST):
        warnings.simplefilter("always")
        assert hardware.choose_precision("bf16", "cpu")[0] == "bf16"
        assert hardware.choose_precision("bf16", torch.device("cpu"))[0] == "bf16"  # the same run again: no repeat
        assert hardware.choose_precision("auto", "cpu")[0] == "fp32"  # auto never warns
    assert _precision_warnings(record) == [
        "agent.precision: bf16 on cpu: this CPU has no AVX512-BF16 or AMX-BF16: bf16 is emulated and its matmuls and "
        "convolutions run 8-50x slower than in fp32 (measured on an AVX2-only AMD EPYC); agent.precision: auto "
        "(the default) or fp32 avoids it"]


def test_bf16_where_it_is_native_and_fp32_anywhere_never_warn():
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        with hardware.assume(AMX_HOST):
            assert hardware.choose_precision("bf16", "cpu") == ("bf16", "agent.precision: bf16")
            assert hardware.choose_precision("auto", "cpu")[0] == "bf16"
        with hardware.assume(AVX2_HOST):
            assert hardware.choose_precision("fp32", "cpu") == ("fp32", "agent.precision: fp32")
    assert _precision_warnings(record) == []


@pytest.mark.parametrize(("caps", "expected"), [(AMX_HOST, "bf16"), (AVX2_HOST, "fp32")], ids=["amx", "avx2"])
def test_the_builder_resolves_auto_once_and_the_agent_gets_a_concrete_precision(caps, expected, assume_cpu):
    from csdream_cli.config import load_config
    from csdream_cli.training.build import build_agent

    cfg = load_config(TINY)
    assert cfg.agent.precision == "auto"  # the default
    assume_cpu(caps)
    agent = build_agent(cfg, (16, 16, 3), gymnasium.spaces.Box(-1.0, 1.0, (1,)), torch.device("cpu"))
    assert agent.cfg.precision == expected and agent.precision_reason.startswith("auto: ")
    assert cfg.agent.precision == "auto"  # the run's config keeps what was asked


def test_agent_precision_takes_auto_fp32_and_bf16_and_names_them_when_misspelt():
    from csdream_cli.config import load_config
    from csdream_cli.errors import ConfigError

    for value in ("auto", "fp32", "bf16"):
        assert load_config(TINY, [f"agent.precision={value}"]).agent.precision == value
    with pytest.raises(ConfigError) as error:
        load_config(TINY, ["agent.precision=fp16"])
    assert str(error.value) == "agent.precision: 'fp16' is not one of 'auto', 'fp32', 'bf16' (did you mean 'bf16'?)"


def test_an_old_run_saved_with_fp32_resumes_under_the_auto_default(tmp_path):
    from csdream_cli.cli.train import resolve_run
    from csdream_cli.config import load_config
    from csdream_cli.rundir import RunDir

    old = load_config(TINY, ["agent.precision=fp32"])  # what runs saved before auto was the default
    RunDir.create(tmp_path / "run", old.to_yaml(), {"seed": 0})
    cfg, path, resuming = resolve_run(TINY, [], tmp_path / "run", None, None, None)
    assert resuming and path == tmp_path / "run" and cfg.agent.precision == "auto"


def test_a_run_saved_before_a_config_key_existed_resumes_and_a_real_change_is_still_refused(tmp_path):
    import yaml

    from csdream_cli.cli.train import resolve_run
    from csdream_cli.config import load_config
    from csdream_cli.errors import RunDirError
    from csdream_cli.rundir import RunDir

    old = load_config(TINY).raw
    del old["world_model"]["mi_estimator"]  # what runs saved before the key existed hold
    RunDir.create(tmp_path / "run", yaml.safe_dump(old, sort_keys=False), {"seed": 0})
    cfg, _, resuming = resolve_run(TINY, [], tmp_path / "run", None, None, None)
    assert resuming and cfg.raw["world_model"]["mi_estimator"] == "c_hidden"
    refusal = r"was trained with world_model.mi_estimator='c_hidden', this command asks for 'own_trunk'"
    with pytest.raises(RunDirError, match=refusal):
        resolve_run(TINY, ["world_model.mi_estimator=own_trunk"], tmp_path / "run", None, None, None)


# --------------------------------------------------------------------------- this host, and the AVX2 rerun


def _python(code: str, **environ: str) -> subprocess.CompletedProcess:
    env = {**os.environ, **environ}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.cpu_isa
def test_under_the_avx2_limits_the_probe_reports_no_native_bf16_on_any_cpu():
    proc = _python("from csdream_cli import hardware; import json, torch; caps = hardware.probe(); "
                   "print(json.dumps([caps.native_bf16, caps.packed_linear('bfloat16'), caps.torch_capability, "
                   "torch.backends.cpu.get_cpu_capability(), caps.onednn_max_isa]))", **AVX2_LIMITS)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == [False, False, "AVX2", "AVX2", "AVX2"]


@pytest.mark.cpu_isa
def test_under_the_avx2_limits_onednn_runs_no_avx512_or_amx_kernel():
    # what the limit changes on an AVX-512 host, read from oneDNN's own log: the ISA it dispatches
    # for and each primitive's implementation (here a packed linear, as the observe loop runs it;
    # an implementation is named with its ISA, e.g. brg_matmul:avx2)
    code = ("import torch; x, w = torch.randn(16, 40), torch.randn(24, 40); "
            "p = torch.ops.mkldnn._reorder_linear_weight(w, 16); "
            "torch.ops.mkldnn._linear_pointwise(x, p, None, 'none', [], '')")
    if not hardware.probe().onednn:
        pytest.skip("this PyTorch build has no oneDNN")
    proc = _python(code, ONEDNN_VERBOSE="1", **AVX2_LIMITS)
    assert proc.returncode == 0, proc.stderr
    isa = re.findall(r"onednn_verbose,.*info,cpu,isa:(.*)", proc.stdout)
    # "...,primitive,exec,cpu,<primitive>,<implementation>,..." e.g. inner_product,brg_matmul:avx2
    kernels = re.findall(r",primitive,exec,cpu,[^,]+,([^,]+),", proc.stdout)
    assert isa and "AVX2" in isa[0] and "512" not in isa[0] and "AMX" not in isa[0]
    assert kernels and not [k for k in kernels if "avx512" in k or "amx" in k], kernels


@pytest.mark.cpu_isa
def test_the_probe_of_this_host_decides_the_precision_and_the_loops_kernels():
    from csdream_cli.kernels import sequence_grads

    caps = hardware.probe()
    assert resolve_precision("auto", "cpu", caps)[0] == ("bf16" if caps.native_bf16 else "fp32")
    bf16_rows = torch.ones(1, dtype=torch.bfloat16)
    packs_bf16 = caps.packed_linear("bfloat16") and sequence_grads._packed_linear_works(torch.bfloat16)
    assert sequence_grads._packs(bf16_rows) == packs_bf16
    if os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper() == "AVX2":
        assert not caps.native_bf16 and not sequence_grads._packs(bf16_rows)


def test_python_m_csdream_cli_hardware_prints_the_cpu_line_that_scripts_test_sh_prints_first():
    proc = subprocess.run([sys.executable, "-m", "csdream_cli.hardware"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == hardware.probe().summary()
    assert re.fullmatch(r"cpu: .+; avx2 (yes|no); avx512f (yes|no); avx512_bf16 (yes|no); amx_bf16 (yes|no); "
                        r"torch capability \w+(; .+)?; native bf16 (no|yes \(.+\))", proc.stdout.strip())
    script = (ROOT / "scripts" / "test.sh").read_text()
    assert script.index("python3 -m csdream_cli.hardware") < script.index("python3 -m pytest")


def test_the_cpu_sensitive_tests_pass_with_onednn_and_aten_held_to_avx2():
    """What an AVX2 host runs, on any host: the tests marked ``cpu_isa`` (the observe loop's packed
    linears, the probe) once more with ``ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2``."""
    if all(os.environ.get(k, "").lower() == v.lower() for k, v in AVX2_LIMITS.items()):
        pytest.skip("this run already holds oneDNN and ATen to AVX2")
    env = {**os.environ, **AVX2_LIMITS}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "cpu_isa", str(TESTS)],
                          capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert re.search(r"\b\d+ passed\b", proc.stdout) and "failed" not in proc.stdout.splitlines()[-1]


# --------------------------------------------------------------------------- bench and train


@pytest.mark.parametrize(("device", "caps", "cuda_bf16", "expected"), [
    ("cpu", AMX_HOST, None, ("fp32", "bf16")),
    ("cpu", AVX2_HOST, None, ("fp32",)),
    ("cpu", hardware.avx2_only(AMX_HOST), None, ("fp32",)),
    ("cuda", AVX2_HOST, True, ("fp32", "bf16")),
    ("cuda", AMX_HOST, False, ("fp32",)),
], ids=["amx", "avx2", "amx-held-to-avx2", "cuda-bf16", "cuda-without-bf16"])
def test_the_bench_matrix_times_bf16_only_where_it_is_native(device, caps, cuda_bf16, expected):
    assert hardware.bench_precisions(device, caps, cuda_bf16=cuda_bf16) == expected


def _bench_matrix_plan(**environ: str) -> tuple[list[str], str]:
    env = {**os.environ, "DRY_RUN": "1", "DEVICE": "cpu", "OUT": "/nonexistent-dry-run", **environ}
    proc = subprocess.run(["bash", str(ROOT / "scripts" / "bench_matrix.sh")], capture_output=True, text=True,
                          timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    return re.findall(r"^== (\S+):", proc.stderr, re.M), proc.stderr


def test_the_bench_matrix_script_skips_emulated_bf16_unless_asked():
    runs, log = _bench_matrix_plan(**AVX2_LIMITS)  # no native bf16 on any CPU
    assert runs == ["csrssm-fp32", "rssm-fp32"]
    assert "bf16 skipped: this CPU" in log and "PRECISIONS='fp32 bf16' times it anyway" in log
    runs, _ = _bench_matrix_plan(**AVX2_LIMITS, PRECISIONS="fp32 bf16")
    assert runs == ["csrssm-fp32", "csrssm-bf16", "rssm-fp32", "rssm-bf16"]
    runs, _ = _bench_matrix_plan(PRECISIONS="bf16")
    assert runs == ["csrssm-bf16", "rssm-bf16"]


def test_train_says_which_precision_ran_and_why_in_run_json_and_the_summary(tmp_path):
    # an explicit bf16 with the kernels held to AVX2: emulated on any CPU, so one warning line. The
    # run stops within its prefill, so no bf16 update runs (emulated bf16 is slow)
    run = tmp_path / "run"
    args = ["csdream", "train", "--preset", TINY, "--run-dir", str(run), "--steps", "40", "--no-progress",
            "--set", "train.prefill=100", "--set", "train.checkpoint_every=40"]
    env = {**os.environ, **AVX2_LIMITS}
    limit = hardware.avx2_only(hardware.probe()).bf16_limit  # why bf16 is emulated there, on this host
    proc = subprocess.run([*args, "--set", "agent.precision=bf16"], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    warned = [line for line in proc.stderr.splitlines() if line.startswith("warning:")]
    assert warned == [f"warning: agent.precision: bf16 on cpu: {limit}: bf16 is emulated and "
                      f"{hardware.EMULATED_BF16_SLOWDOWN}; agent.precision: auto (the default) or fp32 avoids it"]
    info = json.loads((run / "run.json").read_text())
    assert info["precision"] == "bf16" and info["precision_reason"].startswith(f"agent.precision: bf16 ({limit}: ")
    out = " ".join(proc.stdout.split())
    assert "precision bf16: agent.precision: bf16 (" in out and "precision_reason" in out
    # resumed under auto (what a run saved before auto was the default does), on the same CPU: fp32
    proc = subprocess.run([*args, "--set", "agent.precision=auto"], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "warning:" not in proc.stderr and "resume: agent.precision: 'bf16' -> 'auto'" in proc.stdout
    info = json.loads((run / "run.json").read_text())
    assert info["precision"] == "fp32" and info["precision_reason"] == f"auto: {limit}, so bf16 would be emulated"

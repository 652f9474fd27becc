"""``csdream bench``: time one train step, count its FLOPs, compare with this machine's matmul peak."""

from __future__ import annotations

import json
from typing import Any

import typer

from .. import registry
from ..config.variants import bench_config
from ..errors import ConfigError, did_you_mean
from ..hardware import PRECISIONS
from .common import console, handle_errors, set_option


@handle_errors
def bench(
    preset: str = typer.Option("walker_run_clean", "--preset", "-p", help="preset whose shapes and sizes are benchmarked"),
    world_model: str = typer.Option(
        "csrssm", "--world-model",
        help="an installed world model (csrssm, rssm, or a plugin's: csdream plugins list), as its default variant "
             "at the preset's sizes"),
    precision: str = typer.Option(
        None, "--precision",
        help="auto | fp32 | bf16 (bf16 autocasts where safe; auto: bf16 where the hardware computes it natively, "
             "else fp32; default: the preset's agent.precision, auto unless it sets one)"),
    device: str = typer.Option("auto", "--device", help="auto (CUDA when present) | cpu | cuda | cuda:N"),
    iters: int = typer.Option(3, "--iters", min=1, help="timed train steps"),
    warmup: int = typer.Option(1, "--warmup", min=0, help="untimed train steps first"),
    env_steps: int = typer.Option(
        200, "--env-steps", min=0,
        help="random-policy agent steps to time the simulator (0: skip; then the simulator is not even built where "
             "its plugin declares its spaces, as dmc does)"),
    threads: int = typer.Option(None, "--threads", min=1, help="torch threads (default: the preset's train.threads, "
                                                               "else torch's choice)"),
    compile: str = typer.Option(
        None, "--compile",
        help="off | modules | steps: what torch.compile compiles (agent.compile; steps: each time step's function, "
             "fastest for small networks on a CPU; default: the preset's)"),
    replay_steps: int = typer.Option(100_000, "--replay-steps", min=0,
                                     help="fill a replay of this many steps and report its memory (0: skip; 1000000 "
                                          "for the full size)"),
    replay_memmap: bool = typer.Option(False, "--replay-memmap", help="measure the on-disk memory-mapped replay "
                                                                      "(train.replay_memmap)"),
    op_breakdown: bool = typer.Option(
        False, "--op-breakdown",
        help="time one more step op by op: time and GFLOP/s per op category (convolution, matmul, no-FLOP ops, "
             "views) and the slowest ops"),
    cuda_graph: bool = typer.Option(False, "--cuda-graph/--no-cuda-graph", help="CUDA only: replay the train step as "
                                                                                "one captured CUDA graph (agent.cuda_graph)"),
    overrides: list[str] = set_option(),
    as_json: bool = typer.Option(False, "--json", help="also print everything as one JSON line"),
) -> None:
    """Benchmark one full train step (world model + behaviour) of a preset on this machine."""
    from ..config.agent import COMPILE_MODES

    models = registry.names("world_model")
    if world_model not in models:
        raise ConfigError(f"--world-model '{world_model}' is not an installed world model ({', '.join(models)})"
                          f"{did_you_mean(world_model, models)}")
    if compile is not None and compile not in COMPILE_MODES:
        raise ConfigError(f"--compile '{compile}' is not off, modules or steps{did_you_mean(compile, COMPILE_MODES)}")
    if precision is not None and precision not in PRECISIONS:
        raise ConfigError(f"--precision '{precision}' is not auto, fp32 or bf16{did_you_mean(precision, PRECISIONS)}")
    # a missing or malformed preset, a bad --set value: one line, before torch is imported
    bench_config(preset, world_model, precision, list(overrides))
    from ..bench import run_benchmark  # imports torch

    result = run_benchmark(preset, world_model, precision, device, iters, warmup, overrides, env_steps,
                           threads, log=lambda msg: console.print(msg, highlight=False), compile=compile,
                           replay_steps=replay_steps, replay_memmap=replay_memmap, op_breakdown=op_breakdown,
                           cuda_graph=cuda_graph)
    render(result, console)
    if as_json:
        typer.echo(json.dumps(result))


def render(result: dict[str, Any], console) -> None:
    """Print the benchmark as rich tables."""
    from rich.markup import escape
    from rich.table import Table

    compiled = f", compiled ({result['compile']})" if result.get("compile") not in ("off", None) else ""
    compiled += ", CUDA graph" if result.get("cuda_graph") else ""
    table = Table(title=f"csdream bench: {result['world_model']} {result['precision']} on {result['device']}{compiled}")
    table.add_column("figure")
    table.add_column("value", justify="right")
    if result.get("precision_reason"):
        table.add_row(f"precision {result['precision']}: why", escape(result["precision_reason"]))
    for key in ("world_model_update", "behavior_update", "train_step"):
        s = result[key]
        if s is None:  # a CUDA-graph replay times whole steps only
            continue
        table.add_row(escape(f"{key.replace('_', ' ')} (median [min, max])"),
                      f"{s['median_s']:.3f} s [{s['min_s']:.3f}, {s['max_s']:.3f}]")
    table.add_row("updates per second (one train step each; median)", f"{result['updates_per_s']:.2f}")
    others = result.get("other_processes_cores")
    if others is not None:
        table.add_row("CPU other processes took while the steps were timed (median)",
                      f"{others:.2f} of {result['cpu_count']} cores")
    f = result["flops"]
    table.add_row("FLOPs per step (world model / behaviour / total)",
                  f"{f['world_model'] / 1e12:.3f} / {f['behavior'] / 1e12:.3f} / {f['total'] / 1e12:.3f} TFLOP")
    table.add_row("achieved GFLOP/s", f"{result['achieved_gflops']:.1f}")
    table.add_row(f"matmul GFLOP/s ({result['precision']}, this machine; median, next to each step)",
                  f"{result['matmul_gflops']:.1f}")
    table.add_row("step efficiency (achieved / matmul; median over steps)", f"{result['efficiency']:.1%}")
    table.add_row("peak RSS (train-step process)", f"{result['peak_rss_gib']:.2f} GiB")
    table.add_row("allocator", result["allocator"])
    if "peak_gpu_memory_gib" in result:
        table.add_row("peak GPU memory", f"{result['peak_gpu_memory_gib']:.2f} GiB")
    replay = result.get("replay")
    if replay:
        table.add_row("replay sample per batch", f"{replay['sample_s'] * 1e3:.2f} ms")
        kind = "memory-mapped file" if replay["memmap"] else "RAM"
        added = (f"{replay['added_anon_gib']:.2f} GiB anonymous + {replay['added_file_gib']:.2f} GiB file pages"
                 if replay["memmap"] else f"{replay['added_rss_gib']:.2f} GiB")
        table.add_row(f"replay of {replay['steps']:,} steps ({kind}): resident", added)
        table.add_row("replay resident bytes per step (frame bytes) -> 1M steps",
                      f"{replay['resident_bytes_per_step']:,.0f} ({replay['frame_bytes']:,}) -> "
                      f"{replay['projected_1m_steps_gib']:.2f} GiB "
                      f"({replay['resident_bytes_per_step'] * 1e6 / 1e9:.2f} GB)")
    rate = result["env_agent_steps_per_s"]
    table.add_row("environment agent steps/s", "-" if rate is None else f"{rate:.1f}")
    table.add_row(f"env steps per hour at train ratio {result['train_ratio']:g}", f"{result['env_steps_per_hour']:,.0f}")
    table.add_row("time outside updates", f"{result['time_outside_updates']:.1%}")
    console.print(table)
    params = Table(title="parameters")
    params.add_column("module")
    params.add_column("parameters", justify="right")
    for name, count in result["parameters"].items():
        params.add_row(name, f"{count:,}")
    console.print(params)
    if "op_breakdown" in result:
        from ..op_timing import render_summary

        render_summary(result["op_breakdown"], console)


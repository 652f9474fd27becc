"""``csdream bench``: time one train step, count its FLOPs, compare with this machine's matmul peak."""

from __future__ import annotations

import json

import typer

from .. import registry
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
    from ..agent.config import COMPILE_MODES
    from ..bench import render, run_benchmark

    models = registry.names("world_model")
    if world_model not in models:
        raise ConfigError(f"--world-model '{world_model}' is not an installed world model ({', '.join(models)})"
                          f"{did_you_mean(world_model, models)}")
    if compile is not None and compile not in COMPILE_MODES:
        raise ConfigError(f"--compile '{compile}' is not off, modules or steps{did_you_mean(compile, COMPILE_MODES)}")
    if precision is not None and precision not in PRECISIONS:
        raise ConfigError(f"--precision '{precision}' is not auto, fp32 or bf16{did_you_mean(precision, PRECISIONS)}")
    result = run_benchmark(preset, world_model, precision, device, iters, warmup, overrides, env_steps,
                           threads, log=lambda msg: console.print(msg, highlight=False), compile=compile,
                           replay_steps=replay_steps, replay_memmap=replay_memmap, op_breakdown=op_breakdown,
                           cuda_graph=cuda_graph)
    render(result, console)
    if as_json:
        typer.echo(json.dumps(result))

"""Where a train step's time goes, op by op (``csdream bench --op-breakdown``).

:class:`OpTimer` is a ``TorchDispatchMode`` that times every ATen op run inside it, forward and
backward, with ``time.perf_counter`` around the op (and a device synchronisation on each side on
CUDA, so a GPU's figures are kernel time plus launch latency, one op at a time). Each op's FLOPs
come from the formulas ``torch.utils.flop_counter`` uses, so the breakdown's FLOPs add up to the
step's FLOP count and each category gets its own GFLOP/s.

Why not ``torch.profiler``: on the 2-core VMs this project targets it charged 348-436 ms to single
LayerNorm backward calls that take 27 ms when timed like this. The timer's own cost is a few
microseconds per op, so the step runs slower under it; the table gives the sum of op times next to
the wall time, and the difference is the timer's and Python's share.

Categories: ``convolution`` (forward and backward), ``matmul`` (every other op with a FLOP formula:
mm, addmm, bmm, ...), ``views`` (ops whose output aliases their input: no data moves), and
``no-FLOP ops`` (element-wise, normalisation, reductions, copies, optimizer): the time the
step's efficiency loses however fast the matmuls run. :func:`render_summary` prints a summary as
the two tables ``csdream bench --op-breakdown`` shows.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry, register_flop_formula

CATEGORIES = ("convolution", "matmul", "no-FLOP ops", "views")


def register_packed_linear_flops() -> None:
    """Give ``torch.utils.flop_counter`` the FLOPs of oneDNN's linear on a packed weight
    (``mkldnn._linear_pointwise``, the observe loop's per-step products on the CPU, see
    :mod:`csdream_cli.kernels.sequence_grads`): ``2 * rows * in * out``, as for ``mm``.
    Without it ``FlopCounterMode`` counts those products as zero. Idempotent."""
    packet = getattr(torch.ops.mkldnn, "_linear_pointwise", None)
    if packet is None or packet in flop_registry:
        return

    @register_flop_formula(packet)
    def _packed_linear_flop(x_shape, second, third=None, *args, out_shape=None, **kwargs) -> int:
        # default overload (X, W, B, ...): B is 1-D or None; .binary (X, other, W, B, attr): W is 2-D
        w_shape = third if isinstance(third, (tuple, list, torch.Size)) and len(third) == 2 else second
        rows = 1
        for size in x_shape[:-1]:
            rows *= size
        return 2 * rows * x_shape[-1] * w_shape[0]


def _shapes(args: tuple[Any, ...]) -> str:
    """The shapes of an op's first three tensor arguments, e.g. ``16x512, 512x1536``."""
    shapes = [tuple(a.shape) for a in args if isinstance(a, torch.Tensor)][:3]
    return ", ".join("x".join(str(n) for n in shape) or "scalar" for shape in shapes)


def _dtype(args: tuple[Any, ...]) -> str:
    for a in args:
        if isinstance(a, torch.Tensor):
            return str(a.dtype).removeprefix("torch.")
        if isinstance(a, (list, tuple)) and a and isinstance(a[0], torch.Tensor):
            return str(a[0].dtype).removeprefix("torch.")
    return ""


class OpTimer(TorchDispatchMode):
    """Times and FLOP-counts every ATen op inside, grouped by :meth:`phase`, op, dtype and shapes."""

    def __init__(self, device: torch.device) -> None:
        super().__init__()
        register_packed_linear_flops()
        self._cuda = device.type == "cuda"
        self._device = device
        self._phase = ""
        #: (phase, op, dtype, shapes) -> [seconds, calls, flops, category]
        self.records: dict[tuple[str, str, str, str], list[Any]] = {}
        #: phase -> wall seconds under the timer
        self.wall: dict[str, float] = {}

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Attribute the ops run inside to ``name`` (e.g. ``"world model"``) and time its wall clock."""
        previous, self._phase = self._phase, name
        if self._cuda:
            torch.cuda.synchronize(self._device)
        start = time.perf_counter()
        try:
            yield
        finally:
            if self._cuda:
                torch.cuda.synchronize(self._device)
            self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - start
            self._phase = previous

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if self._cuda:
            torch.cuda.synchronize(self._device)
        start = time.perf_counter()
        out = func(*args, **kwargs)
        if self._cuda:
            torch.cuda.synchronize(self._device)
        seconds = time.perf_counter() - start
        packet = func.overloadpacket
        flops = flop_registry[packet](*args, **kwargs, out_val=out) if packet in flop_registry else 0
        name = packet.__name__
        if "convolution" in name:
            category = "convolution"
        elif flops:
            category = "matmul"
        elif func.is_view:
            category = "views"
        else:
            category = "no-FLOP ops"
        key = (self._phase, name, _dtype(args), _shapes(args))
        record = self.records.setdefault(key, [0.0, 0, 0, category])
        record[0] += seconds
        record[1] += 1
        record[2] += flops
        return out

    def summary(self, top: int = 15, matmul_gflops: float | None = None) -> dict[str, Any]:
        """Per phase: wall time, op-time sum and each category's time, calls, FLOPs and GFLOP/s;
        the ``top`` op groups by time; ``flop_op_s``, the time of the convolutions and matmuls alone;
        and, given this machine's ``matmul_gflops``, ``efficiency_ceiling``: all FLOPs over
        ``flop_op_s`` against that rate, the efficiency if every other op and all Python took no
        time (what faster element-wise code, fusion or less Python could reach at most)."""
        phases: dict[str, dict[str, Any]] = {}
        for (phase, *_), (seconds, calls, flops, category) in self.records.items():
            entry = phases.setdefault(phase, {
                "wall_s": self.wall.get(phase, 0.0), "op_s": 0.0,
                "categories": {c: {"seconds": 0.0, "calls": 0, "flops": 0} for c in CATEGORIES},
            })
            entry["op_s"] += seconds
            cat = entry["categories"][category]
            cat["seconds"] += seconds
            cat["calls"] += calls
            cat["flops"] += flops
        for entry in phases.values():
            for cat in entry["categories"].values():
                cat["gflop_per_s"] = cat["flops"] / cat["seconds"] / 1e9 if cat["flops"] and cat["seconds"] else None
        ranked = sorted(self.records.items(), key=lambda kv: -kv[1][0])[:top]
        top_ops = [
            {"phase": phase, "op": op, "dtype": dtype, "shapes": shapes, "seconds": seconds, "calls": calls,
             "category": category, "gflop_per_s": flops / seconds / 1e9 if flops and seconds else None}
            for (phase, op, dtype, shapes), (seconds, calls, flops, category) in ranked
        ]
        flops = sum(record[2] for record in self.records.values())
        flop_op_s = sum(record[0] for record in self.records.values() if record[3] in ("convolution", "matmul"))
        ceiling = flops / flop_op_s / 1e9 / matmul_gflops if matmul_gflops and flop_op_s else None
        return {"phases": phases, "top_ops": top_ops, "flop_op_s": flop_op_s, "efficiency_ceiling": ceiling}


def render_summary(breakdown: dict[str, Any], console: Any) -> None:
    """Print a :meth:`OpTimer.summary` as two rich tables: time per phase and category, then the
    slowest ops."""
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="where one step's time goes (op by op, under the op timer)")
    for column in ("phase", "category", "seconds", "share", "calls", "GFLOP/s"):
        table.add_column(column, justify="left" if column in ("phase", "category") else "right")
    for phase, entry in breakdown["phases"].items():
        for category, cat in entry["categories"].items():
            if cat["calls"]:
                rate = cat["gflop_per_s"]
                table.add_row(phase, category, f"{cat['seconds']:.3f}", f"{cat['seconds'] / entry['op_s']:.0%}",
                              f"{cat['calls']:,}", "-" if rate is None else f"{rate:.0f}")
        table.add_row(phase, "all ops", f"{entry['op_s']:.3f}", "100%", "", "")
        table.add_row(phase, "wall (timer included)", f"{entry['wall_s']:.3f}", "", "", "", end_section=True)
    console.print(table)
    short = {"world model": "WM", "behaviour": "beh"}
    dtypes = {"float32": "f32", "bfloat16": "bf16", "float16": "f16", "float64": "f64"}
    top = Table(title="slowest ops (by op, dtype and input shapes)")
    top.add_column("")
    top.add_column("op", no_wrap=True)
    top.add_column("dtype")
    top.add_column("input shapes")
    for column in ("ms", "calls", "GFLOP/s"):
        top.add_column(column, justify="right")
    for op in breakdown["top_ops"]:
        rate = op["gflop_per_s"]
        top.add_row(short.get(op["phase"], op["phase"]), op["op"], dtypes.get(op["dtype"], op["dtype"]),
                    escape(op["shapes"]), f"{op['seconds'] * 1e3:.1f}", f"{op['calls']:,}",
                    "-" if rate is None else f"{rate:.0f}")
    console.print(top)
    if breakdown.get("efficiency_ceiling") is not None:
        console.print(f"convolutions and matmuls alone took {breakdown['flop_op_s']:.3f} s: even if every other "
                      f"op and all Python took no time, the step's efficiency would be "
                      f"{breakdown['efficiency_ceiling']:.1%} of the matmul rate measured here")

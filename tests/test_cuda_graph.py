"""agent.cuda_graph on the CPU: the capture-and-replay wrapper (agent/cuda_graph.py), and the real
train step under an emulated capture.

A CUDA graph cannot be captured without a GPU, so these tests stand in for torch.cuda's stream and
graph objects with fakes that keep its semantics: capture records the step's work without
applying it, replay runs the recorded work on the buffers it was captured with. The wrapper tests
check eager warm-up on a side stream, capture from static copies of the batch, later batches
copied into those buffers and replayed without tracing the step again, shape changes and resets.
The emulated capture (EmulatedGraph, below) records every ATen op of a real train step and replays
the op list: a graphed agent must train exactly like an eager one, episode resets and a step
skipped for a non-finite loss included. What only a GPU can check (that CUDA accepts every kernel
in a capture) is left to `csdream bench --cuda-graph` there; that nothing in the step reads a value
back to the host or makes a tensor from host data is checked in test_agent.py.
"""

from __future__ import annotations

import contextlib

import pytest
import torch

from csdream_cli.agent import cuda_graph


class FakeCuda:
    """torch.cuda's Stream, stream, current_stream, CUDAGraph and graph, as the wrapper uses them."""

    def __init__(self) -> None:
        self.capturing: FakeGraph | None = None
        self.current = "default"
        self.waits: list[tuple[str, str]] = []

    def install(self, monkeypatch) -> None:
        fake = self

        class Stream:
            def __init__(self) -> None:
                self.name = "side"

            def wait_stream(self, other) -> None:
                fake.waits.append((self.name, other.name))

        class Current:
            name = "default"

            def wait_stream(self, other) -> None:
                fake.waits.append((self.name, other.name))

        @contextlib.contextmanager
        def stream(s):
            fake.current = s.name
            yield
            fake.current = "default"

        @contextlib.contextmanager
        def graph(g):
            fake.capturing = g
            yield
            fake.capturing = None

        monkeypatch.setattr(torch.cuda, "Stream", Stream)
        monkeypatch.setattr(torch.cuda, "stream", stream)
        monkeypatch.setattr(torch.cuda, "current_stream", lambda: Current())
        monkeypatch.setattr(torch.cuda, "CUDAGraph", FakeGraph)
        monkeypatch.setattr(torch.cuda, "graph", graph)


class FakeGraph:
    def __init__(self) -> None:
        self.work: list = []
        self.replays = 0

    def replay(self) -> None:
        self.replays += 1
        for work in self.work:
            work()


class RecordingStep:
    """A train step: adds the batch's sum to a parameter and returns it as a metric. Under a fake
    capture it records that work (on the tensors it was given) instead of doing it."""

    def __init__(self, cuda: FakeCuda) -> None:
        self.cuda, self.param, self.traced = cuda, torch.zeros(()), []

    def __call__(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        self.traced.append(("capture" if self.cuda.capturing else self.cuda.current, batch["x"]))
        out = torch.empty(())

        def work() -> None:
            self.param.add_(batch["x"].sum())
            out.copy_(self.param)

        if self.cuda.capturing:
            self.cuda.capturing.work.append(work)
        else:
            work()
        return {"param": out}


@pytest.fixture
def fake(monkeypatch):
    cuda = FakeCuda()
    cuda.install(monkeypatch)
    return cuda


def batch(value: float, size: int = 2) -> dict[str, torch.Tensor]:
    return {"x": torch.full((size,), value)}


def test_warm_up_runs_eagerly_on_a_side_stream_then_one_capture_is_replayed_for_every_later_batch(fake):
    step = RecordingStep(fake)
    graphed = cuda_graph.CapturedTrainStep(step, warmup=2)
    results = [float(graphed(batch(v))["param"]) for v in (1.0, 2.0)]
    assert results == [2.0, 6.0] and [where for where, _ in step.traced] == ["side", "side"]
    assert ("side", "default") in fake.waits and ("default", "side") in fake.waits
    assert not graphed.captured

    first = batch(3.0)
    assert float(graphed(first)["param"]) == 12.0  # captured, then replayed once: the step ran once
    assert graphed.captured and graphed.graph.replays == 1
    where, captured_input = step.traced[-1]
    assert where == "capture" and captured_input is not first["x"]  # a static copy, not the caller's tensor

    later = [float(graphed(batch(v))["param"]) for v in (4.0, 5.0)]
    assert later == [20.0, 30.0] and len(step.traced) == 3  # replays: the step is not traced again
    assert torch.equal(captured_input, torch.full((2,), 5.0))  # each batch went into the captured buffer


def test_a_batch_of_another_shape_is_refused_with_one_warning_and_reset_captures_again(fake):
    step = RecordingStep(fake)
    graphed = cuda_graph.CapturedTrainStep(step, warmup=1)
    graphed(batch(1.0))
    graphed(batch(1.0))
    assert graphed.captured and graphed.accepts(batch(1.0))
    with pytest.warns(UserWarning, match="another shape than the captured one runs eagerly"):
        assert not graphed.accepts(batch(1.0, size=3))
    assert not graphed.accepts(batch(1.0, size=3))  # warned once only
    graphed.reset()
    assert not graphed.captured
    graphed(batch(1.0, size=3))
    assert step.traced[-1][0] == "side"  # warm-up again after a reset
    graphed(batch(1.0, size=3))
    assert graphed.captured and step.traced[-1][0] == "capture"


def test_loading_a_checkpoint_drops_the_capture_because_it_replaces_the_optimiser_state(fake):
    from test_agent import make_agent, make_batch

    agent = make_agent()
    agent._graphed_step = cuda_graph.CapturedTrainStep(agent._train_step_tensors, warmup=1)
    metrics = agent.train_step(make_batch())  # a warm-up step: the real step, eagerly
    assert metrics["skipped_update"] == 0.0 and agent.counters["wm_updates"] == 1
    agent._graphed_step.graph = FakeGraph()  # as after a capture
    assert agent.cuda_graph_captured
    state = agent.state_dict()
    agent.load_state_dict(state)
    assert not agent.cuda_graph_captured and agent._graphed_step.calls == 0


# ---------------------------------------------------------------------------------------------
# The real train step under an emulated capture. EmulatedGraph keeps CUDA-graph semantics on the
# CPU: capture records every ATen op the step runs (forward, backward, clipping, fused Adam) with
# the tensors it reads and writes; replay runs that op list again on the same tensors, writing
# each op's result into the tensor recorded as its output, so what the step does in Python (its
# control flow, what it reads back, what it keeps between calls) is frozen at capture exactly as
# a CUDA graph freezes it. The ops do run during the recording (their outputs feed the ops after
# them), so the memory they write that existed before the capture (parameters, Adam state, the
# return normaliser) and the RNG state are put back afterwards: as after a real capture, only the
# replay that follows it applies the step.


def _written_tensors(func, args, kwargs):
    for index, argument in enumerate(func._schema.arguments):
        if argument.alias_info is None or not argument.alias_info.is_write:
            continue
        value = kwargs.get(argument.name, args[index] if index < len(args) else None)
        for tensor in value if isinstance(value, (list, tuple)) else [value]:
            if isinstance(tensor, torch.Tensor):
                yield tensor


def _kernel_view(value):
    """What a kernel sees of an argument: tensors as their memory, without autograd history."""
    if isinstance(value, torch.Tensor):
        return value.detach()
    if isinstance(value, (list, tuple)):
        return type(value)(_kernel_view(v) for v in value)
    return value


class EmulatedGraph:
    def __init__(self) -> None:
        self.ops: list = []
        self.replays = 0

    def record(self, func, args, kwargs, outputs) -> None:
        self.ops.append((func, _kernel_view(args), {k: _kernel_view(v) for k, v in kwargs.items()},
                         None if outputs is None else _kernel_view(outputs)))

    @torch.no_grad()
    def replay(self) -> None:
        self.replays += 1
        for func, args, kwargs, outputs in self.ops:
            result = func(*args, **kwargs)
            if outputs is not None:
                for recorded, fresh in zip(outputs, result if isinstance(result, (list, tuple)) else [result]):
                    if isinstance(recorded, torch.Tensor):
                        recorded.copy_(fresh)


class _Recording(torch.utils._python_dispatch.TorchDispatchMode):
    def __init__(self, graph: EmulatedGraph) -> None:
        super().__init__()
        self.graph = graph
        self.fresh: set[int] = set()  # storages allocated during the capture
        self.saved: dict[int, tuple] = {}  # storages from before it, as they were before their first write

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        for tensor in _written_tensors(func, args, kwargs):
            storage = tensor.untyped_storage()
            if storage.data_ptr() not in self.fresh and storage.data_ptr() not in self.saved:
                self.saved[storage.data_ptr()] = (storage, storage.clone())
        result = func(*args, **kwargs)
        outputs = None
        if not func.is_view and not func._schema.is_mutable:
            outputs = list(result) if isinstance(result, (list, tuple)) else [result]
            self.fresh.update(t.untyped_storage().data_ptr() for t in outputs if isinstance(t, torch.Tensor))
        self.graph.record(func, args, kwargs, outputs)
        return result

    def restore(self) -> None:
        for storage, before in self.saved.values():
            storage.copy_(before)


def install_emulated_capture(monkeypatch) -> None:
    FakeCuda().install(monkeypatch)

    @contextlib.contextmanager
    def graph(g):
        rng = torch.get_rng_state()
        recording = _Recording(g)
        with recording:
            yield
        recording.restore()
        torch.set_rng_state(rng)

    monkeypatch.setattr(torch.cuda, "CUDAGraph", EmulatedGraph)
    monkeypatch.setattr(torch.cuda, "graph", graph)


def test_the_emulated_graph_replays_a_step_like_running_it():
    # the emulation itself: a parameter update with a fresh random draw, captured then replayed
    param = torch.zeros(3)
    static = torch.ones(3)

    def step():
        noise = torch.rand(3)
        param.add_(static * 2 + noise)
        return param.sum()

    torch.manual_seed(0)
    expected = [float(step()) for _ in range(2)]
    param.zero_()
    torch.manual_seed(0)
    g = EmulatedGraph()
    rng = torch.get_rng_state()
    with _Recording(g) as recording:
        out = step()
    recording.restore()
    torch.set_rng_state(rng)
    assert torch.equal(param, torch.zeros(3))  # the recording left no trace
    g.replay()
    assert float(out) == pytest.approx(expected[0])
    g.replay()
    assert float(out) == pytest.approx(expected[1])


@pytest.mark.parametrize("kind", ["csrssm", "rssm"])
def test_a_captured_and_replayed_train_step_trains_exactly_like_the_eager_one(kind, monkeypatch, assume_cpu):
    import dataclasses

    from test_agent import make_agent, make_batch

    from csdream_cli import hardware
    from csdream_cli.world_models import branch

    # the step as it runs on a GPU: resets applied at every step, the loop's products by torch.mm
    # (the packed oneDNN weights are a CPU kernel)
    monkeypatch.setattr(branch, "host_reads_are_free", lambda device: False)
    assume_cpu(dataclasses.replace(hardware.probe(), onednn=False))
    batches = [make_batch(seed=seed) for seed in range(5)]
    batches[3]["is_first"][1, 4] = True  # an episode starts mid-sequence in a replayed batch
    batches[4]["reward"][0, 2] = float("nan")  # and a replayed world-model step is skipped on the device
    eager = make_agent(kind)
    torch.manual_seed(7)
    eager_metrics = [eager.train_step(b) for b in batches]
    assert eager_metrics[4]["nonfinite"] == "wm/reward" and eager.counters["wm_skipped"] == 1

    install_emulated_capture(monkeypatch)
    graphed = make_agent(kind)
    graphed._graphed_step = cuda_graph.CapturedTrainStep(graphed._train_step_tensors, warmup=1)
    torch.manual_seed(7)
    graphed_metrics = [graphed.train_step(b) for b in batches]
    assert graphed.cuda_graph_captured and graphed._graphed_step.graph.replays == 4  # capture at step 2
    assert graphed.counters == eager.counters
    for step, (got, want) in enumerate(zip(graphed_metrics, eager_metrics)):
        assert got.keys() == want.keys()
        for key in want:
            if isinstance(want[key], str):
                assert got[key] == want[key]
            else:
                assert got[key] == pytest.approx(want[key], rel=1e-6, abs=1e-7, nan_ok=True), (step, key)
    for a, b in ((graphed.world_model, eager.world_model), (graphed.actor, eager.actor),
                 (graphed.critic, eager.critic), (graphed.slow_critic, eager.slow_critic),
                 (graphed.normalizer, eager.normalizer)):
        for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
            torch.testing.assert_close(x, y, rtol=1e-6, atol=1e-7, msg=name)

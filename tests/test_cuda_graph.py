"""agent.cuda_graph's capture-and-replay logic (agent/cuda_graph.py), on the CPU.

A CUDA graph cannot be captured without a GPU, so these tests stand in for torch.cuda's stream and
graph objects with fakes that keep its semantics: capture records the step's work without running
it, replay runs the recorded work on the buffers it was captured with. What they check is the
wrapper's side: eager warm-up on a side stream, capture from static copies of the batch, later
batches copied into those buffers and replayed without tracing the step again, shape changes and
resets. That the real train step contains nothing a capture refuses (host syncs, tensors from host
data) is checked in test_agent.py.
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

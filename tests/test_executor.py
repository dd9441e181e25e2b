"""The grid's executors: the in-process DAG (lazy, memoised), and Ray tasks on a real two-node cluster."""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import rail
from rail.errors import RailError
from rail.grid.executor import Executor, Future, LocalExecutor, RayExecutor, RayFuture, make_executor


def node_id() -> str:
    """The Ray node running this, or "local" outside Ray."""
    try:
        import ray
    except ImportError:
        return "local"
    return ray.get_runtime_context().get_node_id() if ray.is_initialized() else "local"


def draw(seed: int, sleep: float) -> tuple[np.ndarray, str]:
    time.sleep(sleep)
    return np.random.default_rng(seed).normal(size=(50, 4)), node_id()


def gram(a: tuple[np.ndarray, str], b: tuple[np.ndarray, str]) -> np.ndarray:
    return a[0].T @ b[0]


def total(*grams: np.ndarray) -> float:
    return float(sum(g.sum() for g in grams))


def fails(path: str) -> None:
    raise RailError(f"{path}: field 'a': bad")


def ratio(a: float, b: float) -> float:
    return a / b


def rail_location() -> str:
    return rail.__file__


def grid(executor: Executor, sleep: float) -> list[Any]:
    """Four draws, two products of pairs, their total: every cell's value, in submission order."""
    draws = [executor.submit(draw, seed, sleep) for seed in range(4)]
    grams = [executor.submit(gram, draws[0], draws[1]), executor.submit(gram, draws[2], draws[3])]
    cells = [*draws, *grams, executor.submit(total, *grams)]
    values = dict(executor.as_completed(cells))
    return [values[cell] for cell in cells]


def test_local_dag_is_lazy_and_memoised() -> None:
    calls: Counter[str] = Counter()

    def counted(name: str, fn: Callable[..., int]) -> Callable[..., int]:
        def run(*args: int) -> int:
            calls[name] += 1
            return fn(*args)

        return run

    executor = make_executor("local")
    assert isinstance(executor, LocalExecutor) and executor.name == "local"
    base = executor.submit(counted("base", lambda: 3))
    left = executor.submit(counted("left", lambda x: x + 1), base)
    right = executor.submit(counted("right", lambda x, y: x * y), base, 5)
    assert not calls  # submitting runs nothing
    done = executor.as_completed([left, right])
    assert next(done) == (left, 4)
    assert calls == {"base": 1, "left": 1}  # right waits for the iteration to reach it
    assert next(done) == (right, 15)
    assert calls == {"base": 1, "left": 1, "right": 1}  # the shared dependency ran once
    assert list(executor.as_completed([right, base, left])) == [(right, 15), (base, 3), (left, 4)]
    assert calls == {"base": 1, "left": 1, "right": 1}
    executor.close()


def test_local_values_and_foreign_futures() -> None:
    values = grid(LocalExecutor(), sleep=0)
    assert [node for _, node in values[:4]] == ["local"] * 4
    assert values[6] == pytest.approx(values[4].sum() + values[5].sum())
    with pytest.raises(TypeError, match="another executor"):
        list(LocalExecutor().as_completed([RayFuture(None)]))  # type: ignore[arg-type]
    with pytest.raises(RailError, match=r"x\.yaml: field 'a': bad"):
        list(LocalExecutor().as_completed([LocalExecutor().submit(fails, "x.yaml")]))


@pytest.fixture
def by_value() -> Iterator[None]:
    """Ship this module's functions inside the tasks (workers cannot import the tests)."""
    cloudpickle = pytest.importorskip(
        "ray.cloudpickle", reason="needs the ray package (pip install -r requirements.lock)"
    )
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.fixture
def on_cluster(ray_cluster: str, by_value: None, monkeypatch: pytest.MonkeyPatch) -> Iterator[Executor]:
    """A RayExecutor on the two-node cluster, its driver in the checkout (as `make paper` runs it).

    Ray would put the driver's folder, the live checkout, first on the workers' sys.path; the executor's
    empty working_dir prevents that, so `rail` comes from the shipped (frozen) package.
    """
    monkeypatch.setenv("RAY_ADDRESS", ray_cluster)
    monkeypatch.chdir(Path(rail.__file__).parents[1])
    executor = make_executor("ray")
    yield executor
    executor.close()


def test_ray_cluster_equals_local_cell_for_cell(on_cluster: Executor) -> None:
    import ray

    assert sum(node["Alive"] for node in ray.nodes()) == 2
    location = on_cluster.submit(rail_location)
    remote = grid(on_cluster, sleep=1.0)
    local = grid(LocalExecutor(), sleep=0)
    for (x, _), (y, _) in zip(remote[:4], local[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(remote[4:6], local[4:6], strict=True):
        np.testing.assert_array_equal(x, y)
    assert remote[6] == local[6]
    # 1 CPU per node and 1 s tasks: the four draws cannot all wait for one node
    assert len({node for _, node in remote[:4]}) == 2
    ((_, path),) = on_cluster.as_completed([location])
    assert "runtime_resources" in path and not path.startswith(str(Path(rail.__file__).parent))


def test_ray_task_errors_reach_the_driver(on_cluster: Executor) -> None:
    bad = on_cluster.submit(fails, "x.yaml")
    after = on_cluster.submit(gram, bad, bad)  # its dependant fails with the same error
    for future in (bad, after):
        with pytest.raises(RailError) as info:
            list(on_cluster.as_completed([future]))
        assert type(info.value) is RailError and str(info.value) == "x.yaml: field 'a': bad"
    # other errors as Ray raises them: of the task's type, the remote traceback in the message
    with pytest.raises(ZeroDivisionError, match="division by zero"):
        list(on_cluster.as_completed([on_cluster.submit(ratio, 1, 0)]))


def test_embedded_ray(by_value: None, monkeypatch: pytest.MonkeyPatch) -> None:
    ray = pytest.importorskip("ray")
    from ray._private import ray_constants

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    # a single-node instance can advertise 127.0.0.1 (Ray otherwise uses the machine's outward address)
    monkeypatch.setattr(ray_constants, "ENABLE_RAY_CLUSTER", False)
    executor = make_executor("ray", num_cpus=1)
    try:
        assert isinstance(executor, RayExecutor) and executor.name == "ray"
        assert len(ray.nodes()) == 1 and ray.cluster_resources()["CPU"] == 1
        first = executor.submit(draw, 0, 0.0)
        values = dict(executor.as_completed([first, executor.submit(gram, first, first)]))
        assert isinstance(next(iter(values)), Future) and len(values) == 2
    finally:
        executor.close()
    assert not ray.is_initialized()

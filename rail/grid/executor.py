"""Where grid cells run: in this process (`local`, the default) or as Ray core tasks (`ray`).

Both take the same DAG: `submit(fn, *args)` returns a Future, and a Future given as a (top-level) argument to
a later `submit` hands that task its value. Only the driver, the process that holds the executor, should
write outputs: on Ray a task's value comes back through the object store, so no shared filesystem is needed.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, Literal, Protocol, TypeVar

import rail
from rail.errors import RailError

if TYPE_CHECKING:
    from ray import ObjectRef

T = TypeVar("T")

# The package shipped to Ray workers, so they run this checkout's code whatever they have installed.
RAIL_DIR = Path(rail.__file__).resolve().parent


class Future(Generic[T]):
    """A submitted task's value, to pass to `submit` or read through `as_completed` of the same executor."""

    __slots__ = ()


class Executor(Protocol):
    name: str
    slots: int  # tasks that can run at once

    def submit(self, fn: Callable[..., T], *args: Any, num_cpus: float = 1) -> Future[T]:
        """Run `fn(*args)` as a task; Futures among `args` are replaced by their values."""
        ...

    def as_completed(self, futures: Sequence[Future[Any]]) -> Iterator[tuple[Future[Any], Any]]:
        """Each future with its value, as soon as it is done; a task's exception is raised here."""
        ...

    def close(self) -> None: ...


class LocalFuture(Future[T]):
    """A memoised thunk: `fn` runs on the first `value()`, after its dependencies, and never again."""

    __slots__ = ("_args", "_done", "_fn", "_value")

    def __init__(self, fn: Callable[..., T], args: tuple[Any, ...]) -> None:
        self._fn: Callable[..., T] | None = fn
        self._args = args
        self._done = False
        self._value: T | None = None

    def value(self) -> T:
        if not self._done:
            assert self._fn is not None
            self._value = self._fn(
                *(_own(a, LocalFuture).value() if isinstance(a, Future) else a for a in self._args)
            )
            self._done, self._fn, self._args = True, None, ()
        return self._value  # type: ignore[return-value]


class LocalExecutor:
    """In this process, lazily: a task runs when its value (or a dependant's) is asked for. `num_cpus` is ignored."""

    name = "local"
    slots = 1

    def submit(self, fn: Callable[..., T], *args: Any, num_cpus: float = 1) -> Future[T]:
        return LocalFuture(fn, args)

    def as_completed(self, futures: Sequence[Future[Any]]) -> Iterator[tuple[Future[Any], Any]]:
        """In the given order, each computed when the iteration reaches it."""
        for future in futures:
            yield future, _own(future, LocalFuture).value()

    def close(self) -> None:
        pass


class RayFuture(Future[T]):
    """A Ray ObjectRef: the task's value lives in the object store of the node that computed it."""

    __slots__ = ("ref",)

    def __init__(self, ref: ObjectRef[T]) -> None:
        self.ref = ref


class RayExecutor:
    """Ray core tasks: the cluster at `RAY_ADDRESS` if set, else a new embedded instance of `num_cpus` CPUs.

    Each task reserves `num_cpus` CPUs, and Ray sets its worker's OMP_NUM_THREADS to that (torch reads it when
    first imported there); threads beyond that are the task function's business. The `rail` package is shipped
    to the workers (runtime_env py_modules). If Ray is already initialised, it is used as it is (then without
    the shipped package) and left running by `close()`.
    """

    name = "ray"

    def __init__(self, num_cpus: int | None = None) -> None:
        import ray

        self._ray = ray
        self._remote: dict[tuple[Callable[..., Any], float], Any] = {}
        self._owner = not ray.is_initialized()
        if self._owner:
            address = os.environ.get("RAY_ADDRESS")
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage reports
            ray.init(
                # "local": a new instance, never the last `ray start` cluster of this machine (what None finds)
                address=address or "local",
                num_cpus=None if address else (num_cpus or os.cpu_count()),
                # the package as it is now, frozen for the run (a checkout edited meanwhile changes nothing); an
                # empty working_dir keeps Ray from putting the driver's folder (the live checkout) first on
                # the workers' sys.path
                runtime_env={"py_modules": [str(RAIL_DIR)], "working_dir": _empty_dir()},
                include_dashboard=False,
                logging_level=logging.WARNING,
                log_to_driver=True,  # workers' prints and warnings reach the user, prefixed with the task
            )
        self.slots = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def submit(self, fn: Callable[..., T], *args: Any, num_cpus: float = 1) -> Future[T]:
        key = (fn, num_cpus)
        if key not in self._remote:
            self._remote[key] = self._ray.remote(num_cpus=num_cpus)(fn)
        refs = (_own(a, RayFuture).ref if isinstance(a, Future) else a for a in args)
        return RayFuture(self._remote[key].remote(*refs))

    def as_completed(self, futures: Sequence[Future[Any]]) -> Iterator[tuple[Future[Any], Any]]:
        """In the order they finish (`ray.wait`); a future given twice comes once."""
        by_ref = {_own(f, RayFuture).ref: f for f in futures}
        pending = list(by_ref)
        while pending:
            (ref,), pending = self._ray.wait(pending, num_returns=1)
            yield by_ref[ref], self._get(ref)

    def _get(self, ref: ObjectRef[Any]) -> Any:
        try:
            return self._ray.get(ref)
        except self._ray.exceptions.RayTaskError as err:
            # Ray's error subclasses the task's and carries the remote traceback in its message; a RailError is
            # meant for the user as it is (file, field, fix), so it is raised alone.
            if isinstance(err.cause, RailError):
                raise err.cause from None
            raise

    def close(self) -> None:
        self._remote.clear()
        if self._owner and self._ray.is_initialized():
            self._ray.shutdown()
        self._owner = False


def _empty_dir() -> str:
    path = Path(tempfile.mkdtemp(prefix="rail-ray-job-"))
    (path / "README").write_text("The Ray job's working_dir: empty on purpose (rail.grid.executor).\n")
    return str(path)


def make_executor(name: Literal["local", "ray"], *, num_cpus: int | None = None) -> Executor:
    """The executor called `name`; `num_cpus` sizes an embedded Ray instance (default: all cores)."""
    if name == "local":
        return LocalExecutor()
    if name == "ray":
        return RayExecutor(num_cpus=num_cpus)
    raise RailError(f"executor: {name!r} is not one of 'local', 'ray'")


F = TypeVar("F", bound=Future[Any])


def _own(future: Future[Any], kind: type[F]) -> F:
    if not isinstance(future, kind):
        raise TypeError(f"{type(future).__name__} comes from another executor than the one given it")
    return future

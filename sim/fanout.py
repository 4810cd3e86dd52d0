"""Fan-out of independent jobs (training runs, evaluations of policies) as Ray tasks.

``run(fn, items, workers=..., address=...)`` returns ``[fn(item, shared) for item in items]``,
in order:

* one item, or ``workers`` = 1 with no cluster named: in this process, and Ray is never imported
  (so tests and stages that need no fan-out do not pay Ray's start-up);
* otherwise as Ray tasks of one CPU each: on the cluster at ``address`` (the ``ray.address``
  param, else the ``RAY_ADDRESS`` environment variable), or on a local Ray of ``workers`` CPUs
  that this call starts and stops. Nothing is needed beyond ``pip install``: no dashboard, no
  usage statistics, a small object store.

A task whose worker process dies (killed, out of memory, the node lost) is retried up to
:data:`MAX_RETRIES` times; a training task then resumes from its last checkpoint
(:func:`sim.train.train`), so the stage ends with the weights of an unbroken run. An exception
raised by ``fn`` itself (a UserError, a bug) is not retried: it is raised here as itself, so the
stage reports it as it would without Ray. ``shared`` is put into Ray's object store once and
handed to every task (the evaluation's test episodes), instead of once per task.

On a local Ray each task runs in the stage's working directory. On a cluster a node need not see the
driver's files: a stage that names what its tasks read and write (:class:`Files`) ships the inputs with
each task, which runs in a temporary folder of its own where they lie at their workspace paths, and
returns its outputs as bytes to the driver, which writes them into the workspace (``Files.land``);
nothing a task leaves on its node is needed. The nodes import the project from the same checkout path
(:func:`cluster_runtime_env`) and need the pinned dependencies installed.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Retries of a task whose worker died (Ray's own default for tasks is 3).
MAX_RETRIES = 3
#: The local Ray's shared-memory object store: the tasks exchange megabytes, not gigabytes
#: (Ray's default reserves 30% of the machine's memory).
OBJECT_STORE_BYTES = 256 * 2**20


#: How long joining a cluster may take to find its head before the stage gives up (Ray itself waits minutes).
CONNECT_TIMEOUT_S = 10


def cluster_address(address: str | None) -> str | None:
    """The cluster to join: the param, else ``RAY_ADDRESS``, else None (a local Ray)."""
    return address or os.environ.get("RAY_ADDRESS") or None


def check_cluster(cluster: str, source: str) -> None:
    """Refuse, in one line and within :data:`CONNECT_TIMEOUT_S` per probe, a cluster this machine cannot join: an
    address of another form than ``auto``, ``host:port`` or ``ray://host:port``; ``ray://`` without Ray's
    client installed; a head that does not answer on its port, or a port where something other than a gRPC
    server answers. ``source`` names where the address came from (the param or the environment variable)."""
    import socket

    from common.errors import UserError

    if cluster == "auto":
        return
    target = cluster.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise UserError(f"{source} {cluster!r}: expected auto, host:port or ray://host:port")
    if cluster.startswith("ray://"):
        try:
            import grpc  # noqa: F401  (what Ray's client needs beyond ray itself)
        except ImportError:
            import ray

            raise UserError(f"{source} {cluster!r}: Ray's client is not installed here; install it with "
                            f"`pip install 'ray[client]=={ray.__version__}'`, or give the head's GCS address "
                            "(host:6379) from a node of the cluster") from None
    try:
        conn = socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S)
    except OSError as exc:
        raise UserError(f"{source} {cluster!r}: no Ray cluster answers there ({exc.strerror or exc}, "
                        f"{CONNECT_TIMEOUT_S} s allowed); check that its head runs (`ray status` on it) and that "
                        f"port {port} is open from here, or unset it to run on a local Ray") from None
    with conn:
        # Ray's GCS (and its client server) speak gRPC; a port where something else listens makes ray.init
        # retry for many minutes, deaf to SIGTERM while it waits inside Ray's C++ client. Under TLS
        # (RAY_USE_TLS) the first bytes are a TLS handshake, which this probe cannot tell from anything else.
        if os.environ.get("RAY_USE_TLS", "0").lower() not in ("1", "true") and not _speaks_http2(conn):
            raise UserError(f"{source} {cluster!r}: something answers there but not Ray (no gRPC reply within "
                            f"{CONNECT_TIMEOUT_S} s); check that the address is the head's GCS port (6379 unless "
                            "`ray start --head --port` chose another; `ray status` on the head prints it) or, "
                            "with ray://, its client server's (10001), or unset it to run on a local Ray")


#: HTTP/2's client connection preface and an empty SETTINGS frame (RFC 9113, 3.4 and 6.5).
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def _speaks_http2(conn) -> bool:
    """Whether the peer on ``conn`` answers as an HTTP/2 server, as every gRPC server does: its first frame is
    a SETTINGS frame (type 4 in the fifth byte of the 9-byte header, RFC 9113, 3.4)."""
    try:
        conn.sendall(_H2_PREFACE)
        head = b""
        while len(head) < 9:
            chunk = conn.recv(9 - len(head))
            if not chunk:
                return False
            head += chunk
    except OSError:  # the timeout of the connection included
        return False
    return head[3] == 4


def uses_ray(n_items: int, workers: int, address: str | None = None) -> bool:
    return (cluster_address(address) is not None and n_items > 0) or (n_items > 1 and workers > 1)


@contextlib.contextmanager
def session(*, workers: int = 1, address: str | None = None, tasks: int | None = None):
    """One Ray for every :func:`run` inside the block (a stage that fans out several times pays
    Ray's start-up once); starts nothing when no fan-out would use Ray (``tasks`` known and 1,
    or one worker and no cluster)."""
    if not uses_ray(workers if tasks is None else tasks, workers, address) or _ray_running():
        yield
        return
    _init(workers, address)
    import ray

    try:
        yield
    finally:
        ray.shutdown()


def _ray_running() -> bool:
    import sys

    return "ray" in sys.modules and sys.modules["ray"].is_initialized()


def _init(workers: int, address: str | None) -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no telemetry: the machine may have no internet
    # Relaying a worker's output makes Ray's driver create its tqdm_ray bar manager, which by default
    # replaces builtins.print. A stage's own functions run as __main__, so cloudpickle sends them by
    # value, defaults included; one whose default is the original print then fails to pickle ("not the
    # same object as builtins.print") for every task submitted after the first relayed line. We draw
    # no tqdm_ray bars, so the patch buys nothing.
    os.environ["RAY_TQDM_PATCH_PRINT"] = "0"
    # The workers' lines as they are: Ray folds lines that differ only in their numbers ("[repeated 3x
    # across cluster]"), which are exactly the training's progress lines, and colours its prefixes even
    # when the output is a file.
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    if not sys.stderr.isatty():
        os.environ.setdefault("RAY_COLOR_PREFIX", "0")
    import ray

    cluster = cluster_address(address)
    if cluster is not None:
        check_cluster(cluster, "ray.address" if address else "RAY_ADDRESS")
    import signal
    import threading

    own = signal.getsignal(signal.SIGTERM) if threading.current_thread() is threading.main_thread() else None
    try:
        _join(workers, address, cluster, ray)
    finally:
        # Ray's driver takes SIGTERM over with a C handler that dumps its stack and aborts the stage (nothing
        # unwinds); the stage's own handler (common.errors.run_main) raises instead, and Ray is shut down.
        if callable(own):
            signal.signal(signal.SIGTERM, own)


def _join(workers: int, address: str | None, cluster: str | None, ray) -> None:
    if cluster is None:
        # address="local": a Ray of its own, even where another runs on this machine (ray.init() would join
        # the one a `ray start` or another session left, and refuse num_cpus there)
        ray.init(address="local", num_cpus=workers, include_dashboard=False, configure_logging=False,
                 object_store_memory=OBJECT_STORE_BYTES, log_to_driver=True)
    else:
        from common.errors import UserError

        try:
            ray.init(address=cluster, configure_logging=False, log_to_driver=True, runtime_env=cluster_runtime_env())
        except (ConnectionError, RuntimeError, ValueError) as exc:  # e.g. "auto" where no cluster runs
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
            raise UserError(f"{'ray.address' if address else 'RAY_ADDRESS'} {cluster!r}: Ray could not join it "
                            f"({reason})") from None


#: What a task's process takes from the stage's environment on another node: its numba cache and threads.
TASK_ENV = ("RIDEHAIL_NUMBA_CACHE", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
            "NUMBA_NUM_THREADS")


def cluster_runtime_env() -> dict:
    """Ray's runtime environment of a stage's tasks on a cluster: this checkout on their ``PYTHONPATH`` (the
    nodes see the workspace at the same path, :func:`fanout_task`, so numba also finds its compiled code
    cached under the same source paths) and the stage's environment."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    return {"env_vars": {k: os.environ[k] for k in TASK_ENV if k in os.environ} | {"PYTHONPATH": str(root)}}


@dataclass(frozen=True)
class Files:
    """What a stage's task reads and writes in the workspace, for a cluster whose nodes do not see it.

    ``inputs(item)``: the files and folders the task reads, relative to the workspace (those absent are
    skipped), shipped with it; ``outputs(item)``: those it writes (glob patterns allowed), returned as
    bytes; ``land(item, files)``: writes them into the workspace, on the driver ({relative path: bytes})."""

    inputs: Callable[[Any], list[str]]
    outputs: Callable[[Any], list[str]] = lambda item: []
    land: Callable[[Any, dict[str, bytes]], None] | None = None


def pack(paths: list[str], root: Path) -> dict[str, bytes]:
    """{path relative to ``root``: bytes} of every file at or under ``paths`` (relative to ``root``; glob
    patterns expanded), sorted; an absolute path is refused: a node would read it from its own disk."""
    from common.errors import UserError

    out: dict[str, bytes] = {}
    for rel in paths:
        if os.path.isabs(rel):
            raise UserError(f"ray: {rel}: a path outside the workspace; on a cluster a stage's files must be "
                            "given relative to it (the nodes get them shipped at those paths)")
        for hit in sorted(root.glob(rel)) if any(c in rel for c in "*?[") else [root / rel]:
            for f in sorted(hit.rglob("*")) if hit.is_dir() else [hit] if hit.is_file() else []:
                if f.is_file():
                    out[f.relative_to(root).as_posix()] = f.read_bytes()
    return out


def unpack(files: dict[str, bytes], root: Path) -> None:
    for rel, data in files.items():
        target = root / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)


def fanout_task(fn: Callable, item: Any, shared: Any, workspace: str, shipped: dict | None = None,
                outputs: list[str] | None = None) -> Any:
    """What a Ray worker runs (its process is titled ray::fanout_task while it does).

    Without ``shipped``, in the stage's workspace: the jobs' paths are relative to it, and a worker's own
    directory is Ray's. With ``shipped`` (a cluster: :class:`Files`), in a temporary folder of its own
    holding those files at their workspace paths; returns ``(result, {path: bytes} of outputs)``."""
    if shipped is not None:
        import tempfile

        back = os.getcwd()
        with tempfile.TemporaryDirectory(prefix="ridehail-task-") as tmp:
            unpack(shipped, Path(tmp))
            os.chdir(tmp)
            try:
                result = fn(item, shared)
                return result, pack(outputs or [], Path(tmp))
            finally:
                os.chdir(back)
    if os.getcwd() != workspace:
        if not os.path.isdir(workspace):
            import socket

            from common.errors import UserError

            raise UserError(f"ray: the stage's workspace {workspace} is not on node {socket.gethostname()}: the "
                            "cluster's nodes must see it at the same path (a shared file system; see "
                            "docs/experiments.md)")
        os.chdir(workspace)
    return fn(item, shared)


class _Lines:
    """Progress as one line per finished task, for output that is not a terminal (a bar's carriage returns
    would run into the workers' relayed lines in a log)."""

    def __init__(self, label: str, total: int):
        import time

        self.label, self.total, self.n, self.t0, self.clock = label, total, 0, time.monotonic(), time.monotonic

    def update(self, k: int = 1) -> None:
        self.n += k
        print(f"{self.label}: {self.n}/{self.total} done after {self.clock() - self.t0:.0f} s", file=sys.stderr,
              flush=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


def _bar(label: str | None, total: int):
    """Progress of finished tasks on stderr: a tqdm bar on a terminal, a line per task otherwise (none
    without a label)."""
    from tqdm import tqdm

    if label is not None and not sys.stderr.isatty():
        return _Lines(label, total)
    return tqdm(total=total, desc=label, unit="task", file=sys.stderr, disable=label is None, mininterval=5,
                dynamic_ncols=True)


def run(fn: Callable[[Any, Any], Any], items: Sequence[Any], *, workers: int = 1, address: str | None = None,
        shared: Any = None, label: str | None = None, files: Files | None = None) -> list[Any]:
    """``[fn(item, shared) for item in items]``, as Ray tasks when there is more than one at a time;
    with ``label``, a progress bar of the finished items. ``files``: what the tasks read and write, shipped
    to and from them on a cluster (in this process and on a local Ray they use the workspace itself)."""
    items = list(items)
    if not uses_ray(len(items), workers, address):
        with _bar(label, len(items)) as bar:
            out = []
            for item in items:
                out.append(fn(item, shared))
                bar.update()
            return out
    started = not _ray_running()
    if started:
        _init(min(workers, len(items)), address)
    import ray

    try:
        task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(fanout_task)
        ref = ray.put(shared)
        ship = files is not None and cluster_address(address) is not None
        here = Path.cwd()
        futures = [task.remote(fn, item, ref, os.getcwd(), pack(files.inputs(item), here) if ship else None,
                               files.outputs(item) if ship else None) for item in items]
        try:
            pending = list(futures)
            with _bar(label, len(futures)) as bar:
                while pending:
                    done, pending = ray.wait(pending, num_returns=1)
                    ray.get(done)  # a task's error now, not after the others
                    bar.update(len(done))
            results = ray.get(futures)
            if not ship:
                return results
            for item, (_, written) in zip(items, results):
                if files.land is not None:
                    files.land(item, written)
            return [result for result, _ in results]
        except ray.exceptions.RayTaskError as err:
            # fn raised: re-raise the original exception (a UserError prints as one line).
            cause = getattr(err, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from None
            raise
        except ray.exceptions.RayError as err:  # a worker died more often than retried, a node lost, ...
            from common.errors import UserError

            raise UserError(f"ray: a task failed {MAX_RETRIES + 1} times without raising "
                            f"({type(err).__name__}; its log is above)") from None
    finally:
        if started:
            ray.shutdown()

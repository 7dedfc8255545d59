"""Running the grid's runs on a Ray cluster (`trials --executor ray`): the same tasks as execute.py's,
the same rows, handed to the same on_done in the driver, which alone records them.

    cluster = connect(address)      # None: a local Ray instance; "auto": this machine's cluster
    execute(tasks, backend, workers, unbatched, on_done, cluster, retries=RETRIES)
    disconnect(cluster)

What a task holds, declared to Ray's scheduler:
- cpu backend: one task a run with `threads` CPUs (its rollout threads; threads_per_run shares the
  cluster's CPUs out among the `workers` runs in flight, never more than one node has).
- mjx or warp, unbatched: one task a run holding one GPU (where the cluster has GPUs; else CPUs).
- mjx, batched (the default there): the runs are dealt into `workers` shards and each shard is one
  task holding one GPU that advances all its episodes together in one batched runner
  (planning/batched.py), streaming each record back the moment its episode ends. The stacked program
  is compiled once a shard (for its few robot-axis sizes), not once a run: what an actor per GPU
  keeping its compiled imagination would buy, with no actor state to lose with a node. Give as many
  --workers as the cluster has GPUs.

Only the driver touches the sweep folder: a task receives its terrain file's bytes (put in Ray's
object store once a file, so the nodes need no shared file system) and returns its row and run
record; the driver writes the per-move file (execute.finish_row) and calls on_done.

Failures: a task that raised, or whose worker or node was lost, is submitted again by the driver, up
to `retries` times; a shard again with only its runs not yet recorded. Ray's own retries
(max_retries, retry_exceptions) would resubmit the same way, but unseen by the driver and, for a
shard, with its recorded runs again. When the retries are spent, each run's error row goes to
on_done ({"error": the last traceback, "key", "attempts": [{"node", "error"}, ...]}), so that the
sweep records it in errors.jsonl and goes on. Stopping (Ctrl-C, SIGTERM, an exception in on_done)
cancels every task in flight; their runs are not recorded, so a rerun runs them.

Ray is imported here only, and only when a function is called: it is an optional extra
(pip install -e ".[ray]").
"""

from __future__ import annotations

import collections
import logging
import os
import re
import socket
from typing import NamedTuple

from mjx_imagine.errors import InputError
from mjx_imagine.studies.trials import execute as local

RETRIES = 2  # a failed task is tried again this many times before its runs go to errors.jsonl
WAIT_SECONDS = 0.5  # ray.wait's longest block: signals reach the driver's handlers this often
PROBE_SECONDS = 5.0  # an --address that accepts no connection in this long is unreachable
GCS_PORT = 6379  # `ray start --head`'s default port, for an --address without one


class Cluster(NamedTuple):
    """The Ray cluster a sweep runs on (alive nodes only)."""
    address: str  # the GCS address joined
    nodes: int
    cpus: int
    node_cpus: int  # the most CPUs one node has
    gpus: int
    owned: bool  # whether connect() called ray.init (and disconnect() calls ray.shutdown)

    def describe(self) -> dict:
        return {"address": self.address, "nodes": self.nodes, "cpus": self.cpus, "gpus": self.gpus}


def _import_ray():
    try:
        import ray
    except ImportError:
        raise InputError("--executor ray needs Ray on this machine and on every node: "
                         "pip install -e '.[ray]'") from None
    return ray


def _auto_address(given: str) -> str | None:
    """The address ray.init("auto") would join: RAY_ADDRESS, else the cluster `ray start` last
    started on this machine (its address file, which outlives a cluster stopped by a signal), found
    by Ray's own lookup; None where this Ray version has none (ray.init then looks for itself)."""
    try:
        from ray._private.services import canonicalize_bootstrap_address
    except ImportError:
        return None
    try:
        return canonicalize_bootstrap_address(given)
    except (ConnectionError, ValueError) as e:
        raise InputError(f"cannot join a Ray cluster at {given}: "
                         f"{str(e).strip().splitlines()[0]}") from None


def _probe(address: str, named: str | None = None) -> None:
    """Raises InputError unless something accepts a TCP connection at `address` (host[:port]):
    ray.init itself waits minutes on a closed port, and fills stderr while it does. `named`: how
    the user gave it, if not as `address`."""
    host, sep, port = address.rpartition(":")
    if not sep:
        host, port = address, str(GCS_PORT)
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"--address {address!r} is not host:port or auto (the head's address, "
                         f"as `ray start --head` prints it)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_SECONDS).close()
    except OSError as e:
        reason = e.strerror or type(e).__name__
        where = address if named is None else f"{named} ({address})"
        raise InputError(f"cannot reach a Ray cluster at {where}: {reason}") from None


def _describe(ray, owned: bool) -> Cluster:
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    cpus = [int(n["Resources"].get("CPU", 0)) for n in nodes]
    return Cluster(ray.get_runtime_context().gcs_address, len(nodes), sum(cpus), max(cpus, default=0),
                   sum(int(n["Resources"].get("GPU", 0)) for n in nodes), owned)


def connect(address: str | None) -> Cluster:
    """Joins the Ray cluster at `address` ("auto": the one this machine belongs to; None: starts a
    local Ray instance on this machine's cores); a driver already connected (ray.init called by its
    caller) keeps its connection. Raises InputError with one line when Ray is missing or the
    cluster cannot be reached or has no CPU."""
    ray = _import_ray()
    if address == "auto":
        found = None if ray.is_initialized() else _auto_address(address)
        if found is not None:
            _probe(found, named="auto")
            address = found
    elif address is not None:
        _probe(address)
    if ray.is_initialized():
        cluster = _describe(ray, owned=False)
        if address not in (None, "auto") and address != cluster.address:
            raise InputError(f"this process is already connected to the Ray cluster at "
                             f"{cluster.address}, not {address}")
    else:
        # Ray's own logging would interleave with the sweep's progress lines; its errors still show.
        options = dict(logging_level=logging.ERROR, log_to_driver=False)
        if address is None:
            options["include_dashboard"] = False  # not needed to run tasks; it starts faster without
        try:
            ray.init(address="local" if address is None else address, **options)
        except ConnectionError as e:
            raise InputError(f"cannot join a Ray cluster at {address}: "
                             f"{str(e).strip().splitlines()[0]}") from None
        cluster = _describe(ray, owned=True)
    if cluster.cpus < 1:
        disconnect(cluster)
        raise InputError(f"the Ray cluster at {cluster.address} has no CPU to run tasks on")
    return cluster


def disconnect(cluster: Cluster) -> None:
    """Leaves the cluster (stopping the local instance connect started); a connection made by the
    caller is left as it was."""
    if cluster.owned:
        import ray

        ray.shutdown()


def resolve_backend(backend: str, cluster: Cluster) -> str:
    """"auto" on a cluster: mjx where the cluster has GPUs (not this machine: the driver may have
    none), else cpu."""
    if backend == "auto":
        return "mjx" if cluster.gpus else "cpu"
    return backend


def threads_per_run(cluster: Cluster, workers: int, runs: int) -> int:
    """The CPU threads each run gets (and declares): the cluster's CPUs shared out among the runs in
    flight, at most one node's worth (a task runs on one node)."""
    return max(1, min(cluster.node_cpus, cluster.cpus // max(1, min(workers, runs or 1))))


def in_flight_per_node(cluster: Cluster, workers: int, threads: int) -> int:
    """The most runs in flight on one node: what one node's memory must hold."""
    return max(1, min(workers, cluster.node_cpus // max(1, threads)))


def resources(backend: str, threads: int, cluster: Cluster) -> dict:
    """What one task declares: a GPU for mjx and warp where the cluster has one (and a CPU for its
    real world), else `threads` CPUs."""
    if backend != "cpu" and cluster.gpus:
        return {"num_gpus": 1, "num_cpus": 1}
    return {"num_cpus": threads}


def _run(task: dict, terrain_file: bytes) -> dict:
    """One run in a Ray worker (execute.episode): its row so far and its run record."""
    os.environ.setdefault("XLA_FLAGS", local.WORKER_XLA_FLAGS)  # before this worker first loads JAX
    row, record = local.episode(task, terrain_file)
    return {"row": row, "record": record}


def _run_shard(tasks: list[dict], *terrain_files: bytes):
    """Runs the shard's episodes together in one batched runner in a Ray worker; yields each one's
    {"index", "row", "record"} the moment it ends. (The terrain files come as separate arguments:
    Ray resolves an ObjectRef to its value only there, not inside a list.)"""
    from mjx_imagine.planning import batched

    jobs, rows = local.batched_jobs(tasks, list(terrain_files))
    for i, record in batched.iter_batched(jobs):
        yield {"index": i, "row": rows[i], "record": record}


def _failure(ray, e: Exception) -> tuple[str, dict]:
    """A failed attempt's full text and its {"node", "error"} (the error's last line)."""
    if isinstance(e, ray.exceptions.RayTaskError):  # the run raised: its traceback, from the worker
        # "ray::_run() (pid=..., ip=...)", then the worker's traceback; Ray colours the first line.
        text = re.sub(r"\x1b\[[0-9;]*m", "", str(e))
        node = re.search(r"ip=([^,)\s]+)", text)
        node = node and node.group(1)
        cause = getattr(e, "cause", None)
        line = f"{type(cause).__name__}: {cause}" if cause is not None else text.strip().splitlines()[-1]
    else:  # the worker or its node was lost, or Ray could not run the task
        text = f"{type(e).__name__}: {e}"
        node = None
        line = text.strip().splitlines()[0]
    return text, {"node": node, "error": line}


class _Terrains:
    """Each terrain file's bytes in Ray's object store, put once however many runs load it."""

    def __init__(self, ray):
        self.ray = ray
        self.refs: dict[str, object] = {}

    def __getitem__(self, path: str):
        if path not in self.refs:
            with open(path, "rb") as f:
                self.refs[path] = self.ray.put(f.read())
        return self.refs[path]


def execute(tasks: list[dict], backend: str, workers: int, unbatched: bool, on_done, cluster: Cluster,
            retries: int = RETRIES, on_retry=None) -> None:
    """Runs every task on the cluster, at most `workers` tasks in flight (see the module docstring),
    calling on_done(row) in this process as each run ends, or its error row once its retries are
    spent. on_retry(keys, attempt, failure) is called before a failed task is submitted again."""
    if not tasks:
        return
    ray = _import_ray()
    threads = tasks[0]["threads"]
    options = dict(resources(backend, threads, cluster), max_retries=0)
    terrains = _Terrains(ray)
    if backend == "mjx" and not unbatched:
        remote = ray.remote(_run_shard).options(num_returns="streaming", **options)
        shards = [tasks[i::workers] for i in range(min(workers, len(tasks)))]
        _stream(ray, remote, shards, terrains, on_done, retries, on_retry)
    else:
        _each(ray, ray.remote(_run).options(**options), tasks, workers, terrains, on_done, retries,
              on_retry)


def _error_row(task: dict, text: str, attempts: list[dict]) -> dict:
    return {"error": text, "key": task["row"]["key"], "attempts": attempts}


def _each(ray, remote, tasks, workers, terrains, on_done, retries, on_retry) -> None:
    """One task a run, `workers` in flight; a failed one is submitted again at the queue's head."""
    queue = collections.deque((task, []) for task in tasks)
    running: dict = {}  # ObjectRef -> (task, its failed attempts so far)
    try:
        while queue or running:
            while queue and len(running) < workers:
                task, attempts = queue.popleft()
                running[remote.remote(task, terrains[task["terrain_path"]])] = (task, attempts)
            ready, _ = ray.wait(list(running), num_returns=1, timeout=WAIT_SECONDS)
            for ref in ready:
                task, attempts = running.pop(ref)
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayError as e:
                    text, failed = _failure(ray, e)
                    attempts = attempts + [failed]
                    if len(attempts) <= retries:
                        if on_retry is not None:
                            on_retry([task["row"]["key"]], len(attempts), failed)
                        queue.appendleft((task, attempts))
                    else:
                        on_done(_error_row(task, text, attempts))
                    continue
                on_done(local.finish_row(task, out["row"], out["record"]))
    finally:
        for ref in running:  # stopped early: the runs in flight are not recorded, a rerun runs them
            ray.cancel(ref, force=True)


def _stream(ray, remote, shards, terrains, on_done, retries, on_retry) -> None:
    """One streaming task a shard; a failed shard is submitted again with its runs not yet recorded."""
    running: dict = {}  # ObjectRefGenerator -> (its tasks, indices recorded, failed attempts so far)

    def submit(shard, attempts):
        gen = remote.remote(shard, *(terrains[t["terrain_path"]] for t in shard))
        running[gen] = (shard, set(), attempts)

    for shard in shards:
        submit(shard, [])
    try:
        while running:
            ready, _ = ray.wait(list(running), num_returns=1, timeout=WAIT_SECONDS)
            for gen in ready:
                shard, recorded, attempts = running[gen]
                try:
                    item = ray.get(next(gen))
                except StopIteration:
                    del running[gen]
                    continue
                except ray.exceptions.RayError as e:
                    del running[gen]
                    text, failed = _failure(ray, e)
                    attempts = attempts + [failed]
                    left = [t for i, t in enumerate(shard) if i not in recorded]
                    if len(attempts) <= retries:
                        if on_retry is not None:
                            on_retry([t["row"]["key"] for t in left], len(attempts), failed)
                        submit(left, attempts)
                    else:
                        for task in left:
                            on_done(_error_row(task, text, attempts))
                    continue
                recorded.add(item["index"])
                on_done(local.finish_row(shard[item["index"]], item["row"], item["record"]))
    finally:
        for gen in running:
            ray.cancel(gen, force=True)

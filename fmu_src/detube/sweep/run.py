"""Running a sweep on Dask: batches of cases as ordinary tasks, set-up a worker in a ``WorkerPlugin``.

Each task runs a batch of cases (one case where a case takes long, up to ``MAX_BATCH`` cheap ones, sized from the
kind's estimate to take about ``TASK_S``) and returns their results; this process writes each batch's rows as it
arrives (``as_completed``). Dask places the tasks, gives new workers theirs (an adaptive cluster grows for the
queue, the dashboard shows the cases) and runs again elsewhere the tasks of a worker that dies; after a task's
worker has died ``distributed.scheduler.allowed-failures`` + 1 times it is a ``KilledWorker``: a batch is then split
into single cases, and a single case is recorded ``lost``. The plugin checks on each worker, also one that joins
later, that it runs this process's detube (the results are filed under a hash of the sources), unpickles the case
kind and sets it up (the FMU loaded, ngspice started) once, outside the cases' time.
"""
import logging
import os
import sys
import time
import uuid

from .base import SweepError, SweepInterrupted, one_line

TASK_S = 1.0  # a task costs the engine about 10 ms (``detube bench sweep`` prints it a case): 1% of a 1-s task
MAX_BATCH = 100


def _count(n, what):
    return f"{n} {what}" + ("" if n == 1 else "s")


def run_tasks(client, kind, todo, outputs, record):
    """Run ``todo`` ([(case number, hash, parameters)]) on ``client``'s cluster; ``record(batch, results, running)``
    is called with each batch's results as they arrive (``running()``: the case hashes each worker holds, by
    address). Returns the number of cases run and the seconds from the first task sent (after the set-up) to the
    last result. Raises SweepError when a worker cannot run the cases."""
    import cloudpickle
    from distributed import KilledWorker, as_completed

    from .worker import SweepSetup, run_cases, worker_code

    name = f"detube-sweep-{uuid.uuid4().hex}"
    try:
        client.register_plugin(SweepSetup(cloudpickle.dumps(kind), worker_code()), name=name)
    except SweepError as e:
        raise SweepError(f"the cluster cannot run the cases: {e} (0 of {len(todo)} cases run)") from None
    except OSError as e:  # the plugin's broadcast lost a worker: its set-up kills it (or it died meanwhile)
        raise SweepError(f"a worker was lost while the case kind was being set up on it ({one_line(e)}): the kind's "
                         f"setup kills its worker (0 of {len(todo)} cases run)") from None
    threads = sum(client.nthreads().values()) or 1
    one = kind.estimate_s(todo[0][2])
    size = max(1, min(MAX_BATCH, int(TASK_S / one) if one else 1, len(todo) // (4 * threads)))
    tasks = {}  # task key -> (its future, its cases)

    def submit(batch):
        f = client.submit(run_cases, name, [p for _, _, p in batch], outputs, pure=False,
                          key=f"detube-cases-{uuid.uuid4().hex}")
        tasks[f.key] = (f, batch)
        return f

    def running():
        return {w: [h for k in keys if k in tasks for _, h, _ in tasks[k][1]]
                for w, keys in client.processing().items()}

    t0 = time.perf_counter()
    done = as_completed([submit(todo[i:i + size]) for i in range(0, len(todo), size)], with_results=True,
                        raise_errors=False)
    ran = 0
    try:
        for f, out in done:
            _, batch = tasks.pop(f.key)
            if f.status == "error":  # as_completed gives (type, exception, traceback) for a task that raised
                out = out[1]
            if isinstance(out, KilledWorker) and len(batch) > 1:
                done.update([submit([c]) for c in batch])  # which case kills its workers: each alone
                continue
            if isinstance(out, KilledWorker):
                out = [{"outputs": {}, "status": "lost", "error": f"its worker died {out.allowed_failures + 1} "
                        f"times while running it (Dask's KilledWorker: distributed.scheduler.allowed-failures = "
                        f"{out.allowed_failures})"}]
            elif isinstance(out, SweepError):
                raise SweepError(f"{out} ({ran} of {len(todo)} cases run; the table is written)")
            elif isinstance(out, BaseException):
                out = [{"outputs": {}, "status": "failed", "error": one_line(out)}] * len(batch)
            record(batch, out, running)
            ran += len(batch)
    finally:
        client.cancel([f for f, _ in tasks.values()])
        try:
            client.unregister_worker_plugin(name)
        except Exception:  # a worker gone meanwhile: the scheduler has dropped the plugin all the same
            pass
    return ran, time.perf_counter() - t0


def _duration(s):
    if s < 120:
        return f"{s:.2g} s" if s < 10 else f"{s:.0f} s"
    return f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h"


def run_sweep(sweep, out, scheduler=None, workers=None, timeout=10.0, retry_failed=False, client=None,
              on_result=None, progress=True, log=None, plot=True):
    """Run the cases of ``sweep`` not yet in ``out`` (by content hash; with ``retry_failed`` also those that failed
    or were lost) on Dask (``client``, else ``connect(scheduler, workers, timeout)``), writing each result as it
    arrives; then the Parquet table and the figures. Before the cases, ``log`` (default: stderr) gets their number
    and estimated time. A worker that dies in a case has it run again on another worker (up to
    ``distributed.scheduler.allowed-failures`` times, then the case is ``lost``). Ctrl-C (KeyboardInterrupt) writes
    the tables and raises SweepInterrupted; a rerun completes them. ``on_result(row, client, running)`` is called
    after each row is added (``running()`` gives the case hashes each worker holds, by address: the tests kill a
    worker with it). Returns a dict: total, done_before, ran, failed, seconds (from the first case sent to the last
    result), out. Raises SweepError (a scheduler that does not answer, a cluster that cannot run the cases)."""
    from .figures import plot_results
    from .table import TAIL, ResultTable, column_types

    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    types = column_types(sweep)
    table = ResultTable(out, types)
    renames = {o: (f"out.{o}" if f"out.{o}" in types else o) for o in sweep.outputs}
    todo, seen = [], set()
    for i, p in enumerate(sweep.cases):
        h = sweep.case_hash(p)
        if h in seen:
            continue
        seen.add(h)
        old = table.rows.get(h)
        if old is not None:
            old["case"] = i  # its number in this sweep file (an edited file may number the cases anew)
            if old["status"] == "ok" or not retry_failed:
                continue
        todo.append((i, h, p))
    skipped = len(seen) - len(todo)
    summary = {"total": len(seen), "done_before": skipped, "ran": 0, "failed": 0, "seconds": 0.0, "out": str(out)}
    bar = Progress(len(todo), skipped) if progress else None

    def record(batch, results, running):
        for (i, h, p), r in zip(batch, results):
            row = {"case": i, "hash": h, **p, **{renames[o]: v for o, v in r["outputs"].items()},
                   **{k: r.get(k) for k in TAIL}}
            table.add(row)
            summary["ran"] += 1
            summary["failed"] += r["status"] != "ok"
            if bar:
                bar.update(r["status"])
            if on_result:
                on_result(row, client, running)
        table.flush()

    own = cluster = None
    try:
        if todo:
            if client is None:
                client, cluster = own = connect(scheduler, workers, timeout)
            nthreads = client.nthreads()
            threads = sum(nthreads.values()) or 1
            one = sweep.kind.estimate_s(todo[0][2])
            log(f"{len(todo)} cases to run ({skipped} done before) on {_count(len(nthreads), 'worker')}"
                f"{'' if threads == len(nthreads) else ', ' + _count(threads, 'thread')}" +
                (f": about {_duration(one * len(todo) / threads)} ({_duration(one)} a case, the kind's estimate)"
                 if one else ""))
            sweep.kind.prepare(log)  # e.g. the FMU, built here; a worker on another machine builds its own
            try:
                _, summary["seconds"] = run_tasks(client, sweep.kind, todo, sweep.outputs, record)
            except KeyboardInterrupt:
                if bar:
                    bar.update(None, final=True)
                raise SweepInterrupted(f"interrupted: {summary['ran']} of {len(todo)} cases run, "
                                       f"{skipped} done before; the table is written; run the same command again "
                                       "to finish") from None
            if bar:
                bar.update(None, final=True)
    finally:
        table.close()
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    if plot:
        plot_results(sweep, [r for r in table.sorted_rows() if r["hash"] in seen], out, types)
    return summary


class Progress:
    """One line on stderr: done/total, failed, rate and time left (rewritten in place on a terminal, printed every
    few seconds otherwise)."""

    def __init__(self, total, skipped, stream=sys.stderr):
        self.total, self.skipped, self.stream = total, skipped, stream
        self.done = self.failed = 0
        self.t0 = time.monotonic()
        self.last = 0.0
        self.tty = getattr(stream, "isatty", lambda: False)()

    def update(self, status, final=False):
        if status is not None:
            self.done += 1
            self.failed += status != "ok"
        now = time.monotonic()
        if not final and now - self.last < (0.2 if self.tty else 5.0):
            return
        self.last = now
        el = now - self.t0
        left = (self.total - self.done) * el / self.done if self.done else float("nan")
        width = 24
        fill = int(width * self.done / self.total) if self.total else width
        line = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} done, {self.failed} failed, "
                f"{el:.0f} s, {'?' if left != left else f'{left:.0f}'} s left")
        if self.skipped:
            line += f" ({self.skipped} done before)"
        self.stream.write(("\r" + line + ("\n" if final else "")) if self.tty else line + "\n")
        self.stream.flush()


def connect(scheduler=None, workers=None, timeout=10.0):
    """A Dask client: on the scheduler at ``scheduler`` (an existing cluster; SweepError if it does not answer within
    ``timeout`` s), or on a new LocalCluster of ``workers`` single-threaded worker processes (default: one per core;
    processes, because PySpice's ngspice is one per process). Returns (client, cluster or None)."""
    import warnings

    import dask
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    if scheduler:
        try:
            return Client(scheduler, timeout=timeout), None
        except Exception as e:  # distributed raises OSError/TimeoutError/ValueError depending on the address
            raise SweepError(f"scheduler {scheduler!r} did not answer within {timeout:g} s: {one_line(e)}") from None
    # This cluster shares its cores with its own cases: Dask's statistical profiler (it samples each task's stack
    # every 10 ms, holding the GIL) is off, and the event-loop health check, the system monitor and the memory
    # monitor run less often. One task a thread on a worker (worker-saturation 1): a worker that dies charges
    # every task it holds towards KilledWorker, so it holds only the case it runs.
    dask.config.set({"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                     "distributed.admin.system-monitor.interval": "5s",
                     "distributed.worker.memory.monitor-interval": "1s",
                     "distributed.scheduler.worker-saturation": 1.0})
    # no dashboard; the scheduler's small HTTP server moves to a free port when 8787 is taken: not worth a warning
    warnings.filterwarnings("ignore", message="Port 8787 is already in use")
    # the workers log only what is critical: at shutdown a worker's heartbeat may find the scheduler gone and log
    # it as an error with a traceback, while what a case raises is in its row
    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.CRITICAL, preload=["detube.sweep.worker"])
    return Client(cluster), cluster

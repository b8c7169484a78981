"""What runs on the workers: the sweep's set-up (a ``WorkerPlugin``), the task that runs a batch of cases, and the
LocalCluster's preload. Imported by the workers, and by the sweep only when it runs (it imports distributed)."""
import asyncio

from distributed import WorkerPlugin

from .. import __version__
from .base import SweepError, one_line
from .kinds import execute


def worker_code():
    """The detube that runs cases here: its version and a digest of its sources."""
    from ..fmu.cache import package_digest

    return f"detube {__version__}, sources {package_digest()}"


class SweepSetup(WorkerPlugin):
    """The sweep's set-up on each worker: its detube checked against the sweep's (``code``), the case kind unpickled
    from ``kind_blob`` (inside ``setup``: a kind whose module the worker lacks fails here, with the reason, rather
    than in unpickling the plugin) and its ``setup()`` run in the worker's thread, where the cases run. An exception
    of ``kind.setup`` is left to the first case, which records it; a failed check raises SweepError."""

    def __init__(self, kind_blob, code):
        self.kind_blob, self.code = kind_blob, code
        self.kind = self.why = None

    async def setup(self, worker):
        import pickle

        here = worker_code()
        if here != self.code:
            self.why = (f"worker {worker.address} runs {here}, this sweep {self.code}: install the same detube on "
                        "every worker")
            raise SweepError(self.why)
        try:
            kind = pickle.loads(self.kind_blob)
        except Exception as e:
            self.why = f"worker {worker.address}: {one_line(e)}"
            raise SweepError(self.why) from None
        try:
            await asyncio.get_running_loop().run_in_executor(worker.executors["default"], kind.setup)
        except Exception:  # the first case runs setup again and records what it raises
            pass
        self.kind = kind


def run_cases(plugin, cases, outputs):
    """The task: ``execute`` each of ``cases`` with the kind set up on this worker by the plugin named ``plugin``.
    Raises SweepError where the set-up failed here."""
    from distributed import get_worker

    w = get_worker()
    setup = w.plugins.get(plugin)
    if setup is None or setup.kind is None:
        raise SweepError(getattr(setup, "why", None) or f"worker {w.address}: the sweep's set-up did not reach it")
    return [execute(setup.kind, p, outputs, w.address) for p in cases]


def dask_setup(worker):
    """Preload of the LocalCluster's workers (also of one restarted after a crash): Ctrl-C in the terminal reaches
    the whole process group; the workers leave it to this process, which writes the tables and stops them."""
    import signal

    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread of the worker process: nothing to do
        pass

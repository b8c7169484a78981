"""A case function for the sweep's tests that the workers import by name (a LocalCluster's workers are spawned with
this process's ``sys.path``, which holds the tests' folder)."""
import os
import signal


def crash_at_2kv(params):
    """Echo the parameters, except for u = 2 kV, where it kills the process that runs it (the worker): a case that
    kills every worker it is sent to."""
    if params["u"] == 2000.0:
        os.kill(os.getpid(), signal.SIGKILL)
    return dict(params)

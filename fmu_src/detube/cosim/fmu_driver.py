"""DielectricTube.fmu through FMPy's low-level FMU2Slave: set and get by name, steps, FMU state, log capture."""
from ctypes import byref

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

OK, DISCARD = 0, 2


class FmuTube:
    """One instance of the FMU. ``params`` are set in initialisation mode (SI values by variable name), ``start``
    inputs too. ``init_error`` holds the exception if initialisation failed (the messages say why)."""

    def __init__(self, path, name="tube", params=None, start=None, unzip=None):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.kind = {v.name: v.type for v in self.md.modelVariables}
        self.unzip = unzip or extract(str(path))
        self.messages = []

        def logger(env, inst, status, cat, msg):
            self.messages.append(msg.decode() if isinstance(msg, bytes) else str(msg))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = defaultCallbacks.allocateMemory
        cb.freeMemory = defaultCallbacks.freeMemory
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:
            pass
        self._callbacks = cb  # kept alive as long as the instance
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                           modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.s.instantiate(loggingOn=True, callbacks=cb)
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        for k, v in {**(params or {}), **(start or {})}.items():
            self.set(k, v)
        self.t = 0.0
        self.init_error = None
        try:
            self.s.exitInitializationMode()
        except FMICallException as e:
            self.init_error = e

    def set(self, name, value):
        k, vr = self.kind[name], [self.vr[name]]
        if k == "Real":
            self.s.setReal(vr, [float(value)])
        elif k == "Integer":
            self.s.setInteger(vr, [int(value)])
        else:
            self.s.setBoolean(vr, [bool(value)])

    def get(self, name):
        k, vr = self.kind[name], [self.vr[name]]
        if k == "Real":
            return self.s.getReal(vr)[0]
        if k == "Integer":
            return self.s.getInteger(vr)[0]
        if k == "String":
            v = self.s.getString(vr)[0]
            return v.decode() if isinstance(v, bytes) else v
        return bool(self.s.getBoolean(vr)[0])

    def reals(self, names):
        """Several Real outputs in one getReal call, as a dict."""
        return dict(zip(names, self.s.getReal([self.vr[n] for n in names])))

    def step(self, h=1e-3, **inputs):
        """Set inputs and do one step; return the fmi2 status (0 ok, 2 discard, 3 error)."""
        for k, v in inputs.items():
            self.set(k, v)
        try:
            self.s.doStep(self.t, h)
        except FMICallException as e:
            return e.status
        self.t += h
        return OK

    def last_message(self):
        return self.messages[-1] if self.messages else ""

    def close(self):
        self.s.terminate()
        self.s.freeInstance()

"""An exception the model did not foresee reaches the user named, with the call, as fmi2Error.

Real failures of the built FMU through fmpy, each in a subprocess (they change process-wide
limits): a RecursionError (the host lowers the recursion limit, which the FMU's Python shares)
and a MemoryError (an address-space limit just above what the process holds, before a step
that rebuilds the exact flow and so allocates). Both become fmi2Error with
"fmi2DoStep: <Exception>: <message> (<file>:<line> in <function>)" in the log, and the
instance runs again after fmi2Reset. (Before, both were fmi2Fatal: the instance was lost.)
"""
from __future__ import annotations

import subprocess
import sys
import textwrap


PRELUDE = """
import inspect, resource, sys
import numpy.fft
numpy.fft.rfft([1.0, 2.0])          # numpy imports its FFT module lazily: map it before the limit
from rigidfmu_scenarios.harness import Fmu, listening, status_of
f = Fmu(sys.argv[1])


def report_and_reset(inst, status, log):
    print("STATUS", status)
    print(log.text())
    inst.reset()
    f.start(inst, {})
    inst.doStep(0.0, 0.01)
    print("RESET OK", f.get(inst, "E"))
"""

RECURSION = PRELUDE + """
with listening() as log:
    inst = f.new()
    f.start(inst, {"integrator": 1})
    inst.doStep(0.0, 0.01)
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(len(inspect.stack()) + 12)
    status = status_of(inst.doStep, 0.01, 0.01)
    sys.setrecursionlimit(old)
    report_and_reset(inst, status, log)
"""

MEMORY = PRELUDE + """
def vm_size():
    for line in open("/proc/self/status"):
        if line.startswith("VmSize"):
            return int(line.split()[1]) * 1024
with listening() as log:
    inst = f.new()
    # a top close to the vertical: its third-kind series tries every sample size up to 32768
    f.start(inst, {"theta0": 0.02, "omega0": 1.0})
    f.set(inst, {"tau_ext[3]": 1e-3})
    inst.doStep(0.0, 0.01)
    f.set(inst, {"tau_ext[3]": 0.0})          # the exact flow is rebuilt in the next step
    resource.setrlimit(resource.RLIMIT_AS, (vm_size() + 64 * 1024, resource.RLIM_INFINITY))
    status = status_of(inst.doStep, 0.01, 0.01)
    resource.setrlimit(resource.RLIMIT_AS, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
    report_and_reset(inst, status, log)
"""


def _run(script, fmu):
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(script), str(fmu)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


def test_recursion_error_is_named_with_the_call(spinner_fmu):
    out = _run(RECURSION, spinner_fmu)
    assert "STATUS 3" in out
    assert "fmi2DoStep: RecursionError: maximum recursion depth exceeded" in out
    assert ".py:" in out and "did not foresee" in out and "fmi2Reset" in out
    assert "RESET OK" in out


def test_memory_error_is_named_with_the_call(spinner_fmu):
    out = _run(MEMORY, spinner_fmu)
    assert "STATUS 3" in out
    # where the allocation fails depends on the heap the earlier steps left: numpy's array
    # allocation ("MemoryError: Unable to allocate ...") or inside its FFT ("MemoryError
    # (_pocketfft.py:...)"); either way the call and the exception are named
    assert "fmi2DoStep: MemoryError" in out
    assert "did not foresee" in out
    assert "RESET OK" in out


def test_the_memory_a_failed_call_held_in_its_locals_is_released_before_the_message():
    """The AGM that never ended grew a list until the memory ran out; its frames, kept alive by
    the traceback, still held it while the message was formatted ("Python exception (no
    details)"). The guard clears the frames' locals first; the message still names the place."""
    import gc
    import weakref

    from rigidfmu.fmi.unforeseen import FmuFailure, guard

    class Hog:
        pass

    refs = []

    def grows(self):
        hog = Hog()
        hog.data = bytearray(50 << 20)
        refs.append(weakref.ref(hog))
        raise MemoryError("no more")

    wrapped = guard("fmi2DoStep", grows)
    try:
        wrapped(None)
    except FmuFailure as exc:
        gc.collect()
        assert refs[0]() is None                   # freed while the exception is still alive
        assert str(exc).startswith("fmi2DoStep: MemoryError: no more (test_unforeseen.py:")
        assert "in grows); an exception the model did not foresee" in str(exc)
    else:
        raise AssertionError("no FmuFailure")

"""A resource-bounded campaign over random valid inputs of the built FMUs.

    python3 dev.py fuzz [--runs 2000] [--seed 12] [--fmus Satellite Spinner Detumbler]
                        [--jobs 2] [--time-limit 120] [--memory-limit-mib 4096] [--fmu-dir DIR]
                        [--out results/fuzz.json]

Every run draws one valid parameter set (spins, tilts, rates, masses, geometries, orbits from
LEO to beyond GEO and eccentric ones, corner masses, gravity gradient on/off, both
integrators, J_body, tolerances, communication steps from 1 ms to 100 s) and runs the FMU
through fmpy's low-level API in its own process, forked from this one before any FMU is
loaded, under a wall-clock limit (killed past --time-limit) and an address-space limit
(RLIMIT_AS, --memory-limit-mib). A run passes when it

- finishes (no time-out, no crash, no fmi2Fatal) with finite outputs,
- keeps R orthogonal and q a unit quaternion (1e-12),
- keeps what must be conserved within the bounds below (no applied force or torque):
  Satellite: orbital energy and angular momentum (per unit mass; the orbit does not feel
  the attitude), and without the gravity gradient the rotational energy and the spin
  angular momentum R J_c omega; with it, on an axisymmetric body, the spin e . omega about
  the symmetry axis. Spinner: energy, L_z, and on a disk symmetric about the rod omega_3.
  Detumbler: tau = -K (omega - omega_ref) limited to tau_max, also read before a step.
  The bound of a quantity is BOUND_EPS eps (1 + phase) for exact flows (their error is the
  rounding of the phase they are evaluated at, phase = largest |omega| (or orbital rate)
  times t), plus BOUND_TOL tolerance (1 + phase / 100) where a Runge-Kutta scheme may be in
  use (error control holds each step to 1e-2 tolerance; its errors add up over the steps,
  about 36 per radian at the default tolerance),
- freezes the state after an impact, with |r| = R_earth there,
- stays below MAX_RSS_MIB of resident memory,
- or is refused in a way listed in ACCEPTED_REFUSALS, and then does what the refusal says.

It prints the counts, the worst cases of each check with their parameters, the slowest
fmi2DoStep and the peak resident memory, and writes everything to --out as JSON. A fixed-seed
subset runs in the test suite (tests/test_fuzz.py). The inputs are drawn in fuzz_cases.py, the
invariants checked in fuzz_checks.py.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import select
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

from rigidfmu_scenarios import harness
from rigidfmu_scenarios.measure.fuzz_cases import FMUS, make_cases, vec
from rigidfmu_scenarios.measure.fuzz_checks import CHECKERS, InvariantBroken

ROOT = Path(__file__).resolve().parents[2]

MAX_RSS_MIB = 1024

# A refusal counts as a pass only if it is one of these, names what it says, and the campaign
# then does what it asks (restore the FMU state saved before the step and retry shorter steps).
ACCEPTED_REFUSALS = {
    # the bounded work per call (TableLifecycle.MAX_INTERNAL_STEPS): a long step at a fast spin or
    # tight tolerance is refused before any work, naming the step, the tolerance and the spin
    # that set the internal step count, and the longest step that would be accepted
    "step budget": (2, re.compile(
        r"fmi2DoStep: a communication step of \S+ s from t = \S+ s needs about \S+ internal steps "
        r"\((?:internal steps of about \S+ s, set by the error control at the tolerance \S+ and by "
        r"the spin of \S+ rad/s \(at most 1 rad per step\)|steps of at most \S+ s: .*by the torque)"
        r"\), more than the \d+ one fmi2DoStep may take; nothing was computed: restore an FMU "
        r"state \(fmi2SetFMUstate\) and use communication steps of at most (\S+) s")),
    # the same found while stepping (the error control shrank the steps below the estimate)
    "step budget, half-way": (2, re.compile(
        r"fmi2DoStep: a communication step of \S+ s from t = \S+ s took more than the \d+ internal "
        r"steps one fmi2DoStep may take and reached only t = \S+ s; restore an FMU state saved "
        r"before the step \(fmi2SetFMUstate\) and use communication steps (?:of at most (\S+) s|"
        r"much shorter than that)")),
}



# --- one run (in the child process) ------------------------------------------------------------

class Fmu:
    """An extracted FMU: its model description and value references by name."""

    def __init__(self, path: Path, unzipdir: str):
        from fmpy import read_model_description
        self.path, self.dir = Path(path), unzipdir
        self.md = read_model_description(str(path))
        self.var = {v.name: v for v in self.md.modelVariables}
        self.reals = [v for v in self.md.modelVariables
                      if v.causality in ("output", "calculatedParameter") and v.type == "Real"]
        self.bools = [v for v in self.md.modelVariables if v.causality == "output" and v.type == "Boolean"]


def _outputs(f: Fmu, inst) -> dict:
    values = dict(zip((v.name for v in f.reals), inst.getReal([v.valueReference for v in f.reals])))
    if f.bools:
        values.update(zip((v.name for v in f.bools), inst.getBoolean([v.valueReference for v in f.bools])))
    return values


def _set(f: Fmu, inst, values: dict):
    for name, value in values.items():
        v = f.var[name]
        getattr(inst, f"set{v.type}")([v.valueReference], [value])


def run_case(f: Fmu, case: dict) -> dict:
    """Run one case; returns what happened, the invariant errors and the step times."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    log = harness.Log()
    harness._listening.append(log)
    result = {"steps": 0, "max_step_s": 0.0, "checks": {}, "refusals": []}
    inst = FMU2Slave(guid=f.md.guid, unzipDirectory=f.dir,
                     modelIdentifier=f.md.coSimulation.modelIdentifier, instanceName="fuzz")
    checker = CHECKERS[case["fmu"]](case)
    try:
        inst.instantiate(callbacks=harness.callbacks())
        inst.setupExperiment(tolerance=case["tol"], startTime=0.0)
        inst.enterInitializationMode()
        _set(f, inst, case["start"])
        inst.exitInitializationMode()
        out = _outputs(f, inst)
        checker.first(out)
        t, dt = 0.0, case["dt"]
        for k in range(case["n"]):
            if "inputs" in case:
                _set(f, inst, vec("omega", case["inputs"][k]))
                checker.feedthrough(_outputs(f, inst), case["inputs"][k])
            t_next = (k + 1) * dt
            t = _step(inst, t, t_next - t, log, result, FMICallException)
            result["steps"] = k + 1
            checker.check(_outputs(f, inst), t)
        result["outcome"] = "ok"
    except FMICallException as exc:
        result["outcome"] = "status"
        result["status"] = int(exc.status)
    except RefusalNotAccepted as exc:
        result["outcome"] = "refusal not accepted"
        result["message"] = str(exc)
    except InvariantBroken as exc:
        result["outcome"] = "invariant"
        result["message"] = str(exc)
    finally:
        harness._listening.remove(log)
    result["checks"] = checker.worst
    result["log"] = [(s, m[:600]) for s, m in log if s >= 2][-3:]
    if result["outcome"] == "status":
        result["message"] = log.text()[-800:] or "(no message in the log)"
    return result


class RefusalNotAccepted(Exception):
    pass


MAX_RETRIES = 3


def _step(inst, t, h, log, result, FMICallException, depth=0):
    """One communication step, with the FMU state saved before it. An accepted refusal is
    answered as it asks: the state restored and the step split into steps no longer than the
    one advised, each answered the same way; the advice must work within MAX_RETRIES rounds
    (an advice from the estimate before any work can be optimistic, the one from a step
    stopped half-way is measured), and must advise a shorter step each time."""
    saved = inst.getFMUstate()
    n_log = len(log)
    t0 = time.perf_counter()
    try:
        inst.doStep(t, h)
        result["max_step_s"] = max(result["max_step_s"], time.perf_counter() - t0)
    except FMICallException as exc:
        result["max_step_s"] = max(result["max_step_s"], time.perf_counter() - t0)
        text = "\n".join(m for _, m in log[n_log:])
        kind, advised = accepted_refusal(int(exc.status), text)
        if kind is None or advised is None:
            raise RefusalNotAccepted(f"status {int(exc.status)}: {text[:600]}") from None
        if depth >= MAX_RETRIES or not advised < h:
            raise RefusalNotAccepted(f"refused again after {depth} rounds of its advice: "
                                     f"{text[:600]}") from None
        result["refusals"].append(kind)
        result["retry depth"] = max(result.get("retry depth", 0), depth + 1)
        inst.setFMUstate(saved)
        parts = max(2, math.ceil(h / advised * (1.0 + 1e-12)))
        for i in range(parts):
            t_i = t + h * i / parts
            _step(inst, t_i, (t + h * (i + 1) / parts) - t_i, log, result, FMICallException, depth + 1)
    finally:
        inst.freeFMUstate(saved)
    return t + h


def accepted_refusal(status: int, text: str):
    """(kind, advised step or None) if ``text`` is an accepted refusal with that status."""
    for kind, (want, pattern) in ACCEPTED_REFUSALS.items():
        m = pattern.search(text)
        if m and status == want:
            advised = m.group(1)
            return kind, float(advised) if advised else None
    return None, None


# --- the campaign: one forked process per run ---------------------------------------------------

def _child(f: Fmu, case: dict, memory_limit: int, w: int):
    try:
        resource.setrlimit(resource.RLIMIT_AS, (memory_limit, memory_limit))
        result = run_case(f, case)
    except BaseException as exc:          # noqa: BLE001 - everything is reported to the parent
        result = {"outcome": "python exception in the campaign's child",
                  "message": "".join(traceback.format_exception(exc))[-1500:]}
    data = json.dumps(result).encode()
    view = memoryview(data)
    while view:
        view = view[os.write(w, view):]
    os.close(w)
    os._exit(0)


def run_all(cases, fmus: dict, jobs: int, time_limit: float, memory_limit: int, progress=True):
    """Run every case in its own forked process, at most ``jobs`` at a time; returns the results
    in the order of ``cases``, each with the child's peak RSS (from wait4) and its wall time."""
    results = [None] * len(cases)
    pending = list(range(len(cases)))
    running = {}          # fd -> (index, pid, start time, chunks)
    done = 0
    while pending or running:
        while pending and len(running) < jobs:
            i = pending.pop(0)
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:
                os.close(r)
                _child(fmus[cases[i]["fmu"]], cases[i], memory_limit, w)
            os.close(w)
            running[r] = (i, pid, time.monotonic(), [])
        ready, _, _ = select.select(list(running), [], [], 0.2)
        now = time.monotonic()
        for fd in list(running):
            i, pid, t0, chunks = running[fd]
            if fd in ready:
                data = os.read(fd, 1 << 16)
                if data:
                    chunks.append(data)
                    continue
            elif now - t0 <= time_limit:
                continue
            timed_out = fd not in ready
            if timed_out:
                os.kill(pid, signal.SIGKILL)
            _, status, usage = os.wait4(pid, 0)
            os.close(fd)
            del running[fd]
            if timed_out:
                res = {"outcome": f"timeout: killed after {time_limit:g} s"}
            elif chunks:
                res = json.loads(b"".join(chunks))
            else:
                res = {"outcome": f"the process died ({describe_exit(status)})"}
            res["rss_mib"] = usage.ru_maxrss / 1024.0
            res["wall_s"] = now - t0
            if res.get("outcome") == "ok" and res["rss_mib"] > MAX_RSS_MIB:
                res["outcome"] = f"resident memory {res['rss_mib']:.0f} MiB > {MAX_RSS_MIB} MiB"
            results[i] = res
            done += 1
            if progress and not passed(res):
                print(f"  run {i} ({cases[i]['fmu']}) failed: {res.get('outcome')}: "
                      f"{res.get('message', '')[:300]}\n    {describe_case(cases[i])}", flush=True)
            if progress and done % 100 == 0:
                print(f"  {done}/{len(cases)} runs", flush=True)
    return results


def describe_exit(status: int) -> str:
    if os.WIFSIGNALED(status):
        return f"signal {signal.Signals(os.WTERMSIG(status)).name}"
    return f"exit code {os.WEXITSTATUS(status)}"


def passed(res: dict) -> bool:
    return res.get("outcome") == "ok"


def summary(cases, results) -> dict:
    """Counts per FMU, the failures, the worst case of each check, the slowest step, peak RSS."""
    report = {}
    for name in FMUS:
        idx = [i for i, c in enumerate(cases) if c["fmu"] == name]
        if not idx:
            continue
        rs = [results[i] for i in idx]
        worst = {}
        for i in idx:
            for check, (ratio, err, t) in results[i].get("checks", {}).items():
                if ratio > worst.get(check, (-1.0,))[0]:
                    worst[check] = (ratio, err, t, i)
        slowest = max(idx, key=lambda i: results[i].get("max_step_s", 0.0))
        longest = max(idx, key=lambda i: results[i].get("wall_s", 0.0))
        refusals = {}
        for r in rs:
            for kind in r.get("refusals", []):
                refusals[kind] = refusals.get(kind, 0) + 1
        report[name] = {
            "runs": len(rs), "passed": sum(passed(r) for r in rs),
            "failures": [(i, results[i].get("outcome"), results[i].get("message", "")[:800])
                         for i in idx if not passed(results[i])],
            "refusals answered": refusals,
            "doSteps": sum(r.get("steps", 0) for r in rs),
            "worst": worst,
            "slowest doStep": (results[slowest].get("max_step_s", 0.0), slowest),
            "longest run": (results[longest].get("wall_s", 0.0), longest),
            "peak RSS MiB": max(r.get("rss_mib", 0.0) for r in rs),
            "median RSS MiB": sorted(r.get("rss_mib", 0.0) for r in rs)[len(rs) // 2],
        }
    return report


def describe_case(case: dict) -> str:
    s = ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}"
                  for k, v in case["start"].items())
    tol = "default" if case["tol"] is None else f"{case['tol']:.3g}"
    return f"{s}; tolerance {tol}; {case['n']} steps of {case['dt']:.4g} s"


def print_report(cases, results, report):
    for name, r in report.items():
        print(f"\n== {name}: {r['runs']} runs, {r['passed']} passed, {len(r['failures'])} failed; "
              f"{r['doSteps']} doSteps; refusals answered: {r['refusals answered'] or 'none'}")
        t, i = r["slowest doStep"]
        print(f"   slowest fmi2DoStep {t * 1e3:.1f} ms (run {i}: {describe_case(cases[i])})")
        t, i = r["longest run"]
        print(f"   longest run {t:.2f} s (run {i}); peak RSS {r['peak RSS MiB']:.0f} MiB, "
              f"median {r['median RSS MiB']:.0f} MiB")
        print("   worst of each check (error, as a fraction of its bound):")
        for check, (ratio, err, t, i) in sorted(r["worst"].items()):
            print(f"     {check}: {err:.3g} ({ratio:.2g} of the bound) at t = {t:.4g} s, run {i}: "
                  f"{describe_case(cases[i])}")
        for i, outcome, msg in r["failures"][:20]:
            print(f"   FAILED run {i}: {outcome}: {msg}\n      {describe_case(cases[i])}")


def preload(f: Fmu):
    """Instantiate and free the FMU once here, before any fork: its Python package is then
    imported in every child (0.3 s a run less), whose own instance starts from that state as
    the second instance of a process does. fmpy's freeInstance unloads the library again."""
    from fmpy.fmi2 import FMU2Slave
    inst = FMU2Slave(guid=f.md.guid, unzipDirectory=f.dir,
                     modelIdentifier=f.md.coSimulation.modelIdentifier, instanceName="preload")
    inst.instantiate(callbacks=harness.callbacks())
    inst.freeInstance()


def run_cases(fmu_dir: Path, cases, jobs: int = 2, time_limit: float = 120.0,
              memory_limit_mib: int = 4096, progress=False):
    """Extract the FMUs the cases use, preload them, run every case in its own process."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # no BLAS threads before the forks
    from fmpy import extract
    names = sorted({c["fmu"] for c in cases})
    dirs = {name: extract(str(fmu_dir / f"{name}.fmu")) for name in names}
    try:
        loaded = {name: Fmu(fmu_dir / f"{name}.fmu", dirs[name]) for name in names}
        for f in loaded.values():
            preload(f)
        return run_all(cases, loaded, jobs, time_limit, memory_limit_mib << 20, progress)
    finally:
        for d in dirs.values():
            shutil.rmtree(d, ignore_errors=True)


def campaign(fmu_dir: Path, fmus, runs: int, seed: int, jobs: int, time_limit: float,
             memory_limit_mib: int, progress=True):
    """Draw the cases and run them; returns (cases, results, report)."""
    cases = make_cases(fmus, runs, seed)
    results = run_cases(fmu_dir, cases, jobs, time_limit, memory_limit_mib, progress)
    return cases, results, summary(cases, results)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=2000, help="runs per FMU (default 2000)")
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--fmus", nargs="+", default=list(FMUS), choices=FMUS)
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2)")
    ap.add_argument("--time-limit", type=float, default=120.0, help="wall-clock limit per run, s")
    ap.add_argument("--memory-limit-mib", type=int, default=4096,
                    help="address-space limit per run (RLIMIT_AS), MiB")
    ap.add_argument("--fmu-dir", type=Path, default=None,
                    help="built FMUs to use (default: build the current sources into a temporary folder)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "fuzz.json")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        fmu_dir = args.fmu_dir or harness.build(Path(tmp), quiet=True)
        cases, results, report = campaign(fmu_dir, args.fmus, args.runs, args.seed, args.jobs,
                                          args.time_limit, args.memory_limit_mib)
    print_report(cases, results, report)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                    "report": report, "cases": cases, "results": results}, indent=1))
    failed = sum(len(r["failures"]) for r in report.values())
    print(f"\n{len(cases)} runs in {time.monotonic() - t0:.0f} s, {failed} failed; written to {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

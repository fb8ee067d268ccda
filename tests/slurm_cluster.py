"""A real single-node SLURM on this machine for the tests: munged, slurmctld and slurmd on
127.0.0.1 with one partition of one node, all from a private folder (``BASE``): its own munge key
and socket, its own slurm.conf (``SLURM_CONF`` points every SLURM command at it), free ports, and
nothing written to /etc or /run.

``start()`` first stops whatever an earlier run left behind (``leftovers()``: the daemons, whose
command lines name ``BASE``, and the jobs' processes, whose environments name its slurm.conf; then
the folder), waits until ``sinfo`` shows the node idle, and returns a ``Slurm``; ``Slurm.stop()``
cancels the jobs, stops all those processes and removes the folder. The
daemons need root (slurmd starts jobs as their users); ``start()`` raises ``Unavailable`` with
the reason where this machine cannot run them.
"""
from __future__ import annotations

import fcntl
import os
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

BASE = Path("/tmp/rigidfmu-slurm")
LOCK = Path("/tmp/rigidfmu-slurm.lock")   # one such SLURM per machine at a time
PARTITION = "sweep"
NODE_CPUS = 2
NODE_MEMORY_MB = 6144      # what the jobs may book (SLURM does not check it against the machine)
READY_TIMEOUT_S = 60.0


class Unavailable(Exception):
    """This machine cannot run the daemons (the reason is the message)."""


@dataclass
class Slurm:
    base: Path
    conf: Path
    node: str
    env: dict = field(repr=False)   # os.environ with SLURM_CONF: for every SLURM command and job
    lock: object = field(repr=False, default=None)

    def run(self, *cmd: str, check: bool = True, timeout: float = 30.0) -> str:
        done = subprocess.run(list(cmd), env=self.env, capture_output=True, text=True, timeout=timeout)
        if check and done.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: exit {done.returncode}: {done.stderr.strip()}")
        return done.stdout

    def jobs(self) -> list[str]:
        """The ids of the jobs pending or running."""
        return self.run("squeue", "-h", "-o", "%i").split()

    def log(self, name: str) -> str:
        path = self.base / "log" / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def stop(self) -> None:
        try:
            if self.jobs():
                self.run("scancel", "--full", "--quiet", *self.jobs(), check=False)
        except Exception:
            pass
        _stop_daemons()
        shutil.rmtree(self.base, ignore_errors=True)
        if self.lock is not None:
            self.lock.close()   # type: ignore[attr-defined]


def leftovers() -> list[int]:
    """Pids of what was started from BASE: the daemons (their command lines name it) and their
    descendants, the jobs among them (their environments name its slurm.conf)."""
    conf = f"SLURM_CONF={BASE / 'slurm.conf'}".encode()
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            argv = (entry / "cmdline").read_bytes()
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if argv and (str(BASE).encode() in argv or conf in environ):
            out.append(int(entry.name))
    return out


def _stop_daemons(wait_s: float = 10.0) -> None:
    """SIGTERM to those processes, SIGKILL to those still there after wait_s; raises if any is left."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in leftovers():
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        end = time.monotonic() + wait_s
        while leftovers() and time.monotonic() < end:
            time.sleep(0.1)
        if not leftovers():
            return
    raise RuntimeError(f"SLURM test daemons still running: pids {leftovers()}")


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _conf(base: Path, host: str, node: str, ports: list[int]) -> str:
    d = {k: base / k for k in ("state", "spool", "log", "run")}
    return "\n".join([
        "ClusterName=rigidfmu-test",
        f"SlurmctldHost={host}(127.0.0.1)",
        f"SlurmctldPort={ports[0]}",
        f"SlurmdPort={ports[1]}",
        "SlurmUser=root",
        "SlurmdUser=root",
        "AuthType=auth/munge",
        "CredType=cred/munge",
        f"AuthInfo=socket={d['run'] / 'munge.socket'}",
        "ProctrackType=proctrack/linuxproc",
        "TaskPlugin=task/none",
        "JobAcctGatherType=jobacct_gather/none",
        "AccountingStorageType=accounting_storage/none",
        "MpiDefault=none",
        "SchedulerType=sched/builtin",
        "SelectType=select/cons_tres",
        "SelectTypeParameters=CR_Core_Memory",
        "SlurmdParameters=config_overrides",   # the node as configured here, whatever the machine has
        "ReturnToService=2",
        "KillWait=5",                          # s from a cancel's SIGTERM to its SIGKILL
        "MinJobAge=5",
        "InactiveLimit=0",
        f"StateSaveLocation={d['state']}",
        f"SlurmdSpoolDir={d['spool']}",
        f"SlurmctldPidFile={d['run'] / 'slurmctld.pid'}",
        f"SlurmdPidFile={d['run'] / 'slurmd.pid'}",
        f"SlurmctldLogFile={d['log'] / 'slurmctld.log'}",
        f"SlurmdLogFile={d['log'] / 'slurmd.log'}",
        f"NodeName={node} NodeAddr=127.0.0.1 CPUs={NODE_CPUS} RealMemory={NODE_MEMORY_MB} State=UNKNOWN",
        f"PartitionName={PARTITION} Nodes={node} Default=YES MaxTime=INFINITE State=UP",
        "",
    ])


def start(lock_timeout_s: float = 300.0) -> Slurm:
    if os.geteuid() != 0:
        raise Unavailable(f"slurmd and slurmctld need root here (this is uid {os.geteuid()})")
    for prog in ("munged", "slurmctld", "slurmd", "sinfo", "sbatch", "squeue", "scancel"):
        if shutil.which(prog) is None and not Path("/usr/sbin", prog).exists():
            raise Unavailable(f"{prog} is not installed")
    lock = LOCK.open("w")
    end = time.monotonic() + lock_timeout_s
    while True:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() > end:
                lock.close()
                raise Unavailable(f"another test run holds {LOCK} (its SLURM) for over {lock_timeout_s:g} s") from None
            time.sleep(1.0)
    try:
        return _start(lock)
    except BaseException:
        _stop_daemons()
        shutil.rmtree(BASE, ignore_errors=True)
        lock.close()
        raise


def _start(lock) -> Slurm:
    _stop_daemons()                       # an earlier run's leftovers
    shutil.rmtree(BASE, ignore_errors=True)
    for sub in ("state", "spool", "log", "run", "munge"):
        (BASE / sub).mkdir(parents=True)
    BASE.chmod(0o700)
    host = socket.gethostname().split(".")[0]
    node = host                           # slurmd takes its node name from the host name
    conf = BASE / "slurm.conf"
    conf.write_text(_conf(BASE, host, node, _free_ports(2)))
    env = dict(os.environ, SLURM_CONF=str(conf))
    env["PATH"] = os.pathsep.join([env.get("PATH", ""), "/usr/sbin", "/sbin"])

    key = BASE / "munge" / "munge.key"
    key.write_bytes(os.urandom(1024))
    key.chmod(0o400)
    run = BASE / "run"

    def daemon(cmd: list[str], what: str) -> None:
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=30)
        if done.returncode != 0:
            raise Unavailable(f"{what} did not start (exit {done.returncode}): "
                              f"{(done.stderr or done.stdout).strip()[-500:]}")

    # munged as root with its files here (--force: root may own them, it warns instead of refusing)
    daemon(["munged", "--force", f"--key-file={key}", f"--socket={run / 'munge.socket'}",
            f"--pid-file={run / 'munged.pid'}", f"--log-file={BASE / 'log' / 'munged.log'}",
            f"--seed-file={BASE / 'munge' / 'munged.seed'}"], "munged")
    daemon(["slurmctld", "-f", str(conf)], "slurmctld")
    daemon(["slurmd", "-f", str(conf)], "slurmd")
    cluster = Slurm(BASE, conf, node, env, lock)
    end = time.monotonic() + READY_TIMEOUT_S
    state = ""
    while time.monotonic() < end:
        try:
            state = cluster.run("sinfo", "-h", "-N", "-o", "%T", "-n", node, check=False).strip()
        except subprocess.TimeoutExpired:
            state = "no answer"
        if state == "idle":
            return cluster
        time.sleep(0.5)
    raise Unavailable(f"the node {node} is {state or 'unknown'} after {READY_TIMEOUT_S:g} s, not idle;"
                      f" slurmctld: {cluster.log('slurmctld')[-800:]} slurmd: {cluster.log('slurmd')[-800:]}")

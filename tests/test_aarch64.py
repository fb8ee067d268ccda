"""The FMI 3.0 FMUs' second CPU: binaries/aarch64-linux, run under qemu-user on Debian's arm64 Python.

fmu_src/rigidfmu_build/native/build_native.py cross-builds the native layer with Debian's
gcc-aarch64-linux-gnu and the flags of the x86_64 build. Here it runs: in fmpy (pure Python) on
Debian bookworm's arm64 python3.11 + numpy 1.24 (tests/arm64_tree.py: an arm64 tree made with
mmdebstrap, run with qemu-aarch64 -L), against the same runs in fmpy on this machine's x86_64
Python, and in the C host tests/c_host/fmu_run3.c cross-built for arm64 with no Python set-up.
One qemu process runs every fmpy job (its start costs seconds), one more the C host.
"""
from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import pytest

import arm64_tree
from fmi3_host import FMI3_RUN, Fmu3, fmpy_jobs, host_env, host_rows, run_process
from rigidfmu_build import build as fmu_build
from rigidfmu_build.native import build_native
from fmu_run import built_once
from system_packages import require_debian


PLATFORM = "aarch64-linux"
CROSS_CC = build_native.CROSS_COMPILERS[PLATFORM]
TOOLS = {"qemu-user": "qemu-aarch64", "mmdebstrap": "mmdebstrap", f"gcc-{CROSS_CC[:-4]}": CROSS_CC}
CASES = {"Satellite": {"m0": 0.1}, "Spinner": {"omega0": 12.566}}
RK_SPINNER = {"integrator": 1, "omega0": 20.0, "theta0": 1.2}     # internal steps of its own
STEPS, H = 20, 0.1
# Another CPU and another numpy round differently (their compiled loops, BLAS, fused
# multiply-adds): as for another numpy on this CPU (test_python_versions.py), each value within
# REL of its output's scale over the run plus ABS, a few ulps of the unit-scale quantities; an
# output that is rounding itself (R_orth_err = |R^T R - I|, scale below ROUNDING) within ROUNDING
# on both CPUs. The Lie-group Runge-Kutta spinner's internal steps add up more rounding:
# REL_RK (measured: 1.2e-14 of omega's scale after 10 steps of 0.05 s at 20 rad/s).
REL, ABS, ROUNDING, REL_RK = 1e-14, 1e-15, 1e-12, 1e-13
# the refusals compared: a parameter out of range at the end of initialisation, a tolerance
# out of range at its start
REFUSALS = [("Satellite", {"m": -1.0}, None), ("Spinner", {"L": 0.0}, None),
            ("Satellite", {}, 0.5)]


@pytest.fixture(scope="module")
def arm64_tree_dir() -> Path:
    require_debian(TOOLS)
    try:
        return arm64_tree.tree()
    except arm64_tree.TreeUnavailable as exc:
        pytest.skip(f"no arm64 Debian tree: {exc}")


@pytest.fixture(scope="module")
def fmi3_dir(tmp_path_factory, arm64_tree_dir) -> Path:
    return built_once(tmp_path_factory, "build_fmi3", fmi3=True)     # test_fmi3.py's build


def _jobs(fmi3_dir: Path, tol: float) -> list[dict]:
    def job(kind, name, start, steps=STEPS, h=H, tol=tol):
        return {"kind": kind, "fmu": str(fmi3_dir / f"{name}.fmu"), "start": start,
                "steps": steps, "h": h, "tol": tol}
    return [*(job("run", name, start) for name, start in CASES.items()),
            job("state", "Satellite", CASES["Satellite"], 10),
            job("state", "Spinner", RK_SPINNER, 10, 0.05),
            *(job("refuse", name, start, 2, tol=tol if t is None else t) for name, start, t in REFUSALS)]


@pytest.fixture(scope="module")
def both(fmi3_dir, arm64_tree_dir):
    """The same fmpy jobs on x86_64 (this Python) and on arm64 (Debian's, under qemu)."""
    for name in CASES:
        with zipfile.ZipFile(fmi3_dir / f"{name}.fmu") as z:
            assert f"binaries/{PLATFORM}/{name}.so" in z.namelist(), \
                f"{name}.fmu was built without {PLATFORM} (is {CROSS_CC} installed?)"
    from fmpy import read_model_description

    tol = float(read_model_description(fmi3_dir / "Satellite.fmu").defaultExperiment.tolerance)
    jobs = _jobs(fmi3_dir, tol)
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(arm64_tree.fmpy_dir())}
    proc = run_process([*arm64_tree.python_command(arm64_tree_dir), FMI3_RUN, json.dumps(jobs)],
                       env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    arm = json.loads(proc.stdout.strip().splitlines()[-1])
    return fmpy_jobs(jobs), arm


def _floats(rows):
    return [[float.fromhex(x) for x in r] for r in rows]


def _worst(rows, ref_rows, rel_bound: float = REL) -> tuple[float, float]:
    """(largest |difference| / (rel_bound * scale + ABS), largest |difference| / scale) over
    the values, the scale of an output being its largest magnitude over ref_rows; an output
    whose scale is rounding itself counts as |value| / ROUNDING on either CPU instead."""
    a, b = _floats(rows), _floats(ref_rows)
    assert len(a) == len(b) and len(a[0]) == len(b[0])
    scale = [max(abs(r[j]) for r in b) for j in range(len(b[0]))]
    bound = rel = 0.0
    for ra, rb in zip(a, b):
        for j, (x, y) in enumerate(zip(ra, rb)):
            if scale[j] < ROUNDING:
                bound = max(bound, abs(x) / ROUNDING, abs(y) / ROUNDING)
            else:
                bound = max(bound, abs(x - y) / (rel_bound * scale[j] + ABS))
                rel = max(rel, abs(x - y) / scale[j])
    return bound, rel


def test_fmpy_on_arm64_gives_the_x86_64_outputs(both):
    """Satellite and Spinner through fmpy on Debian's arm64 Python load binaries/aarch64-linux
    and give the x86_64 outputs to a few ulps of each output's scale (not bit for bit: another
    CPU and numpy); the runs are not trivially equal (the states moved)."""
    x86, arm = both
    assert arm["platform"] == PLATFORM and x86["platform"] == "x86_64-linux"
    assert arm["python"].startswith("3.11.") and arm["numpy"].startswith("1.24.")
    for k, name in enumerate(CASES):
        a, b = arm["results"][k], x86["results"][k]
        assert len(a["rows"]) == STEPS + 1 and not a["log"]
        assert a["rows"][-1][1:] != a["rows"][0][1:]
        bound, rel = _worst(a["rows"], b["rows"])
        print(f"{name}: largest difference {rel:.2g} of its output's scale "
              f"({rel / 2**-52:.0f} ulps), {bound:.2f} of the bound")
        assert bound <= 1.0, f"{name}: an output differs by {bound:.2g} x ({REL:g} of its scale + {ABS:g})"


def test_fmu_state_round_trip_on_arm64(both):
    """On arm64, an FMU state saved half-way (and serialised) replays the rest bit for bit, in
    the same instance and deserialised into another one; and the run equals x86_64's."""
    x86, arm = both
    for k in (2, 3):
        run = arm["results"][k]
        tail = run["rows"][6:]                 # 10 steps, the state saved after 5
        assert len(tail) == 5
        assert run["replay"] == tail and run["other"] == tail
        assert run["rows"][-1] != run["rows"][5]     # the replay moved: it is not a no-op
        assert not run["log"]
        bound, rel = _worst(run["rows"], x86["results"][k]["rows"], REL if k == 2 else REL_RK)
        print(f"state run {k}: largest difference {rel:.2g} of its output's scale")
        assert bound <= 1.0, (k, bound)


def test_refusals_are_the_same_on_arm64(both):
    """A bad parameter or tolerance is refused on arm64 at the same call, with the same FMI
    status and the same message, as on x86_64."""
    x86, arm = both
    first = 4
    for k, (name, start, _) in enumerate(REFUSALS, first):
        a, b = arm["results"][k], x86["results"][k]
        assert a["refused"] is not None and a["refused"][1] == 3, (name, start, a)
        assert a["refused"] == b["refused"] and a["log"] == b["log"], (name, start, a, b)
        assert a["log"] and "invalid" in a["log"][-1][1]


def test_aarch64_binary_is_ours_with_the_same_hardening(fmi3_dir, tmp_path):
    """binaries/aarch64-linux/<id>.so: an AArch64 library exporting exactly what the x86_64 one
    exports, linking no libpython, needing glibc <= 2.17 (aarch64's first), with the stack
    protector and _FORTIFY_SOURCE's checked calls like the x86_64 build."""
    def dyn(so: Path) -> str:
        return run_process(["readelf", "-h", "--dyn-syms", "-d", "-V", "-W", so]).stdout

    for name in CASES:
        with zipfile.ZipFile(fmi3_dir / f"{name}.fmu") as z:
            for plat in (PLATFORM, "x86_64-linux"):
                (tmp_path / f"{plat}.so").write_bytes(z.read(f"binaries/{plat}/{name}.so"))
        arm, x86 = dyn(tmp_path / f"{PLATFORM}.so"), dyn(tmp_path / "x86_64-linux.so")
        assert re.search(r"Machine:\s+AArch64", arm)
        exported = [set(re.findall(r"FUNC +GLOBAL +DEFAULT +\d+ (\w+)", d)) for d in (arm, x86)]
        assert exported[0] == exported[1] and len(exported[0]) > 70
        assert "libpython" not in arm
        undefined = re.findall(r"UND (\w+)", arm)
        assert not [s for s in undefined if s.startswith(("Py", "_Py"))]
        assert "__stack_chk_fail" in undefined and [s for s in undefined if s.endswith("_chk")]
        glibc = {tuple(map(int, v.split("."))) for v in re.findall(r"GLIBC_([\d.]+)", arm)}
        assert max(glibc) <= (2, 17), sorted(glibc)


def test_arm64_c_host_runs_the_fmus_with_no_set_up(both, fmi3_dir, arm64_tree_dir, tmp_path):
    """fmu_run3.c cross-built for arm64, under qemu with nothing of Python in its environment:
    the FMU passes over the record of the x86_64 Python that built it (saying why), finds the
    arm64 python3 on PATH, and gives fmpy's arm64 outputs bit for bit; its FMU state replays
    bit for bit; a bad parameter is refused with fmpy's status and message.

    qemu-user starts a child program natively, so the arm64 python3 on PATH is a launcher that
    runs it under qemu (binfmt_misc's job on a machine that has it; tests/arm64_tree.py)."""
    x86, arm = both
    exe = host_env.compile_c_host(tmp_path, fmi=3, cc=CROSS_CC)
    fmus = {name: Fmu3(fmi3_dir / f"{name}.fmu", tmp_path / f"{name} fmu") for name in CASES}
    sat, spin = fmus["Satellite"], fmus["Spinner"]
    launchers = arm64_tree.launchers(arm64_tree_dir, tmp_path / "bin")
    env = {"PATH": f"{launchers}:/usr/bin:/bin"}
    args = ["--print", "all", *sat.args(CASES["Satellite"], STEPS, H),
            *spin.args(CASES["Spinner"], STEPS, H),
            "--state", "5", *sat.args(CASES["Satellite"], 10, H),
            "--state", "-1", "--expect", "3", *sat.args({"m": -1.0}, 2, H)]
    proc = run_process([*arm64_tree.qemu_command(arm64_tree_dir, exe), *args], env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    rows = {name: host_rows(proc.stdout, name) for name in CASES}
    fmpy_rows = {name: arm["results"][k]["rows"] for k, name in enumerate(CASES)}
    assert rows["Spinner"] == fmpy_rows["Spinner"]
    assert rows["Satellite"][:STEPS + 1] == fmpy_rows["Satellite"]
    # the state run: its 11 rows equal the long run's first 11; the replay its last 5
    state_run = rows["Satellite"][STEPS + 1:STEPS + 12]
    assert state_run == fmpy_rows["Satellite"][:11]
    assert host_rows(proc.stdout, "Satellite", "replay") == state_run[6:]
    assert "refused Satellite fmi3ExitInitializationMode status=3" in proc.stdout
    message = [m for s, m in arm["results"][4]["log"]][-1]
    assert f"[3 logStatusError] {message}" in proc.stderr
    # without the launcher only x86_64 Pythons are there (the record's, and this machine's
    # python3, which qemu starts natively): the refusal names each and why it was passed over
    alone = run_process([*arm64_tree.qemu_command(arm64_tree_dir, exe), *sat.args({}, 1, H)],
                        env={"PATH": "/usr/bin:/bin"}, timeout=600)
    assert alone.returncode == 1 and "no usable Python" in alone.stderr
    other_cpu = "it is a Python for x86_64 and this FMU binary is for aarch64"
    assert re.search(r"python3 on PATH \(/usr/bin/python3\): " + other_cpu, alone.stderr)
    if (sat.dir / "resources" / build_native.RECORD_NAME).is_file():
        assert re.search(r"the Python that built this FMU \([^)]*\): " + other_cpu, alone.stderr)


def test_without_the_cross_compiler_the_build_says_so_once(monkeypatch, tmp_path):
    """No cross compiler at build time: by default the FMI 3.0 FMUs go without aarch64-linux and
    the build notes it once; asked for explicitly (--platforms aarch64-linux) it is an error
    that names the package to install."""
    monkeypatch.setitem(build_native.CROSS_COMPILERS, PLATFORM, "no-such-aarch64-linux-gnu-gcc")
    notes: list[str] = []
    assert fmu_build.cross_wrappers(tmp_path, "auto", note=notes.append) == {}
    assert len(notes) == 1 and f"without binaries/{PLATFORM}/" in notes[0]
    assert "install Debian's gcc-no-such-aarch64-linux-gnu" in notes[0]
    assert fmu_build.cross_wrappers(tmp_path, "none", note=notes.append) == {}
    with pytest.raises(RuntimeError, match="cross compiler 'no-such-aarch64-linux-gnu-gcc' not found"):
        fmu_build.cross_wrappers(tmp_path, PLATFORM)
    assert len(notes) == 1

"""The FMI Cross-Check tree: its layout, its closed-form references, importers'
results (fmpy, the project's C host) and the validator on right and wrong results.

One tree (FMI 2.0 and 3.0, every case) is written per module by ``rigidfmu-crosscheck
--no-verify`` in a subprocess (it builds the case FMUs; fmpy then runs them in another
one, as the command does). About 80 s on the 2-core machine, most of it building and
running the 16 FMUs.
"""
from __future__ import annotations

import math
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import fmpy
import mpmath
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.cross_check import validate_result
from fmpy.cross_check.validate_vendor_repo import validate_repo, validate_test_fmu
from fmpy.util import read_ref_opt_file

from rigidfmu_build import archive as fmu_archive

from rigidfmu_crosscheck import accuracy
from rigidfmu_crosscheck import references as ref
from rigidfmu_crosscheck.backends import F64, mp_backend
from rigidfmu_crosscheck.cases import CASES, case
from rigidfmu_crosscheck.csvio import read_table, write_csv
from rigidfmu_crosscheck.importers import model_folders, result_dir
from rigidfmu_crosscheck.validate import judge, judge_file

FMI = ("2.0", "3.0")
MP = mp_backend(40)


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    dest = tmp_path_factory.mktemp("cross check")     # a space in the path on purpose
    proc = subprocess.run([sys.executable, "-m", "rigidfmu_crosscheck.tree", "--dest", str(dest),
                           "--no-verify"], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return dest


def _structured(table) -> np.ndarray:
    """A read_table() result as the structured array fmpy's validate_result takes."""
    names = ["time", *table.columns]
    arr = np.zeros(len(table.time), dtype=[(n, float) for n in names])
    arr["time"] = table.time
    for n, v in table.columns.items():
        arr[n] = v
    return arr


def _numbers(start) -> list[float]:
    """A start value of a model description as floats (arrays: space-separated; Booleans)."""
    booleans = {"true": 1.0, "false": 0.0}
    return [booleans[x] if x in booleans else float(x) for x in str(start).split()]


def _fmpy_result(tree, fmi, name) -> Path:
    folder = next(f for f in model_folders(tree, fmi) if f.name == name)
    return result_dir(tree, fmi, "FMPy", fmpy.__version__, folder) / f"{name}_out.csv"


# --------------------------------------------------------------------------- the tree

def test_tree_passes_fmpys_cross_check_checks(tree):
    fmu_count, result_count, problems = validate_repo(str(tree))
    assert problems == []
    assert fmu_count == result_count == len(FMI) * len(CASES)
    # fmpy checks FMI 1.0/2.0 folders only: its test-FMU checks on the FMI 3.0 ones too
    for folder in model_folders(tree, "3.0"):
        assert validate_test_fmu(str(folder)) == []
    for fmi in FMI:
        folders = model_folders(tree, fmi)
        assert [f.name for f in folders] == sorted(c.name for c in CASES)
        for folder in folders:
            c, name = case(folder.name), folder.name
            assert {p.name for p in folder.iterdir()} == {
                f"{name}.fmu", f"{name}_ref.csv", f"{name}_ref.opt", f"{name}_in.csv", "ReadMe.md"}
            md = read_model_description(str(folder / f"{name}.fmu"), validate=True)
            assert md.fmiVersion == fmi and md.coSimulation.modelIdentifier == name
            opt = read_ref_opt_file(str(folder / f"{name}_ref.opt"))
            ex = md.defaultExperiment
            assert (opt["StartTime"], opt["StopTime"], opt["StepSize"], opt["RelTol"]) == (
                c.start, c.stop, c.step, c.tolerance) == (
                float(ex.startTime), float(ex.stopTime), float(ex.stepSize), float(ex.tolerance))
            # the FMU starts from the case's parameters (what a host that sets nothing runs)
            starts = {v.name: v.start for v in md.modelVariables}
            for k, value in c.starts.items():
                flat = [float(x) for x in (value if isinstance(value, tuple) else (value,))]
                if fmi == "3.0" or not isinstance(value, tuple):
                    got = _numbers(starts[k])
                else:
                    got = [x for i in range(len(value)) for x in _numbers(starts[f"{k}[{i + 1}]"])]
                assert got == flat, (fmi, name, k)
            inputs = read_table(folder / f"{name}_in.csv")
            assert list(inputs.time) == [c.start, c.stop]
            assert {k: tuple(v) for k, v in inputs.columns.items()} == {
                f"{k}[{i + 1}]": (x, x) for k, xs in c.input_values.items() for i, x in enumerate(xs)}
            assert (folder / f"{name}_ref.csv").stat().st_size < 1e6
            assert len(read_table(folder / f"{name}_ref.csv").time) <= 1001
            text = (folder / "ReadMe.md").read_text()
            assert c.notes in text and f"rigidfmu-validate {name}_out.csv" in text


def test_tree_holds_no_path_of_this_machine(tree):
    """The tree is for tool vendors: no file of it, no member of its FMUs names this machine's
    home, Python prefixes, venv, source tree or temporary folder (the tree's own folder either)."""
    paths = [*fmu_archive.machine_paths(), str(tree)]
    files = [f for f in sorted(tree.rglob("*")) if f.is_file()]
    assert sum(f.suffix == ".fmu" for f in files) == len(FMI) * len(CASES)
    for f in files:
        if f.suffix == ".fmu":
            assert fmu_archive.paths_in_archive(f, paths) == [], f
            with zipfile.ZipFile(f) as z:
                assert f"resources/{fmu_archive.RECORD_NAME}" not in z.namelist(), f
        else:
            data = f.read_bytes()
            assert [p for p in paths if p.encode() in data] == [], f


@pytest.mark.parametrize("fmi", FMI)
def test_reference_files_are_the_closed_forms(tree, fmi):
    """The _ref.csv files hold the closed form exactly (every double written round-trip),
    on the communication grid, for the variables of the case."""
    for folder in model_folders(tree, fmi):
        c = case(folder.name)
        table = read_table(folder / f"{c.name}_ref.csv")
        assert list(table.columns) == c.checked
        assert list(table.time) == c.times
        verdict = judge(table, c)
        assert verdict.passed, verdict.text()
        assert all(v.error == 0.0 for v in verdict.variables), verdict.text()


def test_fmpy_results_pass(tree, capsys):
    """fmpy's run of every FMU (written as _out.csv by the tree command) passes fmpy's
    validate_result against the reference and our validator with a wide margin."""
    rows = []
    for fmi in FMI:
        for folder in model_folders(tree, fmi):
            c = case(folder.name)
            out = _fmpy_result(tree, fmi, c.name)
            assert (out.parent / "passed").is_file() and not (out.parent / "failed").exists()
            verdict = judge_file(out, c)
            assert verdict.passed, verdict.text()
            worst = max(verdict.variables, key=lambda v: v.error / v.tol)
            # the FMUs achieve 1e-5..1e-2 of each tolerance: room for other hosts
            assert worst.error < 0.1 * worst.tol, verdict.text()
            problem = validate_result(result=_structured(read_table(out)),
                                      reference=_structured(read_table(folder / f"{c.name}_ref.csv")),
                                      t_start=c.start, t_stop=c.stop)
            assert problem is None, f"{fmi} {c.name}: {problem}"
            rows.append((fmi, c.name, worst.name, worst.error, worst.tol))
    with capsys.disabled():
        print("\nFMPy results: the largest error relative to its tolerance per case")
        for fmi, name, var, err, tol in rows:
            print(f"  FMI {fmi} {name:<22} {var:<10} {err:9.2e} (tolerance {tol:.0e})")


def test_validator_on_a_results_folder(tree, capsys):
    from rigidfmu_crosscheck.validate import main
    assert main([str(tree / "results")]) == 0
    n = len(FMI) * len(CASES)
    assert f"{n} results: {n} pass, 0 fail" in capsys.readouterr().out


# --------------------------------------------------------------------------- the C host

@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")
@pytest.mark.skipif(not sysconfig.get_config_var("Py_ENABLE_SHARED"),
                    reason="Python was built without a shared libpython")
def test_c_host_results_pass(tree, tmp_path):
    """tests/c_host/fmu_run.c runs every FMI 2.0 case FMU on the experiment of _ref.opt (the
    constant input of _in.csv set before initialisation); its results written as _out.csv
    pass fmpy's validate_result and our validator. fmu_run reads Real variables only, so a
    Boolean (impacted) is missing from its result and left out of both comparisons."""
    from rigidfmu_build import host_env

    exe = host_env.compile_c_host(tmp_path)
    env = host_env.host_process_env(host_env.environment())

    def run(folder):
        c = case(folder.name)
        unzipped = tmp_path / c.name
        with zipfile.ZipFile(folder / f"{c.name}.fmu") as z:
            z.extractall(unzipped)
        md = read_model_description(str(folder / f"{c.name}.fmu"))
        by_name = {v.name: v for v in md.modelVariables}
        reals = [n for n in c.checked if by_name[n].type == "Real"]
        args = [exe, "--print", "all", "--steps", len(c.times) - 1, "--h", repr(c.step),
                "--tol", repr(c.tolerance), "--stop", repr(c.stop),
                "--out", ",".join(str(by_name[n].valueReference) for n in reals)]
        for name, values in c.input_values.items():
            for i, x in enumerate(values, start=1):
                args += ["--set", f"{by_name[f'{name}[{i}]'].valueReference}={x!r}"]
        proc = subprocess.run([str(a) for a in [*args, unzipped]], capture_output=True, text=True,
                              env=env, timeout=600)
        return folder, c, reals, proc

    with ThreadPoolExecutor(2) as ex:
        runs = list(ex.map(run, model_folders(tree, "2.0")))
    for folder, c, reals, proc in runs:
        assert proc.returncode == 0, f"{c.name}: {proc.stderr[-2000:]}"
        rows = [[float.fromhex(x) for x in line.split()[3:]] for line in proc.stdout.splitlines()
                if line.startswith(f"out {c.name} ")]
        assert len(rows) == len(c.times)
        out = tmp_path / f"{c.name}_out.csv"
        write_csv(out, [r[0] for r in rows], {n: [r[1 + k] for r in rows] for k, n in enumerate(reals)})
        verdict = judge_file(out, c)
        for v in verdict.variables:
            if v.name in reals:
                assert v.passed, verdict.text()
            else:
                assert v.error is None and v.name in c.booleans
        assert not verdict.problems
        reference = read_table(folder / f"{c.name}_ref.csv")
        for b in c.booleans:
            reference.columns.pop(b)
        problem = validate_result(result=_structured(read_table(out)),
                                  reference=_structured(reference), t_start=c.start, t_stop=c.stop)
        assert problem is None, f"{c.name}: {problem}"


# --------------------------------------------------------------------------- wrong results

def _mutations(table, c):
    h = c.step
    cols = dict(table.columns)
    flip = dict(cols, **{"omega[1]": -cols["omega[1]"]})
    missing = {k: v for k, v in cols.items() if k != "omega[3]"}
    return {
        "sign flip": (table.time, flip, ["omega[1]"], None),
        "time shift": (table.time + h, cols, None, f"time: the result starts at t = {h:.9g} s"),
        "missing variable": (table.time, missing, ["omega[3]"], None),
    }


def _write_g(path, times, columns):
    """The way fmpy's cross-check module writes results: %g, 6 significant digits."""
    names = ["time", *columns]
    lines = [",".join(f'"{n}"' for n in names)]
    for k, t in enumerate(times):
        lines.append(",".join(f"{x:g}" for x in [t, *(columns[n][k] for n in columns)]))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("name", ["SatelliteCornerMass", "SpinnerGeneralRelease"])
@pytest.mark.parametrize("digits", ["full", "6 digits"])
def test_wrong_results_fail_naming_the_variable_and_the_time(tree, tmp_path, name, digits):
    c = case(name)
    good = read_table(_fmpy_result(tree, "2.0", name))
    for what, (times, cols, bad_vars, problem) in _mutations(good, c).items():
        path = tmp_path / f"{name}_{what.replace(' ', '_')}_out.csv"
        if digits == "full":
            write_csv(path, times, cols)
        else:
            _write_g(path, times, cols)
        verdict = judge_file(path, c)
        text = verdict.text()
        assert not verdict.passed, f"{what}: {text}"
        failed = [v for v in verdict.variables if not v.passed]
        if bad_vars is not None:
            assert [v.name for v in failed] == bad_vars, f"{what}: {text}"
        if what == "missing variable":
            assert "FAIL omega[3]: missing from the result" in text
            continue
        if problem is not None:
            assert problem in text, text
            # shifted by a step, every moving variable is wrong from the first row on
            assert {"omega[1]", "q[1]"} <= {v.name for v in failed}, text
        for v in failed:
            assert v.t_first is not None
            assert f"FAIL {v.name}: largest error" in text
            assert f"above the tolerance from t = {v.t_first:.9g} s" in text


def test_validator_command_line(tree, tmp_path, capsys):
    """Exit codes 0 (pass), 1 (fail), 2 (usage); the console script of pyproject.toml."""
    from rigidfmu_crosscheck.validate import main
    good = _fmpy_result(tree, "2.0", "SatellitePlainCube")
    assert main([str(good)]) == 0
    assert "PASS: 13 of 13 variables within the tolerance" in capsys.readouterr().out
    table = read_table(good)
    wrong = tmp_path / "result.csv"
    write_csv(wrong, table.time, dict(table.columns, **{"v[2]": -table.columns["v[2]"]}))
    assert main([str(wrong), "--case", "SatellitePlainCube"]) == 1
    assert "FAIL v[2]: largest error" in capsys.readouterr().out
    for argv, message in (([str(wrong)], "which case?"),
                          ([str(wrong), "--case", "Nope"], "the cases are SatellitePlainCube"),
                          ([str(tmp_path / "nothing.csv")], "no such file")):
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 2 and message in capsys.readouterr().err
    script = Path(sys.executable).parent / "rigidfmu-validate"
    command = [str(script)] if script.exists() else [sys.executable, "-m",
                                                     "rigidfmu_crosscheck.validate"]
    proc = subprocess.run([*command, str(wrong), "--case", "SatellitePlainCube"],
                          capture_output=True, text=True)
    assert proc.returncode == 1 and "FAIL v[2]: largest error" in proc.stdout


# --------------------------------------------------------------------------- the references

@pytest.mark.parametrize("c", CASES, ids=lambda c: c.name)
def test_closed_forms_solve_the_equations_of_motion(c):
    """Each closed form against DOP853 (rtol 1e-13) on the equations of motion (the attitude
    over the first 2 s, orbits over the whole run), and its float64 evaluation against the
    same formulas at 40 digits."""
    ode, _ = accuracy.ode_error(c, horizon=2.0)
    evaluated = accuracy.evaluation_error(c, points=4)
    for ch in (*c.checks, *c.extras):
        for n in ch.names:
            if n in ode:
                assert ode[n] < ch.tol, f"{n}: {ode[n]:.3g} against DOP853"
            # float64 loses ~1e-16 of a phase: 1.4e-12 after 20000 s in SatelliteOneOrbit
            assert evaluated[n] < 1e-2 * ch.tol, f"{n}: float64 off by {evaluated[n]:.3g}"


def test_third_kind_integral_against_mpmath():
    """Pi(n; phi | m) from Carlson's R_F, R_J (the top's psi and phi) over the whole range
    the references use: n < 1 (both signs, also tiny), 0 <= m < 1, |phi| <= pi/2 with the
    ends and their neighbouring floats."""
    pi_reduced = ref.LagrangeTop._pi_reduced
    phis = [0.0, 5e-324, 1e-8, 0.3, 1.0, math.pi / 2, np.nextafter(math.pi / 2, 0), -0.7,
            -math.pi / 2]
    worst = 0.0
    for n in (-150.0, -9.15, -1.0, -1e-12, 0.0, 1e-12, 0.5, 0.85, 0.99):
        for m in (0.0, 1e-12, 0.3, 0.9, 0.999999):
            for phi in phis:
                got = pi_reduced(F64, n, math.sin(phi), math.cos(phi), m)
                want = float(mpmath.ellippi(n, phi, m)) if phi else 0.0
                worst = max(worst, abs(got - want) / max(1.0, abs(want)))
    assert worst < 1e-14


def test_kepler_solver_against_mpmath():
    """Newton on Kepler's equation for 0 <= e < 1 (up to 1 - 1e-9) and every mean anomaly,
    the ends -pi, pi and their neighbours included: E agrees with mpmath's root at 40 digits
    (for |M| > pi up to the rounding of M's reduction, a few units of M's last place)."""
    M = np.concatenate((np.linspace(-math.pi, math.pi, 201),
                        [np.nextafter(math.pi, 0), np.nextafter(-math.pi, 0), 5e-324, -5e-324,
                         1e-10, 7.0, -20.0, 1e5]))
    worst = 0.0
    for e in (0.0, 1e-16, 0.3, 0.7, 0.9, 0.99, 0.999999, 1 - 1e-9):
        E = ref.solve_kepler(M, e)
        assert np.all(np.abs(E) <= math.pi)
        for Mk, Ek in zip(M, E):
            Mr = mpmath.mpf(Mk) - 2 * mpmath.pi * mpmath.nint(mpmath.mpf(Mk) / (2 * mpmath.pi))
            root = mpmath.findroot(lambda x, e=e, Mr=Mr: x - e * mpmath.sin(x) - Mr, Ek)
            # near e = 1, M = 0 the root is ill-conditioned: dE/dM = 1/(1 - e cos E)
            allowed = (1e-14 + 4 * np.spacing(abs(Mk))) / (1 - e * math.cos(Ek))
            assert abs(Ek - float(root)) <= allowed, (e, Mk, Ek, float(root))
            worst = max(worst, abs(Ek - float(root)) / allowed)
    assert worst <= 1.0


def test_kepler_solver_cap_raises_a_named_error(monkeypatch):
    monkeypatch.setattr(ref, "MAX_NEWTON", 1)
    with pytest.raises(ref.KeplerNotConverged, match="did not converge"):
        ref.solve_kepler(np.array([2.0]), 0.9)


def test_radial_fall_and_top_at_their_awkward_times():
    """float64 against 40 digits where a reduction switches branch: the radial fall at t = 0,
    its impact time and the neighbouring floats; the top where w = lam t + w0 crosses an odd
    multiple of K (the amplitude's period reduction) and the floats next to it."""
    fall = case("SatelliteRadialFall").reference()
    t_hit = float(fall.t_impact)
    times = [0.0, 5e-324, 1e-9, np.nextafter(t_hit, 0), t_hit, np.nextafter(t_hit, 3e3), 2500.0]
    out = fall.evaluate(np.array(times))
    for k, t in enumerate(times):
        exact = fall.evaluate(MP.num(t), MP)
        # relative to each value; q: float64 rounds the phase |omega| t (5e3 rad) by ~1e-16
        for n, rel in (("r[1]", 1e-15), ("v[1]", 1e-14), ("q[1]", 1e-12), ("t_impact", 1e-15),
                       ("impacted", 0.0)):
            assert abs(out[n][k] - float(exact[n])) <= rel * abs(float(exact[n])) + 1e-300, (n, t)
    assert out["v[1]"][0] == 0.0 and out["impacted"][4] == 1.0 and out["impacted"][3] == 0.0
    for name in ("SpinnerOmegaPi", "SpinnerGeneralRelease"):
        top = case(name).reference()
        K, lam, w0 = (float(x) for x in (top.K, top.lam, top.w0))
        times = []
        for j in (1, 3, 17):
            t = ((2 * j + 1) * K - w0) / lam
            times += [np.nextafter(t, 0), t, np.nextafter(t, 1e9)]
        out = top.evaluate(np.array(times))
        for k, t in enumerate(times):
            exact = top.evaluate(MP.num(t), MP)
            for n in ("theta", "psi", "omega[1]", "p_disk[2]"):
                assert abs(out[n][k] - float(exact[n])) < 1e-12, (name, n, t)


def test_quaternion_sign_is_free_only_where_w_is_zero():
    """q and -q are one attitude: the validator accepts -q where the reference's w is within
    the tolerance of 0 (the FMUs' w >= 0 convention leaves the sign to rounding there), and
    nowhere else."""
    from rigidfmu_crosscheck.csvio import Table
    c = case("SatellitePlainCube")
    reference = c.reference()
    # the isotropic cube from q0 = 1 turns uniformly: w = |cos(|omega0| t / 2)| is 0 here
    t_zero = math.pi / math.sqrt(sum(x * x for x in c.starts["omega0"]))
    times = np.sort(np.append(c.times, t_zero))
    values = reference.evaluate(times)
    columns = {n: np.array(values[n]) for n in c.checked}
    k = int(np.flatnonzero(times == t_zero)[0])
    assert abs(columns["q[1]"][k]) < 1e-12
    for q in ("q[1]", "q[2]", "q[3]", "q[4]"):
        columns[q][k] = -columns[q][k]
    verdict = judge(Table("w = 0", times, columns, 17), c)
    assert verdict.passed, verdict.text()
    k = int(np.flatnonzero(times == 1.0)[0])
    for q in ("q[1]", "q[2]", "q[3]", "q[4]"):
        columns[q][k] = -columns[q][k]
    verdict = judge(Table("w != 0", times, columns, 17), c)
    assert {v.name for v in verdict.variables if not v.passed} == {"q[1]", "q[2]", "q[3]", "q[4]"}
    assert all(v.t_first == 1.0 for v in verdict.variables if not v.passed)

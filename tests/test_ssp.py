"""build/Detumble.ssp: the Satellite + Detumbler loop as an SSP 1.0 package.

The build writes it; it is valid SSP 1.0 (packaging, the standard's XML schemas
and the rules they cannot express, checked by scenarios/coupling/ssp.py's check_ssp,
which catches each kind of fault it looks for); libcosim's
CosimExecution.from_ssp_file runs it as cosim.py's Jacobi ordering, fmpy's
simulate_ssp as cosim.py's Jacobi ordering without an initial exchange (fmpy's
connectors start at 0), both to round-off; a refused parameter binding fails
clearly in libcosim.
"""
from __future__ import annotations

import io
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.ssp.ssd import read_ssd

from rigidfmu_build import archive as fmu_archive

from rigidfmu_scenarios.coupling import cosim, libcosim_run, ssp
from libcosim_cases import assert_matches_jacobi, columns

STEP = 0.1
LOOP_STOP = 30.0        # s: past both detumble times (28.8 s Jacobi, 29.0 s fmpy's ordering)


@pytest.fixture(scope="session")
def detumbler_fmu(build_dir):
    return build_dir / "Detumbler.fmu"


@pytest.fixture(scope="module")
def package(build_dir) -> Path:
    return build_dir / "Detumble.ssp"


def ssd_text(path) -> str:
    with zipfile.ZipFile(path) as z:
        return z.read(ssp.SSD_NAME).decode("utf-8")


def rewritten(src, dest, ssd: str | None = None, extra: dict | None = None,
              drop: tuple = ()) -> Path:
    """A copy of the package with another SystemStructure.ssd, extra members or some dropped."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            if info.filename in drop:
                continue
            data = ssd.encode() if ssd is not None and info.filename == ssp.SSD_NAME \
                else zin.read(info)
            zout.writestr(info, data)
        for name, data in (extra or {}).items():
            zout.writestr(name, data)
    return dest


# --- the package the build writes ---------------------------------------------------------------

def test_build_writes_the_package(build_dir, package, tmp_path):
    with zipfile.ZipFile(package) as z:
        assert z.namelist() == [ssp.SSD_NAME, "resources/Detumbler.fmu", "resources/Satellite.fmu"]
        for name in ("Satellite", "Detumbler"):        # the FMUs the build made, portable
            fmu = z.read(f"resources/{name}.fmu")
            assert fmu == fmu_archive.portable_bytes((build_dir / f"{name}.fmu").read_bytes())
            assert fmu_archive.paths_in_archive(io.BytesIO(fmu)) == []
    assert fmu_archive.paths_in_archive(package) == []     # no path of this machine, nested ones too
    again = ssp.write_ssp(build_dir / "Satellite.fmu", build_dir / "Detumbler.fmu",
                          tmp_path / "Detumble.ssp")
    assert again.read_bytes() == package.read_bytes()            # reproducible


def test_package_is_valid_ssp_1_0(package):
    assert ssp.check_ssp(package) == []
    ssd = read_ssd(str(package), validate=True)                 # fmpy's reader and SSP 1.0 XSD
    assert (ssd.version, ssd.name) == ("1.0", "Detumble")
    comps = {c.name: c for c in ssd.system.elements}
    assert {n: c.source for n, c in comps.items()} == {
        "satellite": "resources/Satellite.fmu", "detumbler": "resources/Detumbler.fmu"}
    conns = {(c.startElement, c.startConnector, c.endElement, c.endConnector)
             for c in ssd.system.connections}
    omega = {("satellite", f"omega[{i}]", "detumbler", f"omega[{i}]") for i in (1, 2, 3)}
    tau = {("detumbler", f"tau[{i}]", "satellite", f"tau_ext[{i}]") for i in (1, 2, 3)}
    assert conns == omega | tau


def test_package_parameters_and_experiment(package, detumbler_fmu):
    """m0 as cosim.py uses it, the controller's gains as its FMU states them, the default
    experiment of cosim.py (0..200 s) and libcosim's fixed step (0.1 s)."""
    params = {p.name: float(p.value) for p in ssp.fmpy_parameter_set(package).parameters}
    md = read_model_description(str(detumbler_fmu))
    ctl = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    assert params == {"satellite.m0": cosim.SATELLITE_START["m0"],
                      **{f"detumbler.{n}": ctl[n] for n in ssp.CONTROLLER_PARAMETERS}}
    assert params["satellite.m0"] == 0.1
    assert (params["detumbler.K"], params["detumbler.tau_max"]) == (5e-3, 1e-3)
    assert libcosim_run._ssd_experiment(package) == {"stop": cosim.STOP_TIME, "step": cosim.STEP}
    assert 'startTime="0.0" stopTime="200.0"' in ssd_text(package)


# every kind of fault check_ssp looks for, made by editing the SSD: (text, replacement, problem)
FAULTS = {
    "connector-kind": ('name="omega[1]" kind="output"', 'name="omega[1]" kind="input"',
                       "satellite.omega[1]: kind 'input' but causality 'output'"),
    "connector-type": ('kind="output">\n            <ssc:Boolean />',
                       'kind="output">\n            <ssc:Real />',
                       "detumbler.saturated: type 'Real' but the variable is Boolean"),
    "unknown-connector": ('<ssd:Connector name="T_rot"', '<ssd:Connector name="T_spin"',
                          "satellite.T_spin: no such variable in resources/Satellite.fmu"),
    "undeclared-end": ('endConnector="tau_ext[3]"', 'endConnector="tau_ext[4]"',
                       "detumbler.tau[3] -> satellite.tau_ext[4]: a connector is not declared"),
    "input-to-input": ('startElement="detumbler" startConnector="tau[1]"',
                       'startElement="detumbler" startConnector="omega[1]"',
                       "goes from a input to a input"),
    "input-fed-twice": ('endElement="detumbler" endConnector="omega[2]"',
                        'endElement="detumbler" endConnector="omega[1]"',
                        "detumbler.omega[1] is fed by more than one connection"),
    "output-bound": ('<ssv:Parameter name="m0">', '<ssv:Parameter name="T_rot">',
                     "satellite.T_rot: output with variability continuous and initial "
                     "calculated cannot be set"),
    "unknown-parameter": ('<ssv:Parameter name="K">', '<ssv:Parameter name="gain">',
                          "detumbler: parameter 'gain': no such variable"),
    "parameter-type": ('<ssv:Real value="0.005" />', '<ssv:Integer value="5" />',
                       "detumbler.K: value of type Integer for a Real variable"),
    "duplicate-element": ('<ssd:Component name="detumbler"', '<ssd:Component name="satellite"',
                          "element name 'satellite' is empty or not unique"),
    "source-missing": ('source="resources/Detumbler.fmu"', 'source="resources/Nothing.fmu"',
                       "detumbler: source 'resources/Nothing.fmu' is not an FMU inside"),
    "ssd-schema": ('version="1.0" name="Detumble"', 'version="one" name="Detumble"',
                   "SystemStructure.ssd: Failed to validate"),
    "ssv-schema": (f'<ssv:ParameterSet version="1.0" name="{ssp.PARAMETER_SET}">',
                   '<ssv:ParameterSet version="1.0">',            # its name is required
                   "parameter set None: Failed to validate"),
    "experiment": ('stopTime="200.0"', 'stopTime="-1.0"',
                   "DefaultExperiment: startTime 0.0 is not < stopTime -1.0"),
}


def broken_ssd(package, fault: str) -> str:
    old, new, _ = FAULTS[fault]
    text = ssd_text(package)
    assert old in text, f"{fault}: {old!r} is not in the SSD"
    return text.replace(old, new, 1)


@pytest.mark.parametrize("fault", FAULTS)
def test_check_ssp_catches(package, tmp_path, fault):
    problems = ssp.check_ssp(rewritten(package, tmp_path / "broken.ssp",
                                       ssd=broken_ssd(package, fault)))
    assert any(FAULTS[fault][2] in p for p in problems), problems


def test_check_ssp_catches_packaging_faults(package, tmp_path):
    extra = {"other/notes.txt": "x", "README": "x"}
    problems = ssp.check_ssp(rewritten(package, tmp_path / "a.ssp", extra=extra))
    assert any("other/notes.txt: prefix other/ is reserved" in p for p in problems), problems
    assert any("README: only .ssd files may sit at the root" in p for p in problems), problems
    problems = ssp.check_ssp(rewritten(package, tmp_path / "b.ssp", drop=(ssp.SSD_NAME,)))
    assert problems == ["no SystemStructure.ssd at the root of the archive"]
    bz = tmp_path / "c.ssp"
    with zipfile.ZipFile(package) as zin, zipfile.ZipFile(bz, "w", zipfile.ZIP_BZIP2) as zout:
        for info in zin.infolist():
            zout.writestr(info.filename, zin.read(info))
    assert any("compression method 12 (0 or 8 only)" in p for p in ssp.check_ssp(bz))


def with_parameter_file(package, dest, edit=lambda t: t, ssv_name="resources/detumbler.ssv"):
    """The package with the detumbler's parameters in a file resources/detumbler.ssv that its
    binding references (``edit`` applies to that file's text)."""
    text = ssd_text(package)
    binding = re.compile(r"<ssd:ParameterBinding>\s*<ssd:ParameterValues>\s*"
                         r"(<ssv:ParameterSet .*?</ssv:ParameterSet>)\s*</ssd:ParameterValues>\s*"
                         r"</ssd:ParameterBinding>", re.S).search(
                             text, text.index('<ssd:Component name="detumbler"'))
    pset = binding.group(1).replace("<ssv:ParameterSet ",
                                    f'<ssv:ParameterSet xmlns:ssv="{ssp.NS["ssv"]}" ', 1)
    ssd = text.replace(binding.group(0),
                       '<ssd:ParameterBinding source="resources/detumbler.ssv" />')
    ssv = '<?xml version="1.0" encoding="UTF-8"?>\n' + edit(pset) + "\n"
    return rewritten(package, dest, ssd=ssd, extra={ssv_name: ssv})


def test_check_ssp_reads_parameter_files(package, tmp_path):
    good = with_parameter_file(package, tmp_path / "file.ssp")
    assert ssp.check_ssp(good) == []
    assert [(p.name, p.value) for p in ssp.fmpy_parameter_set(good).parameters] == \
        [(p.name, p.value) for p in ssp.fmpy_parameter_set(package).parameters]
    bad = with_parameter_file(package, tmp_path / "bad.ssp",
                              lambda t: t.replace('name="tau_max"', 'name="tau[1]"'))
    assert any("detumbler.tau[1]: output with variability continuous" in p
               for p in ssp.check_ssp(bad))
    missing = with_parameter_file(package, tmp_path / "missing.ssp", ssv_name="resources/x.ssv")
    assert any("parameter source 'resources/detumbler.ssv' is not a file of the package" in p
               for p in ssp.check_ssp(missing))


def with_system_parameter(package, dest, kind: str = "parameter") -> Path:
    """The package with m0 bound on the system instead of the satellite: a system connector m0
    (of ``kind``), connected to the satellite's m0 connector, the system's binding setting it."""
    text = ssd_text(package)
    comp = text.index('<ssd:Component name="satellite"')
    binding = re.compile(r"\s*<ssd:ParameterBindings>.*?</ssd:ParameterBindings>", re.S).search(
        text, comp)
    text = text[:binding.start()] + text[binding.end():]
    m0 = '<ssd:Connector name="m0" kind="parameter"><ssc:Real /></ssd:Connector>'
    text = text.replace('<ssd:Connector name="T_rot"', m0 + '<ssd:Connector name="T_rot"', 1)
    system = (f'<ssd:Connectors>{m0.replace("parameter", kind)}</ssd:Connectors>' +
              binding.group(0).strip())
    text = text.replace(f'<ssd:System name="{ssp.SYSTEM}">',
                        f'<ssd:System name="{ssp.SYSTEM}">{system}', 1)
    text = text.replace("<ssd:Connections>", '<ssd:Connections><ssd:Connection startConnector="m0" '
                        'endElement="satellite" endConnector="m0" />', 1)
    return rewritten(package, dest, ssd=text)


def test_check_ssp_reads_system_connectors(package, tmp_path):
    """SSP 1.0 lets a connection name the system's own connector (no element): a system
    parameter feeding the satellite's m0 is valid, a system output feeding it is not."""
    good = with_system_parameter(package, tmp_path / "system.ssp")
    read_ssd(str(good), validate=True)
    assert ssp.check_ssp(good) == []
    bad = ssp.check_ssp(with_system_parameter(package, tmp_path / "bad.ssp", kind="output"))
    assert any("connection (system).m0 -> satellite.m0: goes from a output to a parameter" in p
               for p in bad), bad


def test_check_ssp_command_line(package, tmp_path, capsys):
    assert ssp.main(["--check", str(package)]) == 0
    assert capsys.readouterr().out.strip().endswith(": OK")
    broken = rewritten(package, tmp_path / "x.ssp", ssd=broken_ssd(package, "experiment"))
    assert ssp.main(["--check", str(broken)]) == 1
    assert "1 problem(s)" in capsys.readouterr().out


# --- the package run by libcosim and by fmpy ----------------------------------------------------

@pytest.fixture(scope="module")
def jacobi(satellite_fmu, detumbler_fmu):
    return cosim.run_cosim(satellite_fmu, detumbler_fmu, step=STEP, stop_time=LOOP_STOP,
                           omega_stop=None, ordering="jacobi")


def test_package_in_libcosim_equals_cosim_jacobi(package, jacobi):
    """CosimExecution.from_ssp_file: components, bindings (m0 = 0.1, the gains), connections
    and the step of the package's OSP annotation; libcosim's algorithm is Jacobi."""
    res = libcosim_run.in_child("ssp", ssp=package, stop_time=LOOP_STOP)    # step: the package's
    assert np.allclose(np.diff(res["time"]), STEP, rtol=0, atol=1e-12)
    assert_matches_jacobi(res, jacobi)
    norm = np.linalg.norm(columns(res, cosim.OMEGA, "satellite."), axis=1)
    assert cosim.detumble_time({"time": res["time"], "omega_norm": norm}) == \
        pytest.approx(cosim.detumble_time(jacobi), abs=1e-9)                 # 28.8 s


def test_package_in_fmpy_equals_cosim_jacobi_without_initial_exchange(
        package, satellite_fmu, detumbler_fmu, jacobi):
    """fmpy 0.3.32's simulate_ssp (fmpy/ssp/simulation.py) starts every connector at 0.0,
    exchanges nothing before the first step and, in each step, sets each component's inputs
    from the connectors, steps all components, reads their outputs and only then copies the
    connections: Jacobi, with law(0) held over the first two steps. It records a row after
    each step but labels it with the step's start time: its row k holds the values at t_(k+1).
    That is cosim.run_cosim(ordering="jacobi", exchange_initial_values=False) to round-off
    (measured: equal bit for bit), and not the Jacobi run with the initial exchange."""
    res = ssp.simulate_fmpy(package, LOOP_STOP, STEP)
    ref = cosim.run_cosim(satellite_fmu, detumbler_fmu, step=STEP, stop_time=LOOP_STOP,
                          omega_stop=None, ordering="jacobi", exchange_initial_values=False)
    n = round(LOOP_STOP / STEP)
    assert len(res) == n and len(ref) == n + 1
    assert np.allclose(res["time"], ref["time"][:-1], rtol=0, atol=1e-9)     # the labels
    omega = columns(res, cosim.OMEGA, "satellite.")
    assert np.allclose(omega, columns(ref, cosim.OMEGA)[1:], rtol=0, atol=1e-12)
    tau = columns(res, cosim.TAU, "detumbler.")                  # held over the next step
    assert np.allclose(tau[:-1], columns(ref, cosim.TAU)[1:-1], rtol=0, atol=1e-15)
    assert np.array_equal(tau, columns(res, cosim.TAU_EXT, "satellite."))
    assert np.allclose(res["satellite.T_rot"], ref["T_rot"][1:], rtol=0,
                       atol=1e-12 * ref["T_rot"][0])
    # the ordering matters beyond round-off: the initial exchange changes omega by > 1e-4
    assert np.max(np.abs(omega - columns(jacobi, cosim.OMEGA)[1:])) > 1e-4
    norm = np.linalg.norm(omega, axis=1)
    t_det = res["time"][np.nonzero(norm < cosim.OMEGA_STOP)[0][0]] + STEP
    assert t_det == pytest.approx(cosim.detumble_time(ref), abs=1e-9)       # 29.0 s


def test_refused_binding_in_libcosim_fails_clearly(package, tmp_path):
    """A parameter the FMU refuses, bound in the package: libcosim aborts (as through its API)
    and the run fails at once with the FMU's message."""
    text = ssd_text(package).replace('<ssv:Real value="0.005" />', '<ssv:Real value="-0.005" />')
    bad = rewritten(package, tmp_path / "refused.ssp", ssd=text)
    assert ssp.check_ssp(bad) == []             # valid SSP: the range is the FMU's to enforce
    with pytest.raises(libcosim_run.LibcosimError) as err:
        libcosim_run.in_child("ssp", timeout=60.0, ssp=bad, stop_time=1.0)
    assert "K = -0.005 is invalid: valid range is > 0 N.m.s" in str(err.value)
    assert "killed by SIGABRT" in str(err.value)


def test_libcosim_command_line(package, tmp_path, capsys):
    out = tmp_path / "detumble.csv"
    assert libcosim_run.main(["ssp", str(package), "--stop", "1", "--out", str(out)]) == 0
    assert "libcosim: 10 steps to t = 1 s" in capsys.readouterr().out
    header = out.read_text().splitlines()[0]
    assert re.match(r'"?time"?,"satellite\.omega\[1\]"', header), header
    rows = np.genfromtxt(io.StringIO(out.read_text()), delimiter=",", skip_header=1)
    assert rows.shape == (11, 1 + sum(len(v) for v in libcosim_run.DETUMBLE_OUTPUTS.values()))

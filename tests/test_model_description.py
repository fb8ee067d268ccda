"""The model descriptions, parsed: units, descriptions, ranges and the true model structure."""
from __future__ import annotations

import importlib
import zipfile
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from fmpy.validation import validate_fmu

from fmu_run import built_once
from rigidfmu_crosscheck import cases, fmus


@pytest.fixture(scope="module", params=["Satellite", "Spinner", "Detumbler"])
def fmu(request, build_dir):
    path = build_dir / f"{request.param}.fmu"
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return request.param, path, root


def test_fmpy_validate_finds_no_problems(fmu):
    assert validate_fmu(str(fmu[1])) == []


def test_every_variable_has_a_description_and_every_real_a_defined_unit(fmu):
    _, _, root = fmu
    units = {u.get("name"): u for u in root.find("UnitDefinitions")}
    for sv in root.find("ModelVariables"):
        assert sv.get("description"), sv.get("name")
        real = sv.find("Real")
        if real is not None:
            assert real.get("unit") in units, sv.get("name")
    for name, unit in units.items():
        if name != "1":
            assert unit.find("BaseUnit") is not None, name
    # SI exponents of a few composite units
    expect = {"N.m.s": {"kg": "1", "m": "2", "s": "-1"}, "m3/(kg.s2)": {"m": "3", "kg": "-1", "s": "-2"},
              "rad/s": {"rad": "1", "s": "-1"}, "J": {"kg": "1", "m": "2", "s": "-2"}}
    for name, exps in expect.items():
        if name in units:
            assert dict(units[name].find("BaseUnit").attrib) == exps


def test_header_and_cosimulation_flags(fmu):
    _, _, root = fmu
    for attr in ("author", "version", "license", "generationTool", "description", "guid"):
        assert root.get(attr), attr
    assert root.get("variableNamingConvention") == "structured"
    cs = root.find("CoSimulation")
    assert cs.get("needsExecutionTool") == "false"
    assert cs.get("canHandleVariableCommunicationStepSize") == "true"
    assert root.find("DefaultExperiment").get("tolerance") is not None


def test_parameters_carry_their_physical_bounds(fmu):
    name, _, root = fmu
    bounds = {sv.get("name"): sv[0].attrib for sv in root.find("ModelVariables")}
    if name == "Satellite":
        assert bounds["m"]["min"] == "0.0" and bounds["corner[1]"]["min"] == "-1"
    if name == "Spinner":
        assert bounds["theta0"]["min"] == "0.0" and float(bounds["theta0"]["max"]) == pytest.approx(3.14159265)


def test_model_structure_states_the_true_dependencies(fmu):
    name, _, root = fmu
    svs = list(root.find("ModelVariables"))
    index = {sv.get("name"): i for i, sv in enumerate(svs, start=1)}
    outputs = root.find("ModelStructure/Outputs")
    listed = [int(u.get("index")) for u in outputs]
    assert listed == [i for i, sv in enumerate(svs, start=1) if sv.get("causality") == "output"]
    initial = {int(u.get("index")) for u in root.find("ModelStructure/InitialUnknowns")}
    assert initial == {i for i, sv in enumerate(svs, start=1)
                       if sv.get("causality") in ("output", "calculatedParameter")}
    for u in outputs:
        deps = u.get("dependencies")
        if name == "Detumbler":
            # direct feedthrough: the torque is computed from the rate in the same step
            assert deps.split() == [str(index[f"omega[{i}]"]) for i in (1, 2, 3)]
        else:
            # the outputs are functions of the state alone: no algebraic path from the inputs,
            # so coupling tau_ext to a controller that reads omega makes no algebraic loop
            assert deps == ""


# --- start values: the table's doubles, exactly --------------------------------------------------

def _table_starts(variables, fmi: int) -> dict:
    """{model-description name: [start values]} of the table's parameters and inputs, from the
    rows' own start entries (a sequence in the shape's flat order; none: zeros): FMI 2.0 one
    scalar per entry, FMI 3.0 one array of every element row-major (a symmetric tensor's six
    entries xx, yy, zz, xy, xz, yz filled into all nine)."""
    out = {}
    for v in variables:
        if v.causality not in ("parameter", "input"):
            continue
        size = {"scalar": 1, "vec3": 3, "vec4": 4, "mat3": 9, "sym3": 6}[v.shape]
        zero = {"Real": 0.0, "Integer": 0, "Boolean": False}[v.type]
        entries = [v.start] if v.shape == "scalar" else list(v.start or [zero] * size)
        entries = [zero if e is None else e for e in entries]
        if fmi == 2:
            if v.shape == "scalar":
                out[v.name] = entries
                continue
            if v.shape == "sym3":
                names = [f"{v.name}[{i},{j}]" for i, j in ((1, 1), (2, 2), (3, 3), (1, 2), (1, 3), (2, 3))]
            elif v.shape == "mat3":
                names = [f"{v.name}[{i},{j}]" for i in (1, 2, 3) for j in (1, 2, 3)]
            else:
                names = [f"{v.name}[{i}]" for i in range(1, size + 1)]
            out.update({n: [e] for n, e in zip(names, entries)})
        elif v.shape == "sym3":
            xx, yy, zz, xy, xz, yz = entries
            out[v.name] = [xx, xy, xz, xy, yy, yz, xz, yz, zz]
        else:
            out[v.name] = entries
    return out


def _written_starts(xml: bytes) -> dict:
    """{name: [start values]} as modelDescription.xml writes them, parsed with float/int."""
    root = ET.fromstring(xml)
    fmi = int(root.get("fmiVersion")[0])
    out = {}
    for sv in root.find("ModelVariables"):
        typed = sv[0] if fmi == 2 else sv
        kind = typed.tag
        start = typed.get("start")
        if start is None or sv.get("causality") not in ("parameter", "input"):
            continue
        if kind in ("Real", "Float64"):
            out[sv.get("name")] = [float(s) for s in start.split()]
        elif kind in ("Integer", "Int32"):
            out[sv.get("name")] = [int(s) for s in start.split()]
        else:
            out[sv.get("name")] = [{"true": True, "false": False}[s] for s in start.split()]
    return out


@pytest.fixture(scope="module")
def start_cases(build_dir, tmp_path_factory) -> list:
    """(FMU, FMI version, the table its starts come from) of build/'s FMUs of both versions and a
    cross-check preset of each (its starts applied to the model's table)."""
    fmi3_dir = built_once(tmp_path_factory, "build_fmi3", fmi3=True)
    dest = tmp_path_factory.mktemp("start_presets")
    found = []
    for fmi, folder, module in ((2, build_dir, "fmi2.models"), (3, fmi3_dir, "fmi3.models")):
        for fmu in sorted(folder.glob("*.fmu")):
            cls = getattr(importlib.import_module(f"rigidfmu.{module}"), fmu.stem)
            found.append((fmu, fmi, list(cls.VARIABLES)))
    for name, fmi in (("SatelliteCornerMass", "2.0"), ("SpinnerOmegaPi", "3.0")):
        case = cases.case(name)
        module = "fmi2.models" if fmi == "2.0" else "fmi3.models"
        cls = getattr(importlib.import_module(f"rigidfmu.{module}"), case.model)
        table = [_with_start(v, case.starts[v.name]) if v.name in case.starts else v for v in cls.VARIABLES]
        found.append((fmus.build(case, dest / fmi, fmi), int(fmi[0]), table))
    assert len(found) == 7, found
    return found


def _with_start(var, start):
    import dataclasses
    return dataclasses.replace(var, start=start)


def test_every_start_value_reads_back_as_the_tables_double(start_cases):
    """Every start value in the model description of both FMI versions parses back to exactly the
    double the FMU starts from: the model's table (a preset's starts applied), not a rounding of it
    (16 significant digits do not round-trip every double: 21177999.999999996 is not 21178000)."""
    for fmu, fmi, table in start_cases:
        with zipfile.ZipFile(fmu) as z:
            written = _written_starts(z.read("modelDescription.xml"))
        expected = _table_starts(table, fmi)
        assert sorted(written) == sorted(expected), Path(fmu).name
        for name, values in expected.items():
            assert len(written[name]) == len(values), (Path(fmu).name, name)
            for got, want in zip(written[name], values):
                assert got == type(got)(want), (Path(fmu).name, name, got, want)


def test_a_start_of_sixteen_digits_would_be_caught():
    """The comparison above tells a double from its 16-digit rounding (the test can fail)."""
    exact = 21177999.999999996
    assert float(f"{exact:.16g}") != exact and float(repr(exact)) == exact

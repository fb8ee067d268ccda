"""The model descriptions, parsed: units, descriptions, ranges and the true model structure."""
from __future__ import annotations

import zipfile
import xml.etree.ElementTree as ET

import pytest
from fmpy.validation import validate_fmu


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

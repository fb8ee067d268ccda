"""The detumble loop as an SSP 1.0 system package: ``build/Detumble.ssp``.

    .venv/bin/python scenarios/coupling/ssp.py [--fmus build] [--out build/Detumble.ssp]
    .venv/bin/python scenarios/coupling/ssp.py --check build/Detumble.ssp

The build (``rigidfmu-build``, i.e. ``python3 dev.py build``) writes the
package next to the FMUs it built. An SSP (System Structure and
Parameterization, Modelica Association, 1.0 of 2019-03-05) is a zip with
``SystemStructure.ssd`` at its root and the FMUs under ``resources/``; tools
that load it (libcosim, ecos, fmpy, fmu-manipulation-toolbox ...) build the same
co-simulation that ``scenarios/coupling/cosim.py`` drives by hand:

    satellite: Satellite.fmu with m0 = 0.1 kg (cosim.SATELLITE_START)
    detumbler: Detumbler.fmu with its gains K, tau_max and omega_ref bound explicitly
    satellite.omega[1..3] -> detumbler.omega[1..3]
    detumbler.tau[1..3]   -> satellite.tau_ext[1..3]
    DefaultExperiment 0 .. cosim.STOP_TIME s, and for libcosim (annotation
    com.opensimulationplatform) its fixed-step algorithm at cosim.STEP s

Connector names, kinds and types are taken from the FMUs' model descriptions,
the parameters are component-level inline parameter sets, all named
PARAMETER_SET (local names, as the standard's ParameterBindings section
prescribes for a binding on a component; the values are in the FMUs' own units:
no ssc:Unit is referenced, so no tool converts them): the one form that libcosim
and ecos both apply and no consumer refuses (docs/ssp.md: which forms each
reads). Rules of the standard the XML schema cannot express are checked by
:func:`check_ssp`.

fmpy 0.3.32's ``fmpy.ssp.simulation.simulate_ssp`` reads these bindings but
never applies them (it applies only its ``parameter_set`` argument, with
hierarchical names ``satellite.m0``); :func:`fmpy_parameter_set` turns the
package's own bindings into that argument. ecos applies them when given the
set's name; fmu-manipulation-toolbox's container reads none of them
(scenarios/coupling/ssp_container.py builds one that carries them).
"""
from __future__ import annotations

import argparse
import io
import math
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from fmpy import read_model_description
from rigidfmu_build.archive import portable_bytes, zip_date  # one timestamp rule for every archive we write

from rigidfmu_scenarios.coupling import cosim  # the loop: its parameters, connections, step and stop time

ROOT = Path(__file__).resolve().parents[2]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    # libcosim's own annotations; it matches the prefixes literally, so they are fixed here
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
SSD_NAME = "SystemStructure.ssd"
SYSTEM = "Detumble"
FMU_TYPE = "application/x-fmu-sharedlibrary"

# component name -> FMU file (packaged as resources/<file>)
COMPONENTS = {"satellite": "Satellite.fmu", "detumbler": "Detumbler.fmu"}
CONNECTIONS = ([("satellite", w, "detumbler", w) for w in cosim.OMEGA] +
               [("detumbler", t, "satellite", te) for t, te in zip(cosim.TAU, cosim.TAU_EXT)])
# outputs exposed as connectors beyond the connected ones, so every tool records them
EXTRA_OUTPUTS = {"satellite": ["T_rot"], "detumbler": ["saturated"]}
# One name for every component's parameter set: a consumer that applies a set only by name (ecos:
# init(parameter_set=...), its CLI's --parameterSet) applies the whole system's with that one name;
# libcosim applies each component's first set without being asked.
PARAMETER_SET = "Detumble"
# the controller's parameters bound explicitly (their values: the FMU's own start values)
CONTROLLER_PARAMETERS = ["K", "tau_max", "omega_ref[1]", "omega_ref[2]", "omega_ref[3]"]

# FMI 2.0 types that are SSP 1.0 connector / parameter types of the same name (ssc:Real ...)
SSP_TYPES = ("Real", "Integer", "Boolean", "String")
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def parameters(satellite_md, detumbler_md) -> dict[str, dict]:
    """The values bound per component: the scenario's satellite start values, the
    controller's gains as its model description states them."""
    ctl = {v.name: v for v in detumbler_md.modelVariables}
    sat = {v.name: v for v in satellite_md.modelVariables}
    for name in cosim.SATELLITE_START:
        if name not in sat:
            raise KeyError(f"cosim.SATELLITE_START names {name!r}, which Satellite.fmu lacks")
    return {"satellite": dict(cosim.SATELLITE_START),
            "detumbler": {n: ctl[n].start for n in CONTROLLER_PARAMETERS}}


def _literal(value, typ: str) -> str:
    """A value as an SSP (XML Schema) literal of the variable's type."""
    if typ == "Real":
        return repr(float(value))
    if typ == "Integer":
        return str(int(value))
    if typ == "Boolean":
        if isinstance(value, str):
            value = value.strip().lower() in ("true", "1")
        return "true" if value else "false"
    return str(value)


def _connectors(md, component: str) -> list[tuple[str, str, str]]:
    """(name, kind, SSP type) of the component's connectors, in connection order."""
    names = [s for c, s, _, _ in CONNECTIONS if c == component]
    names += [e for _, _, c, e in CONNECTIONS if c == component]
    names += EXTRA_OUTPUTS.get(component, [])
    variables = {v.name: v for v in md.modelVariables}
    out = []
    for name in dict.fromkeys(names):
        v = variables[name]
        if v.type not in SSP_TYPES:
            raise TypeError(f"{component}.{name}: type {v.type} has no SSP connector here")
        out.append((name, v.causality, v.type))
    return out


def ssd_xml(mds: dict, values: dict, step: float = cosim.STEP,
            stop_time: float = cosim.STOP_TIME) -> bytes:
    """SystemStructure.ssd of the detumble system (UTF-8, SSP 1.0)."""
    root = ET.Element(_q("ssd", "SystemStructureDescription"),
                      {"version": "1.0", "name": SYSTEM,
                       "description": "Satellite.fmu (m0 = 0.1 kg) detumbled by Detumbler.fmu: "
                                      "tau = -K (omega - omega_ref), |tau| <= tau_max",
                       "generationTool": "rigidfmu scenarios/coupling/ssp.py"})
    system = ET.SubElement(root, _q("ssd", "System"), {"name": SYSTEM})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    for comp, fmu in COMPONENTS.items():
        el = ET.SubElement(elements, _q("ssd", "Component"),
                           {"name": comp, "type": FMU_TYPE, "source": f"resources/{fmu}",
                            "implementation": "CoSimulation"})
        conns = ET.SubElement(el, _q("ssd", "Connectors"))
        for name, kind, typ in _connectors(mds[comp], comp):
            c = ET.SubElement(conns, _q("ssd", "Connector"), {"name": name, "kind": kind})
            ET.SubElement(c, _q("ssc", typ))
        bindings = ET.SubElement(el, _q("ssd", "ParameterBindings"))
        binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
        pvalues = ET.SubElement(binding, _q("ssd", "ParameterValues"))
        pset = ET.SubElement(pvalues, _q("ssv", "ParameterSet"),
                             {"version": "1.0", "name": PARAMETER_SET})
        params = ET.SubElement(pset, _q("ssv", "Parameters"))
        variables = {v.name: v for v in mds[comp].modelVariables}
        for name, value in values[comp].items():
            typ = variables[name].type
            p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": name})
            ET.SubElement(p, _q("ssv", typ), {"value": _literal(value, typ)})
    connections = ET.SubElement(system, _q("ssd", "Connections"))
    for a, ac, b, bc in CONNECTIONS:
        ET.SubElement(connections, _q("ssd", "Connection"),
                      {"startElement": a, "startConnector": ac, "endElement": b,
                       "endConnector": bc})
    experiment = ET.SubElement(root, _q("ssd", "DefaultExperiment"),
                               {"startTime": "0.0", "stopTime": repr(float(stop_time))})
    notes = ET.SubElement(experiment, _q("ssd", "Annotations"))
    osp = ET.SubElement(notes, _q("ssc", "Annotation"), {"type": "com.opensimulationplatform"})
    algorithm = ET.SubElement(osp, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": repr(float(step))})
    ET.indent(root)
    return (b'<?xml version="1.0" encoding="UTF-8"?>\n' +
            ET.tostring(root, encoding="unicode").encode("utf-8") + b"\n")


def write_ssp(satellite_fmu, detumbler_fmu, dest, step: float = cosim.STEP,
              stop_time: float = cosim.STOP_TIME) -> Path:
    """Write the SSP package ``dest`` (reproducibly: sorted members, the build's timestamp), its
    FMUs portable (rigidfmu_build.archive.portable_bytes: no path of this machine)."""
    fmus = {"satellite": Path(satellite_fmu), "detumbler": Path(detumbler_fmu)}
    mds = {c: read_model_description(str(f)) for c, f in fmus.items()}
    members = {SSD_NAME: ssd_xml(mds, parameters(mds["satellite"], mds["detumbler"]), step,
                                 stop_time)}
    for comp, fmu in fmus.items():
        # a package for other machines: its FMUs without the record of this machine's Python
        members[f"resources/{COMPONENTS[comp]}"] = portable_bytes(fmu.read_bytes())
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.tmp")
    date = zip_date()
    try:
        with zipfile.ZipFile(tmp, "w") as z:
            for name in sorted(members, key=lambda n: (n != SSD_NAME, n)):
                info = zipfile.ZipInfo(name, date_time=date)
                # the FMUs are zips already: stored (method 0), the .ssd deflated (8)
                info.compress_type = (zipfile.ZIP_DEFLATED if name == SSD_NAME
                                      else zipfile.ZIP_STORED)
                info.create_system = 3
                info.external_attr = 0o100644 << 16
                z.writestr(info, members[name])
        tmp.replace(dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return dest


# --- what SSP 1.0 requires beyond its XML schema ------------------------------------------------

def _schema_problems(root, schema: str, what: str) -> list[str]:
    from fmpy.ssp.ssd import validate_tree
    try:
        validate_tree(root, schema)
    except Exception as exc:                      # fmpy raises a plain Exception with the log
        return [f"{what}: {exc}"]
    return []


def _settable(v) -> bool:
    """SSP 1.0, ParameterBindings: a binding may set FMI 2.0 variables with variability !=
    constant and initial = exact or approx (parameters default to exact; inputs carry a
    start value)."""
    if v.variability == "constant":
        return False
    if v.initial is None:
        return v.causality in ("parameter", "input")
    return v.initial in ("exact", "approx")


def check_ssp(path) -> list[str]:
    """Problems of an SSP 1.0 package (empty: none): packaging (the standard's chapter on
    .ssp files), the SSD and its inline parameter sets against the standard's XML schemas
    (fmpy ships them), and what the schemas cannot say: components are FMI 2.0 co-simulation
    FMUs inside the package, connector names, kinds and types match the FMUs' variables,
    connections go from an output to an input of the same type (or through the system's own
    connectors: its inputs and parameters inward, its outputs outward), each input is fed once,
    the components' bound parameters exist, may be set and have values of their type, names are
    unique, start time < stop time. Bindings on the system itself are schema-checked only."""
    from lxml import etree

    problems: list[str] = []
    with zipfile.ZipFile(path) as z:
        infos = z.infolist()
        for i in infos:
            if i.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                problems.append(f"{i.filename}: compression method {i.compress_type} (0 or 8 only)")
            if i.flag_bits & 0x1:
                problems.append(f"{i.filename}: encrypted")
            if i.extract_version > 20:
                problems.append(f"{i.filename}: needs zip version {i.extract_version / 10} "
                                "(<= 2.0)")
            head, sep, _ = i.filename.partition("/")
            if not sep and not i.filename.endswith(".ssd"):
                problems.append(f"{i.filename}: only .ssd files may sit at the root")
            elif sep and head not in ("resources", "extra", "documentation"):
                problems.append(f"{i.filename}: prefix {head}/ is reserved")
        names = {i.filename for i in infos}
        if SSD_NAME not in names:
            return problems + [f"no {SSD_NAME} at the root of the archive"]
        raw = z.read(SSD_NAME)
        files = {n: z.read(n) for n in names if n.endswith((".fmu", ".ssv"))}
    first = raw.split(b"\n", 1)[0]
    if first.startswith(b"<?xml") and b'encoding="UTF-8"' not in first.replace(b"'", b'"'):
        problems.append(f"{SSD_NAME}: not declared UTF-8 ({first.decode(errors='replace')})")
    root = etree.fromstring(raw)
    problems += _schema_problems(root, "SystemStructureDescription.xsd", SSD_NAME)
    # the 1.0 schema lets inline ParameterValues hold anything: validate each set on its own
    for pset in root.iterfind(".//ssd:ParameterValues/ssv:ParameterSet", NS):
        problems += _schema_problems(etree.fromstring(etree.tostring(pset)),
                                     "SystemStructureParameterValues.xsd",
                                     f"parameter set {pset.get('name')!r}")
    if root.get("version") != "1.0":
        problems.append(f"version = {root.get('version')!r}, expected '1.0'")
    system = root.find("ssd:System", NS)
    if system is None:
        return problems + ["no ssd:System"]
    connectors: dict[str | None, dict] = {}      # element (None: the system) -> name -> (kind, type)
    seen = set()
    for el in system.iterfind("ssd:Elements/*", NS):
        name = el.get("name") or ""
        if not name or name in seen:
            problems.append(f"element name {name!r} is empty or not unique")
        seen.add(name)
        if el.tag != _q("ssd", "Component"):
            problems.append(f"{name}: only components are expected here, found {el.tag}")
            continue
        problems += _check_component(el, name, files, connectors)
    # the system's own connectors: a connection names one by leaving out its element
    connectors[None] = {c.get("name"): (c.get("kind"), _connector_type(c))
                        for c in system.iterfind("ssd:Connectors/ssd:Connector", NS)}
    fed = set()
    for c in system.iterfind("ssd:Connections/ssd:Connection", NS):
        a, ac, b, bc = (c.get(k) for k in ("startElement", "startConnector", "endElement",
                                           "endConnector"))
        start, end = connectors.get(a, {}).get(ac), connectors.get(b, {}).get(bc)
        label = f"connection {a or SYSTEM_SIDE}.{ac} -> {b or SYSTEM_SIDE}.{bc}"
        if start is None or end is None:
            problems.append(f"{label}: a connector is not declared on its element")
            continue
        if not _flows(a is None, start[0], b is None, end[0]):
            problems.append(f"{label}: goes from a {start[0]} to a {end[0]}" +
                            (" (output -> input)" if a is not None and b is not None else
                             " (the system's input or parameter into the system, or an output"
                             " out of it)"))
        if start[1] != end[1]:
            problems.append(f"{label}: types {start[1]} and {end[1]} differ")
        if (b, bc) in fed:
            problems.append(f"{label}: {b}.{bc} is fed by more than one connection")
        fed.add((b, bc))
    experiment = root.find("ssd:DefaultExperiment", NS)
    if experiment is not None and experiment.get("stopTime") is not None:
        t0, t1 = float(experiment.get("startTime", 0.0)), float(experiment.get("stopTime"))
        if not t0 < t1:
            problems.append(f"DefaultExperiment: startTime {t0} is not < stopTime {t1}")
    return problems


SYSTEM_SIDE = "(system)"     # how a message names the system's own connector


def _connector_type(c) -> str | None:
    return next((child.tag.split("}")[1] for child in c
                 if child.tag.startswith(f"{{{NS['ssc']}}}")), None)


def _flows(from_system: bool, start_kind: str, to_system: bool, end_kind: str) -> bool:
    """Whether a connection may go from a connector of kind start_kind to one of end_kind: between
    elements from an output to an input; from the system's own input (or parameter) inward, to an
    element's input (or parameter) or the system's output; from an element's output outward, to
    the system's output."""
    if from_system:
        inward = {"input": ("input",), "parameter": ("input", "parameter")}.get(start_kind, ())
        return (end_kind == "output") if to_system else end_kind in inward
    return start_kind == "output" and end_kind in (("output",) if to_system else ("input",))


def _check_component(el, name, files, connectors) -> list[str]:
    from lxml import etree

    problems = []
    if el.get("type", FMU_TYPE) != FMU_TYPE:
        return [f"{name}: type {el.get('type')!r} is not an FMU"]
    source = el.get("source", "")
    if not source.endswith(".fmu") or source not in files:
        return [f"{name}: source {source!r} is not an FMU inside the package"]
    md = read_model_description(io.BytesIO(files[source]))
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        problems.append(f"{name}: {source} is not an FMI 2.0 co-simulation FMU")
    variables = {v.name: v for v in md.modelVariables}
    own = connectors.setdefault(name, {})
    for c in el.iterfind("ssd:Connectors/ssd:Connector", NS):
        cname, kind = c.get("name"), c.get("kind")
        typ = _connector_type(c)
        v = variables.get(cname)
        if v is None:
            problems.append(f"{name}.{cname}: no such variable in {source}")
            continue
        if cname in own:
            problems.append(f"{name}.{cname}: connector declared twice")
        if kind != v.causality:
            problems.append(f"{name}.{cname}: kind {kind!r} but causality {v.causality!r}")
        if typ != v.type:
            problems.append(f"{name}.{cname}: type {typ!r} but the variable is {v.type}")
        own[cname] = (kind, typ)
    for binding in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        inline = binding.find("ssd:ParameterValues/ssv:ParameterSet", NS)
        ssv = binding.get("source")
        if ssv is None and inline is None:
            problems.append(f"{name}: a parameter binding with neither a source nor values")
            continue
        if ssv is not None:
            if inline is not None:
                problems.append(f"{name}: a parameter binding with a source and inline values")
            if binding.get("sourceBase", "SSD") != "SSD" or ssv not in files:
                problems.append(f"{name}: parameter source {ssv!r} is not a file of the package")
                continue
            inline = etree.fromstring(files[ssv])
            problems += _schema_problems(inline, "SystemStructureParameterValues.xsd", ssv)
        problems += _check_parameters(inline, name, binding.get("prefix") or "", variables,
                                      source)
    return problems


def _check_parameters(pset, name, prefix, variables, source) -> list[str]:
    problems, bound = [], set()
    for p in pset.iterfind("ssv:Parameters/ssv:Parameter", NS):
        pname = prefix + (p.get("name") or "")
        v = variables.get(pname)
        value = next(iter(p), None)
        if v is None:
            problems.append(f"{name}: parameter {pname!r}: no such variable in {source}")
            continue
        if pname in bound:
            problems.append(f"{name}.{pname}: bound twice in one set")
        bound.add(pname)
        if not _settable(v):
            problems.append(f"{name}.{pname}: {v.causality} with variability {v.variability} "
                            f"and initial {v.initial} cannot be set by a binding")
        vtype = value.tag.split("}")[1] if value is not None else None
        if vtype != v.type:
            problems.append(f"{name}.{pname}: value of type {vtype} for a {v.type} variable")
        elif vtype == "Real" and not math.isfinite(float(value.get("value"))):
            problems.append(f"{name}.{pname}: value {value.get('value')} is not finite")
    return problems


# --- running the package with fmpy ---------------------------------------------------------------

def fmpy_parameter_set(path):
    """The package's component bindings as the one ``parameter_set`` fmpy's simulate_ssp
    applies (names ``<component>.<variable>``); fmpy ignores the bindings in the SSD itself."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, find_components, read_ssd

    ssd = read_ssd(str(path))
    out = ParameterSet(name=f"{ssd.name} bindings")
    for comp in find_components(ssd.system):
        for binding in comp.parameterBindings:
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    name = f"{comp.name}.{binding.prefix or ''}{p.name}"
                    out.parameters.append(Parameter(name=name, type=p.type, value=p.value))
    return out


def simulate_fmpy(path, stop_time: float, step: float):
    """fmpy's SSP master on the package, with its own parameters applied (a structured array
    with a field per connector, ``satellite.omega[1]`` ...)."""
    from fmpy.ssp.simulation import simulate_ssp
    return simulate_ssp(str(path), stop_time=stop_time, step_size=step,
                        parameter_set=fmpy_parameter_set(path))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", type=Path, default=ROOT / "build",
                        help="folder with Satellite.fmu and Detumbler.fmu (default: build/)")
    parser.add_argument("--out", type=Path, default=None,
                        help="the package to write (default: <fmus>/Detumble.ssp)")
    parser.add_argument("--check", type=Path, metavar="SSP",
                        help="check an SSP package against SSP 1.0 instead of writing one")
    args = parser.parse_args(argv)
    if args.check:
        problems = check_ssp(args.check)
        for p in problems:
            print(f"{args.check}: {p}")
        print(f"{args.check}: {'OK' if not problems else f'{len(problems)} problem(s)'}")
        return 1 if problems else 0
    out = args.out or args.fmus / f"{SYSTEM}.ssp"
    fmus = [args.fmus / COMPONENTS[c] for c in COMPONENTS]
    for f in fmus:
        if not f.is_file():
            parser.error(f"{f} not found: build the FMUs first (python3 dev.py build)")
    print(f"built {write_ssp(*fmus, out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

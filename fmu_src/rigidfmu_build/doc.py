"""The page every FMU carries as ``documentation/index.html``, written at build time.

Build-time only (not bundled into the FMUs). The variables come from the model's table
(``rigidfmu.fmi.table.Var`` rows: causality, unit, start, valid range, description), the same
rows the adapters register and write into modelDescription.xml; the value references and the
GUID / instantiation token are read from the model description the build just wrote. The
refusal messages on the page are produced by the checks the FMU runs (the table's
``Var.check``, the model's ``validate``, the lifecycle's step and experiment checks), called on
bad values (doc_refusals.py). The page is one self-contained HTML5 file: inline CSS, the icon as a data: URI,
no script, no reference outside itself; it holds no date, so the same sources give the same bytes.
The binaries and sources it names are the FMU's own members, as the build passes them.
"""
from __future__ import annotations

import base64
import dataclasses
import html
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from rigidfmu import __version__
from rigidfmu.fmi.lifecycle import TableLifecycle
from rigidfmu.fmi.table import DIMS, Var, expand, scalar_name

from rigidfmu_build.doc_refusals import as_text, bad_value, lifecycle_refusals, model_refusals, table_refusal

MEMBER = "documentation/index.html"
ICON_MEMBER = {2: "model.png", 3: "terminalsAndIcons/icon.png"}   # FMI 2.0 sec. 2.3; FMI 3.0 sec. 2.5

TYPE_NAMES = {2: {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean"},
              3: {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}}

# --- what the page says per model --------------------------------------------------------------

EQUATIONS = {
    "Satellite": """
<p>A cube of mass <var>m</var> and edge <var>l</var> with an optional point mass
<var>m0</var> on the corner <var>c</var> = (<var>l</var>/2)&nbsp;<code>corner</code>, about the
composite centre of mass, in the Earth's central field (μ = <var>G</var>&nbsp;<var>M</var><sub>earth</sub>):</p>
<ul class="eq">
<li>r′ = v, &nbsp; v′ = −μ r/|r|³ + F<sub>ext</sub>/m<sub>total</sub></li>
<li>R′ = R ω̂ &nbsp; (ω̂ x = ω × x; R = R<sub>ib</sub> maps body to inertial coordinates)</li>
<li>J<sub>c</sub> ω′ = τ − ω × (J<sub>c</sub> ω), &nbsp;
τ = τ<sub>ext</sub> + 3μ/|r|⁵ r<sub>b</sub> × (J<sub>c</sub> r<sub>b</sub>), r<sub>b</sub> = Rᵀ r
&nbsp; (the gravity-gradient term only with <code>gravity_gradient</code> = true)</li>
<li>r<sub>com</sub> = m0 c/(m + m0), &nbsp;
J<sub>c</sub> = J<sub>cube</sub> + m (|r<sub>com</sub>|² I − r<sub>com</sub> r<sub>com</sub>ᵀ)
+ m0 (|d|² I − d dᵀ), d = c − r<sub>com</sub> &nbsp; (parallel-axis theorem;
J<sub>cube</sub> = (1/6) m l² I, or <code>J_body</code>)</li>
<li>E = ½ m<sub>total</sub> |v|² − μ m<sub>total</sub>/|r| + ½ ω·J<sub>c</sub> ω, &nbsp;
L = m<sub>total</sub> r × v + R J<sub>c</sub> ω: both constant without inputs and gravity gradient</li>
</ul>
<p>Where a closed form exists it is evaluated, not integrated: the Kepler orbit while
F<sub>ext</sub> = 0, the torque-free axisymmetric body (the cube with or without its corner mass)
exactly; torques and forces by Taylor series, <code>integrator</code> = 1 by a Lie-group
Dormand–Prince 5(4). Reaching |r| = R<sub>earth</sub> ends the flight: the state stays there,
<code>impacted</code> becomes true and a warning names the time.</p>
""",
    "Spinner": """
<p>A thin disk (mass <var>m</var>, radius <var>a</var>) on a massless rod of length <var>L</var>
from a spherical joint at a fixed pivot, under gravity along −z; body frame at the pivot,
third axis along the rod:</p>
<ul class="eq">
<li>R′ = R ω̂ &nbsp; (ω̂ x = ω × x)</li>
<li>J<sub>o</sub> ω′ = r<sub>g</sub> × (Rᵀ F) + τ<sub>ext</sub> − ω × (J<sub>o</sub> ω), &nbsp;
F = −m g e<sub>z</sub>, r<sub>g</sub> = L e<sub>3</sub></li>
<li>J<sub>o</sub> = J<sub>c</sub> + m L² diag(1, 1, 0), &nbsp;
J<sub>c</sub> = (m a²/4) diag(1, 1, 2) (or <code>J_body</code>)</li>
<li>start: R = R<sub>z</sub>(ψ<sub>0</sub>) R<sub>x</sub>(θ<sub>0</sub>), &nbsp;
ω = (θ′<sub>0</sub>, ψ′<sub>0</sub> sin θ<sub>0</sub>, ω<sub>0</sub>)</li>
<li>E = ½ ω·J<sub>o</sub> ω + m g p<sub>disk,z</sub> and L<sub>z</sub> = e<sub>z</sub>·R J<sub>o</sub> ω:
constant without τ<sub>ext</sub>; the upright top sleeps above
ω<sub>sleep</sub> = √(4 I<sub>1</sub> m g L)/I<sub>3</sub></li>
</ul>
<p>With <code>integrator</code> = 0, no τ<sub>ext</sub> and a disk symmetric about the rod, the
exact Lagrange-top solution (Jacobi elliptic functions) is evaluated; otherwise a Lie-group
Dormand–Prince 5(4) or Taylor series integrate it.</p>
""",
    "Detumbler": """
<p>A stateless rate-damping law:</p>
<ul class="eq">
<li>τ = −K (ω − ω<sub>ref</sub>), scaled to |τ| = τ<sub>max</sub> (direction kept) where it is longer</li>
<li><code>saturated</code> = K |ω − ω<sub>ref</sub>| &gt; τ<sub>max</sub></li>
</ul>
<p>τ depends directly on the input ω (direct feedthrough): it is re-evaluated at every step, at
ExitInitializationMode and whenever an output is read, so a value read right after setting ω
is the torque for that ω.</p>
""",
}

# start values the "how to run it" examples set
EXAMPLE_STARTS = {"Satellite": {"m0": 0.1}, "Spinner": {"omega0": 12.566}, "Detumbler": {"K": 0.01}}

CSS = """
:root { color-scheme: light; }
body { font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
       color: #1d2330; background: #fff; margin: 0; }
main { max-width: 1100px; margin: 0 auto; padding: 1.2em 1.6em 3em; }
header { display: flex; align-items: center; gap: 1.2em; border-bottom: 2px solid #dde3ec;
         padding-bottom: .8em; }
header img { width: 96px; height: 96px; }
h1 { margin: 0; font-size: 1.9em; }
h2 { margin-top: 1.8em; border-bottom: 1px solid #dde3ec; padding-bottom: .2em; }
.sub { color: #556070; margin: .2em 0 0; }
nav ul { display: flex; flex-wrap: wrap; gap: .3em 1.2em; padding: 0; list-style: none; }
a { color: #1f5fbf; }
code, pre, .vr, .start { font-family: ui-monospace, "DejaVu Sans Mono", Menlo, Consolas, monospace;
                         font-size: .9em; }
pre { background: #f4f6fa; border: 1px solid #dde3ec; border-radius: 4px; padding: .7em .9em;
      overflow-x: auto; }
ul.eq li { margin: .25em 0; }
table { border-collapse: collapse; width: 100%; font-size: .86em; }
th, td { border: 1px solid #dde3ec; padding: .25em .45em; text-align: left; vertical-align: top; }
th { background: #eef2f8; }
tbody.group:nth-of-type(even) td { background: #fafbfd; }
td.start { white-space: nowrap; }
table.fmi3 td.start { white-space: normal; min-width: 12em; }
td.description { min-width: 18em; }
.note { color: #556070; }
footer { margin-top: 2.5em; color: #556070; font-size: .85em; }
"""


@dataclasses.dataclass(frozen=True)
class ModelInfo:
    """What the page describes: the FMU's name, its base model ("Satellite", ...), FMI version,
    description, default experiment and the variable table (a preset's starts applied)."""
    name: str
    base: str
    fmi: int
    description: str
    experiment: dict
    variables: tuple


def supported_pythons(header: Path) -> str:
    """The CPython versions the native layer runs on, as its header states them (PE_SUPPORTED)."""
    found = re.search(r'#define\s+PE_SUPPORTED\s+"([^"]+)"', Path(header).read_text())
    if not found:
        raise ValueError(f"{header}: no PE_SUPPORTED definition")
    return found.group(1)


# --- values as the model description writes them ------------------------------------------------

def _text(var: Var, value) -> str:
    if var.type == "Boolean":
        return "true" if bool(value) else "false"
    if var.type == "Integer":
        return str(int(value))
    return repr(float(value))


def scalars(var: Var, fmi: int):
    """(model-description name, start text or None) of a row: FMI 2.0 one per structured scalar,
    FMI 3.0 one array variable whose start lists its elements row-major."""
    has_start = var.causality in ("parameter", "input")
    value = var.initial_value()
    if fmi == 2:
        return [(name, _text(var, value[idx] if idx else value) if has_start else None)
                for name, idx in expand(var)]
    if not has_start:
        return [(var.name, None)]
    return [(var.name, " ".join(_text(var, v) for v in np.ravel(value)))]


def value_references(model_description: bytes) -> dict:
    """{variable name: value reference} of a model description (FMI 2.0 or 3.0)."""
    root = ET.fromstring(model_description)
    return {v.get("name"): v.get("valueReference") for v in root.find("ModelVariables")}


def _identity(model_description: bytes) -> tuple[str, str]:
    root = ET.fromstring(model_description)
    if root.get("fmiVersion", "").startswith("2"):
        return "guid", root.get("guid", "")
    return "instantiationToken", root.get("instantiationToken", "")


# --- the page -------------------------------------------------------------------------------------

def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _variables_table(info: ModelInfo, refs: dict) -> str:
    types = TYPE_NAMES[info.fmi]
    head = (f"<table class=\"variables fmi{info.fmi}\">\n<thead><tr><th>name</th><th>value reference</th>"
            "<th>causality</th><th>variability</th><th>type</th><th>unit</th><th>start</th>"
            "<th>valid range</th><th>description</th></tr></thead>\n")
    groups = []
    if info.fmi == 3:
        groups.append(_group([("time", None)], refs, "independent", "continuous", "Float64", "s",
                             "", "simulation time", None))
    for var in info.variables:
        rng = (_e(var.range_text()) if var.causality in ("parameter", "input")
               and var.type != "Boolean" else "")
        description = var.description
        dims = DIMS[var.shape]
        if info.fmi == 3 and dims:
            description += (f"; an array of {' x '.join(map(str, dims))}" + (", row-major" if len(dims) > 1 else "")
                            + (f", symmetric: {var.name}[i,j] = {var.name}[j,i]" if var.shape == "sym3" else ""))
        elif info.fmi == 2 and var.shape == "sym3":
            description += "; the six independent entries of a symmetric tensor"
        groups.append(_group(scalars(var, info.fmi), refs, var.causality, var.variability,
                             types[var.type], var.unit or "", rng, description, var.name))
    return head + "".join(groups) + "</table>\n"


def _group(entries, refs, causality, variability, type_name, unit, rng, description, row) -> str:
    n = len(entries)
    span = f' rowspan="{n}"' if n > 1 else ""
    ident = f' id="row-{_e(row)}"' if row else ""
    lines = [f'<tbody class="group"{ident}>']
    for k, (name, start) in enumerate(entries):
        if name not in refs:
            raise RuntimeError(f"{name} is in the table but not in the model description")
        cells = [f'<td class="name"><code>{_e(name)}</code></td>',
                 f'<td class="vr">{_e(refs[name])}</td>',
                 f'<td class="causality">{_e(causality)}</td>',
                 f'<td class="variability">{_e(variability)}</td>',
                 f'<td class="type">{_e(type_name)}</td>',
                 f'<td class="unit">{_e(unit)}</td>',
                 f'<td class="start">{_e(start) if start is not None else ""}</td>']
        if k == 0:
            cells += [f'<td class="range"{span}>{rng}</td>',
                      f'<td class="description"{span}>{_e(description)}</td>']
        lines.append(f"<tr>{''.join(cells)}</tr>")
    lines.append("</tbody>\n")
    return "\n".join(lines)


def _refusals_section(cls, info: ModelInfo) -> str:
    fmi = info.fmi
    p = f"fmi{fmi}"
    error, discard = f"{p}Error", f"{p}Discard"
    ranged, finite_only = [], []
    for var in info.variables:
        if var.causality not in ("parameter", "input") or var.type == "Boolean":
            continue
        bad = bad_value(var)
        if bad is None:
            finite_only.append(var)
        else:
            ranged.append((var, bad))
    out = [f"""<p>Every refusal returns <code>{error}</code> (or <code>{discard}</code> where
the step was not taken) and logs a message that names the variable or the call, the value and what
is valid. Parameters are checked at
<code>{p}ExitInitializationMode</code>, inputs there and at every <code>{p}DoStep</code>. The
messages below are the FMU's own, produced by its checks on these values.</p>
<table class="refusals">
<thead><tr><th>variable</th><th>refused value</th><th>status</th><th>message</th></tr></thead>
<tbody>"""]
    for var, bad in ranged:
        name = scalar_name(var, expand(var)[0][1])
        out.append(f"<tr><td><code>{_e(name)}</code></td><td><code>{_e(as_text(bad))}</code></td>"
                   f"<td><code>{error}</code></td><td><code>{_e(table_refusal(var, bad))}</code></td></tr>")
    if finite_only:
        var = finite_only[0]
        names = ", ".join(f"<code>{_e(v.name)}</code>" for v in finite_only)
        out.append(f"<tr><td>{names}</td><td><code>nan</code>, <code>inf</code></td>"
                   f"<td><code>{error}</code></td>"
                   f"<td><code>{_e(table_refusal(var, math.nan))}</code></td></tr>")
    out.append("</tbody>\n</table>")
    checks = model_refusals(cls, info)
    if checks:
        out.append(f"<p>Checks of the parameters together, at <code>{p}ExitInitializationMode</code>:</p>")
        out.append("<table class=\"refusals\">\n<thead><tr><th>what</th><th>values</th>"
                   "<th>status</th><th>message</th></tr></thead>\n<tbody>")
        for what, shown, message in checks:
            out.append(f"<tr><td>{_e(what)}</td><td><code>{_e(shown)}</code></td>"
                       f"<td><code>{error}</code></td><td><code>{_e(message)}</code></td></tr>")
        out.append("</tbody>\n</table>")
    out.append("<p>Calls:</p>\n<table class=\"refusals\">\n<thead><tr><th>call</th><th>what</th>"
               "<th>status</th><th>message</th></tr></thead>\n<tbody>")
    for call, what, message in lifecycle_refusals(fmi):
        out.append(f"<tr><td><code>{_e(call)}</code></td><td><code>{_e(what)}</code></td>"
                   f"<td><code>{error}</code></td><td><code>{_e(message)}</code></td></tr>")
    out.append("</tbody>\n</table>")
    state = "fmi2SetFMUstate" if fmi == 2 else "fmi3SetFMUState"
    sym = ""
    if fmi == 3:
        from rigidfmu.fmi3.slave import SYMMETRY_RTOL     # the FMI 3.0 adapter's own tolerance
        symmetric = [v.name for v in info.variables if v.shape == "sym3" and v.causality == "parameter"]
        sym = "".join(f"""<li><code>{_e(n)}</code> (a 3 x 3 array here) that is not symmetric to
round-off (|J<sub>ij</sub> − J<sub>ji</sub>| ≤ {SYMMETRY_RTOL:g} max|J|): <code>{error}</code> at
<code>{p}ExitInitializationMode</code> naming both entries.</li>
""" for n in symmetric)
    out.append(f"""<ul>
<li>Setting a parameter after <code>{p}ExitInitializationMode</code>, or setting an output or a
calculated parameter: <code>{error}</code> naming it. An unknown value reference or one of another
type: <code>{error}</code> naming both.</li>
<li>A communication step that needs more than {TableLifecycle.MAX_INTERNAL_STEPS:,} internal steps:
<code>{discard}</code> before any work, with the longest step that would be accepted; restore an
FMU state saved before it (<code>{state}</code>) and take shorter steps.</li>
{sym}<li>Values in range whose results overflow: <code>{error}</code> naming the output that became
non-finite and the parameters or inputs of extreme magnitude.</li>
<li>After any other <code>{error}</code> only getters, <code>{p}Reset</code>,
<code>{state}</code> and <code>{p}FreeInstance</code> are allowed.</li>
</ul>""")
    return "\n".join(out)


def _running_section(info: ModelInfo, identity: tuple[str, str], pythons: str,
                     requirements: dict, platforms: list[str]) -> str:
    fmi, name = info.fmi, info.name
    fmu = f"{name}.fmu"
    starts = {k: v for k, v in EXAMPLE_STARTS[info.base].items()
              if k in {var.name for var in info.variables}}
    cli_starts = " ".join(f"{k} {v!r}" for k, v in starts.items())
    outputs = [v for v in info.variables if v.causality == "output" and v.type == "Real"]
    first = next((v for v in outputs if v.name == "omega"), outputs[0] if outputs else None)
    if first is None:
        out_names = []
    elif fmi == 2:
        out_names = [n for n, _ in expand(first)]
    else:
        out_names = [first.name]
    exp = info.experiment
    reqs = ", ".join(f"<code>{_e(r)}</code>" for r in requirements.values())
    ident_name, ident = identity
    plats = ", ".join(f"<code>binaries/{_e(p)}/</code>" for p in platforms) or "none"
    steps = round((exp.get("stop_time") - exp.get("start_time")) / exp.get("step_size"))
    if fmi == 2:
        c_calls = f"""void *so = dlopen("/path/to/unzipped/binaries/linux64/{name}.so", RTLD_NOW);
fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *) dlsym(so, "fmi2Instantiate");
/* ... the other fmi2 functions alike ... */
fmi2Component c = instantiate("{name.lower()}", fmi2CoSimulation, "{ident}",
                              "file:///path/to/unzipped/resources", &amp;callbacks, fmi2False, fmi2False);
setupExperiment(c, fmi2True, {exp.get('tolerance')!r}, {exp.get('start_time')!r}, fmi2False, 0.0);
enterInitializationMode(c);
/* setReal(c, vr, n, values): value references are in the table above */
exitInitializationMode(c);
double t0 = {exp.get('start_time')!r}, h = {exp.get('step_size')!r};
int n = {steps};                           /* the default experiment's steps */
for (int k = 0; k &lt; n; k++)             /* t0 + k h: no sum of step sizes drifts */
    if (doStep(c, t0 + k * h, h, fmi2True) != fmi2OK) break;   /* the logger says why */
/* getReal(c, vr, n, values) */
terminate(c); freeInstance(c);"""
    else:
        c_calls = f"""void *so = dlopen("/path/to/unzipped/binaries/x86_64-linux/{name}.so", RTLD_NOW);
fmi3InstantiateCoSimulationTYPE *instantiate =
    (fmi3InstantiateCoSimulationTYPE *) dlsym(so, "fmi3InstantiateCoSimulation");
/* ... the other fmi3 functions alike ... */
fmi3Instance c = instantiate("{name.lower()}", "{ident}", "/path/to/unzipped/resources/",
                             fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0,
                             NULL, logMessage, NULL);
enterInitializationMode(c, fmi3True, {exp.get('tolerance')!r}, {exp.get('start_time')!r}, fmi3False, 0.0);
/* setFloat64(c, vrs, nvr, values, nValues): an array takes all its elements */
exitInitializationMode(c);
double t0 = {exp.get('start_time')!r}, h = {exp.get('step_size')!r};
int n = {steps};                           /* the default experiment's steps */
for (int k = 0; k &lt; n; k++) {{           /* t0 + k h: no sum of step sizes drifts */
    fmi3Boolean event, terminate_, early; fmi3Float64 reached;
    if (doStep(c, t0 + k * h, h, fmi3True, &amp;event, &amp;terminate_, &amp;early, &amp;reached) != fmi3OK)
        break;                               /* logMessage says why */
}}
/* getFloat64(c, vrs, nvr, values, nValues) */
terminate(c); freeInstance(c);"""
    py_starts = ", ".join(f"{k!r}: {v!r}" for k, v in starts.items())
    simulate_cmd = " ".join([f"fmpy simulate {fmu}", *([f"--start-values {cli_starts}"] if cli_starts else []),
                             f"--output-interval {exp.get('step_size')!r}", f"--output-file {name.lower()}.csv"])
    return f"""<h3>fmpy, from the command line</h3>
<pre>fmpy info {_e(fmu)}
{_e(simulate_cmd)}</pre>
<h3>fmpy, from Python</h3>
<pre>from fmpy import simulate_fmu

result = simulate_fmu({_e(repr(fmu))}, start_values={{{_e(py_starts)}}},
                      stop_time={_e(repr(exp.get('stop_time')))}, output_interval={_e(repr(exp.get('step_size')))},
                      output={_e(repr(out_names))})
print(result[-1])</pre>
<p class="note">A bad start value is refused as described under <a href="#refusals">Refusals</a>;
<code>fmpy simulate</code> prints the message.</p>
<h3>A C host</h3>
<p>Binaries: {plats}. The FMU is co-simulation only. Load the shared library, look up the FMI
{'2.0' if fmi == 2 else '3.0'} functions and instantiate it with the {ident_name}
<code>{_e(ident)}</code>; no <code>LD_PRELOAD</code>, <code>PYTHONHOME</code> or
<code>PYTHONPATH</code> is needed:</p>
<pre>{c_calls}</pre>
<h2 id="python">The Python it needs</h2>
<p>The model runs in CPython inside the host process: {_e(pythons)} (a build with the shared
libpython), with {reqs}. One binary serves all of these versions.</p>
<ul>
<li>A host that has Python (fmpy and other Python tools) runs the model in its own interpreter.</li>
<li>A host without Python (a C host, OMSimulator, Simulink) starts the first usable of:
<code>RIGIDFMU_PYTHON</code> (the python executable of an environment with numpy, e.g.
<code>export RIGIDFMU_PYTHON=~/fmu-env/bin/python</code>), the interpreter recorded at build time
in <code>resources/rigidfmu_python.txt</code> where the FMU has one, and
<code>python3</code>, <code>python3.13</code> … <code>python3.10</code> on <code>PATH</code>.</li>
<li>If none is usable, <code>{'fmi2Instantiate' if fmi == 2 else 'fmi3InstantiateCoSimulation'}</code>
returns no instance and logs <code>{'fmi2Error' if fmi == 2 else 'fmi3Error'}</code> with what it tried and what to set;
a Python without numpy is named with the command that installs it.</li>
</ul>
"""


# what the binaries/ folders hold (a folder not named here is listed without its CPU)
PLATFORM_NAMES = {"linux64": "Linux, x86_64", "x86_64-linux": "Linux, x86_64",
                  "aarch64-linux": "Linux, 64-bit ARM (aarch64)"}


def binaries(members) -> list[str]:
    """The binary members (binaries/<platform>/<file>) of an FMU whose members are ``members``."""
    return sorted(n for n in members if n.startswith("binaries/") and n.count("/") >= 2
                  and not n.endswith("/"))


def _platforms_section(info: ModelInfo, members, model_description: bytes) -> str:
    """The binaries the FMU carries and how an importer builds one for another platform from the
    FMU's own sources/: both read from its members and model description."""
    fmi, root = info.fmi, ET.fromstring(model_description)
    ident = root.find("CoSimulation").get("modelIdentifier")
    rows = "".join(f"<tr><td><code>{_e(n.split('/')[1])}</code></td><td><code>{_e(n)}</code></td>"
                   f"<td>{_e(PLATFORM_NAMES.get(n.split('/')[1], ''))}</td></tr>\n" for n in binaries(members))
    out = [f"""<h2 id="platforms">Platforms and building from the sources</h2>
<table class="platforms">
<thead><tr><th>platform</th><th>binary</th><th>system, CPU</th></tr></thead>
<tbody>
{rows}</tbody>
</table>"""]
    sources = sorted(n for n in members if n.startswith("sources/") and not n.endswith("/"))
    c_files = [n for n in sources if n.endswith(".c")]
    if not c_files:
        out.append("<p>The FMU carries no sources: it runs on the platforms above only.</p>")
        return "\n".join(out)
    listed = [f.get("name") for f in root.iterfind("CoSimulation/SourceFiles/File")]
    if fmi == 2 and listed:
        where = "the model description lists the C files in <code>&lt;SourceFiles&gt;</code>"
    elif fmi == 3 and "sources/buildDescription.xml" in members:
        where = "<code>sources/buildDescription.xml</code> lists the C files"
    else:
        where = "no build description lists them"
    names = ", ".join(f"<code>{_e(n)}</code>" for n in sources if n != "sources/buildDescription.xml")
    if fmi == 2:
        target = f"binaries/linux64/{ident}.so"
        note = ("FMI 2.0 names no CPU: a 64-bit Linux of any CPU loads <code>binaries/linux64/</code> "
                "(fmpy does), so on 64-bit ARM this replaces the x86_64 binary of the unzipped copy.")
    else:
        target = f"binaries/$PLATFORM/{ident}.so"
        note = ("FMI 3.0 names the platform <code>&lt;CPU&gt;-linux</code> on Linux (<code>uname -m</code> "
                "gives the CPU's name, e.g. <code>aarch64</code>, <code>riscv64</code>).")
    commands = ['FMI_HEADERS=$(python3 -c "import fmpy, os; print(os.path.dirname(fmpy.__file__))")/c-code']
    if fmi == 3:
        commands.append("PLATFORM=$(uname -m)-linux")
    commands.append(f"mkdir -p {target.rsplit('/', 1)[0]}")
    commands.append(f'cc -shared -fPIC -O2 -pthread -I"$FMI_HEADERS" -Isources {" ".join(c_files)} '
                    f"-o {target} -ldl")
    out.append(f"""<p>For a platform not above, an importer builds the binary from the FMU's own C
sources ({names}; {where}, as the standard defines). They need no Python header and no libpython,
and compile with C11; the FMI headers (<code>fmi{fmi}Functions.h</code> and those it includes) are
the importer's, e.g. fmpy's <code>c-code</code> folder. In the folder of the unzipped FMU:</p>
<pre>{_e(chr(10).join(commands))}</pre>
<p class="note">{note} <code>-ldl</code> matters for glibc older than 2.34 only.</p>
<p>fmpy builds the same binary with CMake from that source list: <code>fmpy compile
{_e(info.name)}.fmu</code> adds the binary of the machine it runs on to the FMU; in Python,
<code>fmpy.build.build_platform_binary(unzipped_folder)</code>.</p>""")
    return "\n".join(out)


def _naming(info: ModelInfo) -> str:
    """How vectors and matrices appear, with this model's own names as the examples."""
    vector = next((v for v in info.variables if v.shape in ("vec3", "vec4")), None)
    matrix = next((v for v in info.variables if v.shape == "mat3"), None)
    if info.fmi == 2:
        examples = ([f"<code>{_e(scalar_name(vector, (0,)))}</code>"] if vector else []) + (
            [f"<code>{_e(scalar_name(matrix, (1, 2)))}</code> (row 2, column 3)"] if matrix else [])
        return ("Vectors and matrices are structured scalars with 1-based indices"
                + (f": {', '.join(examples)}." if examples else "."))
    text = "Vectors and matrices are array variables; their values are given and read row-major"
    if matrix:
        m = matrix.name
        text += f" (<code>{_e(m)}</code> = {m}[1,1], {m}[1,2], {m}[1,3], {m}[2,1], …)"
    return text + "."


def documentation(cls, info: ModelInfo, model_description: bytes, icon_png: bytes,
                  pythons: str, requirements: dict, members) -> bytes:
    """The bytes of documentation/index.html for the FMU ``info`` describes; ``cls``: its FMI class
    (the model's checks run on it), ``model_description``: the FMU's modelDescription.xml,
    ``members``: the names of its other members (its binaries/ and sources/ are named on the page)."""
    refs = value_references(model_description)
    platforms = sorted({n.split("/")[1] for n in binaries(members)})
    identity = _identity(model_description)
    version = "2.0" if info.fmi == 2 else "3.0"
    exp = info.experiment
    icon = base64.b64encode(icon_png).decode("ascii")
    subtitle = f"FMI {version} co-simulation FMU · rigidfmu {__version__}"
    if info.name != info.base:
        subtitle += f" · the {info.base} model with its own start values and experiment"
    sections = [("model", "The model"), ("variables", "Variables"), ("experiment", "Default experiment"),
                ("refusals", "Refusals"), ("running", "Running it"), ("python", "The Python it needs"),
                ("platforms", "Platforms and sources")]
    nav = "".join(f'<li><a href="#{k}">{_e(t)}</a></li>' for k, t in sections)
    naming = _naming(info)
    page = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_e(info.name)} — FMI {version} co-simulation FMU</title>
<style>{CSS}</style>
</head>
<body>
<main>
<header>
<img src="data:image/png;base64,{icon}" alt="{_e(info.base)} icon" width="96" height="96">
<div>
<h1>{_e(info.name)}</h1>
<p class="sub">{_e(subtitle)}</p>
</div>
</header>
<p>{_e(info.description)}</p>
<nav><ul>{nav}</ul></nav>
<h2 id="model">The model</h2>
{EQUATIONS[info.base].strip()}
<h2 id="variables">Variables</h2>
<p>{naming} Units are SI (<code>N.m</code> is N·m, <code>kg.m2</code> kg·m², <code>1</code>
dimensionless). Parameters are <code>fixed</code>: they can be set until
<code>fmi{info.fmi}ExitInitializationMode</code>; inputs at every step; calculated parameters and
outputs are read only.</p>
{_variables_table(info, refs)}
<h2 id="experiment">Default experiment</h2>
<table class="experiment"><tbody>
<tr><th>start time</th><td>{_e(exp.get('start_time'))} s</td></tr>
<tr><th>stop time</th><td>{_e(exp.get('stop_time'))} s</td></tr>
<tr><th>communication step</th><td>{_e(exp.get('step_size'))} s</td></tr>
<tr><th>tolerance</th><td>{_e(exp.get('tolerance'))} (valid: 0 &lt; tolerance ≤
{TableLifecycle.MAX_TOLERANCE:g}; the results do not depend on the communication step beyond it)</td></tr>
</tbody></table>
<h2 id="refusals">Refusals</h2>
{_refusals_section(cls, info)}
<h2 id="running">Running it</h2>
{_running_section(info, identity, pythons, requirements, platforms)}
{_platforms_section(info, members, model_description)}
<footer>Written by the build from the variable table that also generates
<code>modelDescription.xml</code>; the model description is the authority on every value here.</footer>
</main>
</body>
</html>
"""
    return page.encode("utf-8")

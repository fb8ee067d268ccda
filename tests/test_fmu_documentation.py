"""Every FMU documents itself: documentation/index.html and its icon, checked against what it is.

The oracle of the page's variables is the FMU's own modelDescription.xml, read here with
ElementTree (not with the generator's code): every variable of the model description is on the
page with its value reference, causality, variability, type, unit and start value, and nothing
else is. The page must be valid HTML5 that needs nothing outside itself (a strict parse here,
HTML Tidy, and headless Chromium rendering it without a console message); the icon a valid PNG
of the stated size, in the place each FMI version names (FMI 2.0: model.png at the root; FMI
3.0: terminalsAndIcons/icon.png). FMUs of every kind are checked: build/ (FMI 2.0), build/fmi3/,
the SSP package's, and cross-check presets of both versions.
"""
from __future__ import annotations

import html
import io
import os
import re
import shutil
import struct
import sys
import subprocess
import zipfile
import zlib
from html.parser import HTMLParser
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import simulate_fmu

from rigidfmu_build import build as fmu_build
from rigidfmu_build import icon as fmu_icon
from fmu_run import built_once
from rigidfmu_crosscheck import cases, fmus
from system_packages import require_debian

ROOT = Path(__file__).resolve().parents[1]
PAGE = "documentation/index.html"
ICON = {2: "model.png", 3: "terminalsAndIcons/icon.png"}
VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source",
        "track", "wbr"}


@pytest.fixture(scope="module")
def fmi3_dir(tmp_path_factory) -> Path:
    return built_once(tmp_path_factory, "build_fmi3", fmi3=True)


@pytest.fixture(scope="module")
def presets(tmp_path_factory) -> dict:
    """A cross-check case FMU of each FMI version (presets: other starts, the same builder)."""
    dest = tmp_path_factory.mktemp("presets")
    return {"SatelliteCornerMass": fmus.build(cases.case("SatelliteCornerMass"), dest / "2", "2.0"),
            "SpinnerOmegaPi": fmus.build(cases.case("SpinnerOmegaPi"), dest / "3", "3.0")}


@pytest.fixture(scope="module")
def archives(build_dir, fmi3_dir, presets) -> dict:
    """{label: FMU bytes} of every FMU checked: build/'s, build/fmi3/'s, the SSP's, the presets."""
    found = {f"build/{f.name}": f.read_bytes() for f in sorted(build_dir.glob("*.fmu"))}
    found.update({f"build/fmi3/{f.name}": f.read_bytes() for f in sorted(fmi3_dir.glob("*.fmu"))})
    with zipfile.ZipFile(build_dir / "Detumble.ssp") as ssp:
        for name in ssp.namelist():
            if name.endswith(".fmu"):
                found[f"Detumble.ssp!{name}"] = ssp.read(name)
    found.update({f"cross-check/{k}": v.read_bytes() for k, v in presets.items()})
    assert len(found) >= 9, sorted(found)
    return found


def _fmi(xml: bytes) -> int:
    return int(ET.fromstring(xml).get("fmiVersion")[0])


def _members(data: bytes) -> dict:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        return {n: z.read(n) for n in z.namelist()}


# --- the model description, read independently ---------------------------------------------------

def xml_variables(xml: bytes) -> list[dict]:
    """Every variable of a model description: name, valueReference, causality, variability,
    type, unit, start, min, max, description (FMI 2.0: the typed child holds the last five)."""
    root = ET.fromstring(xml)
    out = []
    for v in root.find("ModelVariables"):
        if root.get("fmiVersion").startswith("2"):
            typed = next(iter(v))
            kind, attrs = typed.tag, typed.attrib
        else:
            kind, attrs = v.tag, v.attrib
        out.append(dict(name=v.get("name"), vr=v.get("valueReference"),
                        causality=v.get("causality", "local"),
                        variability=v.get("variability", "continuous"), type=kind,
                        unit=attrs.get("unit", ""), start=attrs.get("start"), min=attrs.get("min"),
                        max=attrs.get("max"), description=v.get("description", "")))
    return out


# --- the page, read as a browser's parser would -------------------------------------------------

class StrictPage(HTMLParser):
    """Fails on a tag closed out of order or never closed, a stray end tag, a duplicate id; keeps
    the rows of the variables table (cells by class) and every reference to a resource."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.ids: list[str] = []
        self.refs: list[tuple[str, str, str]] = []       # (tag, attribute, value)
        self.doctype = None
        self.rows: list[dict] = []
        self._cell = None
        self._in_variables = False

    def handle_decl(self, decl):
        if self.doctype is None and not self.stack:
            self.doctype = decl

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if a.get("id"):
            self.ids.append(a["id"])
        for key in ("src", "href", "action", "poster", "data", "srcset"):
            if key in a:
                self.refs.append((tag, key, a[key]))
        if tag == "table" and "variables" in a.get("class", "").split():
            self._in_variables = True
        if self._in_variables and tag == "tr":
            self.rows.append({})
        if self._in_variables and tag == "td":
            self._cell = (a.get("class", ""), [])
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        if tag not in VOID:
            self.errors.append(f"<{tag}/> is not a void element")
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self.stack.pop()

    def handle_endtag(self, tag):
        if tag in VOID:
            self.errors.append(f"</{tag}> closes a void element")
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> while {self.stack[-3:]} are open")
            return
        self.stack.pop()
        if tag == "td" and self._cell is not None:
            cls, text = self._cell
            self.rows[-1][cls] = " ".join("".join(text).split())
            self._cell = None
        if tag == "table":
            self._in_variables = False

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[1].append(data)


def parse(page: bytes) -> StrictPage:
    p = StrictPage()
    p.feed(page.decode("utf-8"))
    p.close()
    if p.stack:
        p.errors.append(f"never closed: {p.stack}")
    return p


def test_every_fmu_carries_its_page_and_its_icon_in_its_fmi_versions_place(archives):
    for label, data in archives.items():
        members = _members(data)
        fmi = _fmi(members["modelDescription.xml"])
        assert PAGE in members, label
        assert ICON[fmi] in members, label
        other = ICON[5 - fmi]
        assert other not in members, (label, other)
        # the page shows the icon it ships (inline: the page needs no other file)
        assert members[ICON[fmi]] in _data_uris(members[PAGE]), label


def _data_uris(page: bytes) -> list[bytes]:
    import base64
    return [base64.b64decode(m) for m in re.findall(rb'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)]


def test_the_page_lists_every_variable_as_the_model_description_does(archives):
    for label, data in archives.items():
        members = _members(data)
        xml = members["modelDescription.xml"]
        expected = xml_variables(xml)
        page = parse(members[PAGE])
        rows = [r for r in page.rows if r]              # the header row has no td
        assert [r["name"] for r in rows] == [v["name"] for v in expected], label
        description = ""
        for row, v in zip(rows, expected):
            where = (label, v["name"])
            assert row["vr"] == v["vr"], where
            assert row["causality"] == v["causality"], where
            assert row["variability"] == v["variability"], where
            assert row["type"] == v["type"], where
            assert row["unit"] == v["unit"], where
            if "description" in row:                   # the first row of a quantity's scalars
                description = row["description"]
                rng = row["range"]
            # the model description's text (FMI 3.0 appends the symmetric array's rule to J_body)
            assert description.startswith(v["description"].split("; a symmetric 3x3")[0]), where
            if v["start"] is None:
                assert row["start"] == "", where
            else:
                _same_start(row["start"], v["start"], v["type"], where)
            if " or " in rng:                          # a set of values, within min and max
                allowed = [float(a) for a in rng.split(" or ")]
                assert v["min"] is None or min(allowed) >= float(v["min"]), (where, rng)
                assert v["max"] is None or max(allowed) <= float(v["max"]), (where, rng)
                continue
            if v["min"] is not None:
                lo = re.escape(f"{float(v['min']):g}")
                assert re.search(rf">=? {lo}\b", rng), (where, rng)
            if v["max"] is not None:
                assert f"<= {float(v['max']):g}" in rng, (where, rng)


def _same_start(shown: str, written: str, kind: str, where):
    a, b = shown.split(), written.split()
    assert len(a) == len(b), where
    for x, y in zip(a, b):
        if kind in ("Real", "Float64"):
            assert float(x) == float(y), (where, x, y)      # both the exact double (repr)
        else:
            assert x == y, (where, x, y)


def test_the_page_is_valid_self_contained_html5(archives, tmp_path):
    seen = set()
    for label, data in archives.items():
        page_bytes = _members(data)[PAGE]
        if page_bytes in seen:
            continue
        seen.add(page_bytes)
        page = parse(page_bytes)
        assert page.doctype == "DOCTYPE html", label
        assert not page.errors, (label, page.errors)
        assert len(page.ids) == len(set(page.ids)), label
        text = page_bytes.decode("utf-8")
        assert '<html lang="en">' in text and '<meta charset="utf-8">' in text, label
        for tag, attr, value in page.refs:
            # only the page's own anchors and inline images: nothing to fetch
            assert value.startswith(("#", "data:image/png;base64,")), (label, tag, attr, value)
            if value.startswith("#"):
                assert value[1:] in page.ids, (label, value)
        assert "<script" not in text and "<link" not in text and "@import" not in text, label
        assert "url(" not in text and "http://" not in text and "https://" not in text, label
        assert re.search(r"\b(19|20)\d\d-\d\d-\d\d", text) is None, label    # no date: reproducible
    # HTML Tidy (HTML5 mode) finds neither error nor warning
    require_debian({"tidy": "tidy"})
    for k, page_bytes in enumerate(sorted(seen)):
        f = tmp_path / f"page{k}.html"
        f.write_bytes(page_bytes)
        done = subprocess.run(["tidy", "-errors", "-quiet", str(f)], capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == 0 and not done.stderr.strip(), (k, done.stderr)


def test_the_strict_parse_finds_what_is_wrong():
    """The page checks above catch broken markup (the parser is part of the test, so it is tested)."""
    assert parse(b"<!DOCTYPE html><html><body><p>a</p></body></html>").errors == []
    assert parse(b"<!DOCTYPE html><html><body><table><tr><td>a</tr></table></body></html>").errors
    assert parse(b"<!DOCTYPE html><html><body><p>a</body></html>").errors
    assert parse(b"<!DOCTYPE html><html><body><br></br></body></html>").errors
    assert parse(b"<!DOCTYPE html><html><body><div>").errors


def png_facts(data: bytes) -> dict:
    """Width, height, bit depth, colour type and decoded rows of a PNG, checking every CRC."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, []
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        assert zlib.crc32(kind + body) & 0xFFFFFFFF == crc, kind
        chunks.append((kind, body))
        pos += 12 + length
    assert chunks[0][0] == b"IHDR" and chunks[-1][0] == b"IEND"
    w, h, depth, color, comp, filt, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    raw = zlib.decompress(b"".join(b for k, b in chunks if k == b"IDAT"))
    return dict(width=w, height=h, depth=depth, color=color, interlace=interlace, raw=raw,
                kinds=[k for k, _ in chunks])


def test_the_icons_are_pngs_of_the_stated_size_drawn_for_each_body(archives):
    icons = {}
    for label, data in archives.items():
        members = _members(data)
        fmi = _fmi(members["modelDescription.xml"])
        icons.setdefault(members[ICON[fmi]], []).append(label)
    assert len(icons) == 3, {k[:8]: v for k, v in icons.items()}     # Satellite, Spinner, Detumbler
    for data, labels in icons.items():
        f = png_facts(data)
        assert (f["width"], f["height"]) == (fmu_icon.SIZE, fmu_icon.SIZE) == (128, 128), labels
        assert (f["depth"], f["color"], f["interlace"]) == (8, 6, 0), labels
        assert set(f["kinds"]) == {b"IHDR", b"IDAT", b"IEND"}, labels    # no time or text chunk
        w = f["width"]
        rows = [f["raw"][r * (1 + 4 * w):(r + 1) * (1 + 4 * w)] for r in range(f["height"])]
        assert len(f["raw"]) == f["height"] * (1 + 4 * w) and all(r[0] == 0 for r in rows), labels
        alpha = [px for r in rows for px in r[4::4]]
        drawn = sum(a > 0 for a in alpha) / len(alpha)
        assert 0.1 < drawn < 0.7, (labels, drawn)        # a picture, on a transparent ground
        colours = {bytes(r[1 + 4 * i:4 + 4 * i]) for r in rows for i in range(w) if r[4 + 4 * i] == 255}
        assert len(colours) > 20, labels


def test_the_page_and_icon_are_reproducible_from_the_fmu_they_describe(satellite_fmu, fmi3_dir, presets):
    """Written again from the FMU's own model description, the page and icon are the same bytes:
    nothing in them depends on the time or the machine (a rebuild's archives are compared whole in
    test_robustness)."""
    for fmu, fmi, preset in ((satellite_fmu, 2, None), (fmi3_dir / "Spinner.fmu", 3, None),
                             (presets["SatelliteCornerMass"], 2,
                              fmus.preset(cases.case("SatelliteCornerMass")))):
        members = _members(Path(fmu).read_bytes())
        again = fmu_build.documentation_members(
            [n for n in members if n not in (PAGE, ICON[fmi])], members["modelDescription.xml"],
            Path(fmu).stem, fmi, preset)
        assert again == {PAGE: members[PAGE], ICON[fmi]: members[ICON[fmi]]}, fmu


def test_the_refusals_on_the_page_are_the_fmus_own(satellite_fmu):
    """A refusal the page shows is what the FMU logs for that value, through fmpy."""
    from fmu_run import refused

    page = _members(Path(satellite_fmu).read_bytes())[PAGE].decode()
    status, log = refused(satellite_fmu, start={"m0": -1.0})
    assert status == 3                                  # fmi2Error
    assert "m0 = -1.0 is invalid: valid range is &gt;= 0 kg" in page
    assert "m0 = -1.0 is invalid: valid range is >= 0 kg" in log
    status, log = refused(satellite_fmu, start={"r0[1]": 6.0e6, "r0[2]": 0.0, "r0[3]": 0.0})
    message = "r0 = [6000000.0, 0.0, 0.0] is invalid: |r0| = 6e+06 m must be &gt; R_earth"
    assert status == 3 and message in page and message.replace("&gt;", ">") in log


# --- the platforms it carries, and building another's binary from its sources ---------------------

def platform_section(page: bytes) -> dict:
    """What the page's "Platforms and sources" section names: the binaries in its table, the
    sources in its text, the commands of its build (unescaped), the rest of its text."""
    text = page.decode("utf-8")
    section = text[text.index('<h2 id="platforms">'):text.index("<footer")]
    pre = re.search(r"<pre>(.*?)</pre>", section, re.S)
    return dict(binaries=re.findall(r"<tr><td><code>[^<]+</code></td><td><code>([^<]+)</code></td>", section),
                sources=re.findall(r"<code>(sources/[^<]+)</code>", section.split("<pre>")[0]),
                commands=html.unescape(pre.group(1)).splitlines() if pre else [],
                text=html.unescape(re.sub(r"<[^>]+>", "", section)))


def _docs_cc_line(fmi: int) -> str:
    """The cc line docs/fmu-contents.md gives (test_fmu_contents runs it) for the FMI 2.0 or 3.0 Satellite."""
    folder = "linux64" if fmi == 2 else "x86_64-linux"
    text = (ROOT / "docs" / "fmu-contents.md").read_text()
    return re.search(rf"^ *(cc .* -o binaries/{folder}/Satellite\.so .*)$", text, re.M).group(1)


def test_the_page_names_the_fmus_binaries_and_how_to_build_one_from_its_own_sources(archives):
    for label, data in archives.items():
        members = _members(data)
        xml = members["modelDescription.xml"]
        fmi = _fmi(xml)
        ident = ET.fromstring(xml).find("CoSimulation").get("modelIdentifier")
        found = platform_section(members[PAGE])
        binaries = sorted(n for n in members if n.startswith("binaries/") and not n.endswith("/"))
        assert found["binaries"] == binaries and binaries, label
        sources = sorted(n for n in members if n.startswith("sources/") and not n.endswith("/"))
        c_files = [n for n in sources if n.endswith(".c")]
        assert sorted(set(found["sources"])) == sources and len(c_files) == 3, (label, found["sources"])
        # the cc line of docs/fmu-contents.md with this FMU's own C files and identifier
        target = f"binaries/linux64/{ident}.so" if fmi == 2 else f"binaries/$PLATFORM/{ident}.so"
        cc = _docs_cc_line(fmi).replace("sources/*.c", " ".join(c_files))
        cc = re.sub(r"-o \S+", f"-o {target}", cc)
        assert found["commands"][-2:] == [f"mkdir -p {target.rsplit('/', 1)[0]}", cc], (label, found["commands"])
        assert found["commands"][0].startswith("FMI_HEADERS=$(python3 -c "), label
        assert ("PLATFORM=$(uname -m)-linux" in found["commands"]) == (fmi == 3), label
        # the source list in the standard's place, as the page says
        if fmi == 2:
            listed = [f.get("name") for f in ET.fromstring(xml).iterfind("CoSimulation/SourceFiles/File")]
            assert sorted(f"sources/{n}" for n in listed) == c_files, label
            assert "<SourceFiles>" in found["text"], label
        else:
            assert "sources/buildDescription.xml" in members, label
            assert "sources/buildDescription.xml lists the C files" in found["text"], label
        assert f"fmpy compile {Path(label.split('!')[-1]).stem}.fmu" in " ".join(found["text"].split()), label
        assert "build_platform_binary" in found["text"], label


def test_the_platform_section_follows_the_members_it_is_given(fmi3_dir):
    """Not a fixed text: without its aarch64 binary the page names x86_64-linux only; without its
    sources it says there are none and gives no build."""
    members = _members((fmi3_dir / "Spinner.fmu").read_bytes())
    xml = members["modelDescription.xml"]
    names = [n for n in members if n not in (PAGE, ICON[3])]
    assert "binaries/aarch64-linux/Spinner.so" in names
    fewer = fmu_build.documentation_members([n for n in names if "aarch64" not in n], xml, "Spinner", 3)
    assert platform_section(fewer[PAGE])["binaries"] == ["binaries/x86_64-linux/Spinner.so"]
    bare = platform_section(fmu_build.documentation_members(
        [n for n in names if not n.startswith("sources/")], xml, "Spinner", 3)[PAGE])
    assert bare["commands"] == [] and bare["sources"] == [] and "carries no sources" in bare["text"]


@pytest.mark.parametrize("which", ["Satellite.fmu", "fmi3/Spinner.fmu"])
def test_the_pages_build_commands_make_a_binary_that_runs_as_the_shipped_one(which, build_dir, fmi3_dir,
                                                                             tmp_path):
    """The commands on the page, run by a shell in the unzipped FMU whose binaries/ were deleted,
    build the binary of this machine; the FMU then gives the shipped binary's outputs bit for bit."""
    if shutil.which("cc") is None:
        pytest.skip("no C compiler (cc) on PATH")
    fmu = build_dir / which if "/" not in which else fmi3_dir / which.split("/")[1]
    shipped, rebuilt = tmp_path / "shipped", tmp_path / "rebuilt"
    for folder in (shipped, rebuilt):
        with zipfile.ZipFile(fmu) as z:
            z.extractall(folder)
    shutil.rmtree(rebuilt / "binaries")
    commands = platform_section((rebuilt / PAGE).read_bytes())["commands"]
    # the page's python3 is one with fmpy: this test's interpreter first on PATH
    env = dict(os.environ, PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
    done = subprocess.run(["bash", "-e", "-c", "\n".join(commands)], cwd=rebuilt, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    built = sorted(str(p.relative_to(rebuilt)) for p in (rebuilt / "binaries").rglob("*.so"))
    folder = "linux64" if "/" not in which else f"{os.uname().machine}-linux"
    assert built == [f"binaries/{folder}/{fmu.stem}.so"], built
    results = [simulate_fmu(str(d), stop_time=1.0, output_interval=0.1) for d in (shipped, rebuilt)]
    assert results[0].dtype.names == results[1].dtype.names
    for name in results[0].dtype.names:
        assert np.array_equal(results[0][name], results[1][name]), name


# --- a real browser -------------------------------------------------------------------------------

CHROMIUM_FLAGS = ["--headless", "--disable-gpu", "--no-sandbox", "--hide-scrollbars",
                  "--enable-logging=stderr", "--v=0",
                  # nothing leaves this machine, whatever the page (or the browser) asks for
                  "--host-resolver-rules=MAP * ~NOTFOUND", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run",
                  "--disable-default-apps", "--disable-extensions"]


@pytest.mark.parametrize("which", ["Satellite.fmu", "fmi3/Spinner.fmu"])
def test_chromium_renders_the_page_from_the_unzipped_fmu_without_a_console_message(
        which, build_dir, fmi3_dir, tmp_path):
    require_debian({"chromium": "chromium"})
    fmu = build_dir / which if "/" not in which else fmi3_dir / which.split("/")[1]
    unzipped = tmp_path / "fmu"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(unzipped)
    shot = tmp_path / "page.png"
    done = subprocess.run(["chromium", *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}",
                           "--window-size=1200,1600", f"--screenshot={shot}",
                           (unzipped / PAGE).as_uri()], capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    console = [line for line in done.stderr.splitlines() if ":CONSOLE" in line]
    assert console == [], console
    f = png_facts(shot.read_bytes())
    assert (f["width"], f["height"]) == (1200, 1600)
    # rendered, not blank: the page's text and its icon make many distinct colours
    assert len(set(f["raw"][::97])) > 30


def test_a_console_message_would_be_seen(tmp_path):
    """The browser check above can fail: a page that logs to the console is caught."""
    require_debian({"chromium": "chromium"})
    page = tmp_path / "bad.html"
    page.write_text('<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>x</title>'
                    '</head><body><script>console.error("seen")</script></body></html>')
    done = subprocess.run(["chromium", *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}",
                           f"--screenshot={tmp_path / 'bad.png'}", page.as_uri()],
                          capture_output=True, text=True, timeout=180)
    assert any(":CONSOLE" in line and "seen" in line for line in done.stderr.splitlines()), done.stderr[-2000:]

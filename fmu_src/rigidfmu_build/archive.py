"""What an FMU archive holds and when it was made: the build's date, the reproducible archive, the
model description's stamp (generationTool, generationDateAndTime, GUID or instantiationToken, FMI
2.0 SourceFiles), the FMU's own members (no stock binaries, the native layer's sources/), and the
check that an FMU for other machines names no path of this one (docs/fmu-contents.md)."""
from __future__ import annotations

import datetime
import functools
import hashlib
import io
import os
import subprocess
import sys
import sysconfig
import tempfile
import time
import uuid
import zipfile
from pathlib import Path
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from rigidfmu_build.native.build_native import RECORD_NAME, source_files, source_members

HERE = Path(__file__).resolve().parent


# --- the build's date: generationDateAndTime and every archive member's timestamp -----------------
# The same sources give the same FMU bytes: the date is not the clock's but, in this order,
# SOURCE_DATE_EPOCH (the reproducible-builds convention), the commit time of HEAD of the git
# checkout this script is tracked in, or FALLBACK_EPOCH (1980-01-01T00:00:00Z, the earliest
# time a zip member can carry).
FALLBACK_EPOCH = 315532800


@functools.lru_cache(maxsize=1)
def _commit_time() -> int | None:
    """HEAD's commit time (git log -1 --format=%ct) if this script is tracked in a git checkout."""
    git = ["git", "-C", str(HERE)]
    try:
        tracked = subprocess.run([*git, "ls-files", "--error-unmatch", Path(__file__).name],
                                 capture_output=True, timeout=30)
        if tracked.returncode != 0:
            return None
        out = subprocess.run([*git, "log", "-1", "--format=%ct"], capture_output=True, text=True,
                             timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None                      # no git, or it hangs: not a checkout we can read
    return int(out.stdout) if out.returncode == 0 and out.stdout.strip().isdigit() else None


def build_epoch() -> int:
    """The build's date as a Unix time (see above); a SOURCE_DATE_EPOCH that is not a whole
    number of seconds from 1980 on is a ValueError naming it."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch:
        if not epoch.isdigit() or int(epoch) < FALLBACK_EPOCH:
            raise ValueError(f"SOURCE_DATE_EPOCH = {epoch!r} is not a Unix time from 1980 on "
                             f"(whole seconds since 1970-01-01T00:00:00Z, at least {FALLBACK_EPOCH})")
        return int(epoch)
    commit = _commit_time()
    return max(commit, FALLBACK_EPOCH) if commit is not None else FALLBACK_EPOCH


def generation_date() -> str:
    """generationDateAndTime: the build's date in UTC, e.g. 2026-12-24T02:17:03Z."""
    date = datetime.datetime.fromtimestamp(build_epoch(), datetime.timezone.utc)
    return date.strftime("%Y-%m-%dT%H:%M:%SZ")


def zip_date() -> tuple:
    """Timestamp of every archive member: the build's date (a zip holds no time zone: UTC)."""
    return tuple(time.gmtime(build_epoch())[:6])


def normalize_archive(fmu: Path, edit=None, date: tuple | None = None) -> None:
    """Rewrite the FMU reproducibly: modelDescription.xml first and the other members sorted by
    name, one fixed timestamp (``date``, default the build's), fixed permissions (0644, 0755 for
    binaries), no comments. ``edit``: a function of {member: bytes} returning the members to
    write instead."""
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zin:
        members = {i.filename: zin.read(i) for i in zin.infolist() if not i.is_dir()}
    if edit is not None:
        members = edit(members)
    bad = [n for n in members if "__pycache__" in n or n.endswith(".pyc") or n.startswith("/")
           or ".." in n.split("/")]
    if bad:
        raise RuntimeError(f"{fmu}: unexpected archive members {bad}")
    order = sorted(members, key=lambda n: (n != "modelDescription.xml", n))
    date = zip_date() if date is None else date
    tmp = fmu.with_name(f".{fmu.name}.{os.getpid()}.tmp")
    try:
        with zipfile.ZipFile(tmp, "w") as zout:
            for name in order:
                info = zipfile.ZipInfo(name, date_time=date)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.create_system = 3
                binary = name.startswith("binaries/")
                info.external_attr = ((0o100755 if binary else 0o100644) << 16)
                zout.writestr(info, members[name], compresslevel=9)
        os.replace(tmp, fmu)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


# --- what an FMU holds: only what runs, its own sources, what made it --------------------------
def generation_tool() -> str:
    """generationTool of every FMU: the project's name and version, e.g. "rigidfmu 0.1.0"."""
    from rigidfmu import __version__
    return f"rigidfmu {__version__}"


def describe(xml: bytes, fmi: int, build: str) -> bytes:
    """The model description pythonfmu/pythonfmu3 wrote, stamped by this build: generationTool,
    generationDateAndTime (the build's date), for FMI 2.0 the native layer's C files as
    <SourceFiles> of <CoSimulation> (FMI 2.0, section 4.3.1), and as GUID (FMI 2.0) or
    instantiationToken (FMI 3.0) a name-based UUID of the description itself (without its
    identity and date) and of ``build``, the bundled package's name (which carries a hash of every
    source file): it changes exactly when the FMU's interface or code does. pythonfmu draws a
    uuid1 instead, which holds the build's time and this machine's MAC address."""
    root = ET.fromstring(xml)
    for element in root.iter():           # pythonfmu's indentation; written anew below
        if element.text is not None and not element.text.strip():
            element.text = None
        if element.tail is not None and not element.tail.strip():
            element.tail = None
    ident = "guid" if fmi == 2 else "instantiationToken"
    if fmi == 2:
        cosim = root.find("CoSimulation")
        for old in cosim.findall("SourceFiles"):
            cosim.remove(old)
        files = ET.SubElement(cosim, "SourceFiles")
        for name in source_files(2):
            ET.SubElement(files, "File", name=name)
    attrib = {}
    for key, value in root.attrib.items():
        if key == "generationDateAndTime":
            continue
        attrib[key] = "" if key == ident else value
        if key == "generationTool":
            attrib[key] = generation_tool()
    root.attrib.clear()
    root.attrib.update(attrib)
    digest = hashlib.sha256(build.encode() + b"\0" + ET.tostring(root, "UTF-8")).hexdigest()
    attrib[ident] = str(uuid.uuid5(uuid.NAMESPACE_URL, f"urn:rigidfmu:{digest}"))
    dated = {}
    for key, value in attrib.items():     # the date right after generationTool, as FMI lists them
        dated[key] = value
        if key == "generationTool":
            dated["generationDateAndTime"] = generation_date()
    root.attrib.clear()
    root.attrib.update(dated)
    return parseString(ET.tostring(root, "UTF-8")).toprettyxml(indent="\t", encoding="UTF-8")


def own_members(fmu: Path, name: str, fmi: int, build: str) -> None:
    """Make the FMU pythonfmu/pythonfmu3 built hold only what runs: without their stock binaries
    (every binaries/ member: install_into_fmu then adds ours) and pythonfmu3's C++ sources (a layer
    the FMU does not use), with the native layer's own sources/ and the stamped model description."""
    def edit(members: dict) -> dict:
        kept = {n: d for n, d in members.items() if not n.startswith(("binaries/", "sources/"))}
        kept["modelDescription.xml"] = describe(kept["modelDescription.xml"], fmi, build)
        kept.update(source_members(fmi, name))
        return kept
    normalize_archive(fmu, edit)


# --- FMUs for other machines: no path of this one ---------------------------------------------
def portable_bytes(fmu: bytes) -> bytes:
    """The FMU ``fmu`` (its bytes) as a portable build (--portable) makes it: without the record of
    this machine's Python (resources/rigidfmu_python.txt); every other member the same, with the
    same timestamp."""
    with tempfile.TemporaryDirectory(prefix="rigidfmu_portable_") as tmp:
        path = Path(tmp) / "portable.fmu"
        path.write_bytes(fmu)
        with zipfile.ZipFile(path) as z:
            date = z.getinfo("modelDescription.xml").date_time
        normalize_archive(path, lambda members: {n: d for n, d in members.items()
                                                 if n != f"resources/{RECORD_NAME}"}, date)
        return path.read_bytes()


def machine_paths() -> list[str]:
    """Absolute paths of this machine an FMU for others must not name: the home, the Python's
    prefixes and library folder (a venv's and the base interpreter's), this source tree, the
    temporary folder the build works in. Paths too general to be telling (/, /usr) are left out."""
    paths = {str(Path.home()), sys.prefix, sys.base_prefix, sys.exec_prefix,
             str(Path(sys.executable).parent), str(HERE.parents[1]), tempfile.gettempdir(),
             sysconfig.get_config_var("LIBDIR") or ""}
    general = {"", "/", "/usr", "/usr/local", "/bin", "/usr/bin", "/usr/lib"}
    return sorted(p.rstrip("/") for p in paths if p.rstrip("/") not in general)


def paths_in_archive(fmu: Path, paths=None) -> list[tuple[str, str]]:
    """(member, path) for every member of the FMU (or of an FMU inside it, e.g. an SSP's
    resources/X.fmu, as "resources/X.fmu!member") that contains one of ``paths``
    (default: machine_paths())."""
    paths = machine_paths() if paths is None else paths
    found = []

    def scan(z: zipfile.ZipFile, prefix: str):
        for info in z.infolist():
            data = z.read(info)
            if info.filename.endswith(".fmu"):
                with zipfile.ZipFile(io.BytesIO(data)) as inner:
                    scan(inner, f"{prefix}{info.filename}!")
            found.extend((prefix + info.filename, p) for p in paths if p.encode() in data)

    with zipfile.ZipFile(fmu) as z:
        scan(z, "")
    return found


class MachinePathError(RuntimeError):
    """A portable FMU holds a path of the build machine."""


def check_portable(fmu: Path) -> Path:
    """``fmu``, or a MachinePathError naming each member that holds a path of this machine."""
    found = paths_in_archive(fmu)
    if found:
        raise MachinePathError(f"{fmu} is meant for other machines but holds this machine's paths: "
                               + "; ".join(f"{member}: {path}" for member, path in found))
    return fmu

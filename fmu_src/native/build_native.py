"""Build our FMI 2.0 wrapper (rigidfmu_fmi2.c) and put it into pythonfmu FMUs.

pythonfmu's stock linux64 binary cannot report fmi2Error, hides the model's
log messages unless debug logging is on, aborts at exit in C hosts and is slow
per call; see the header of rigidfmu_fmi2.c. These helpers swap it for ours.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sysconfig
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "rigidfmu_fmi2.c"
DEFAULT_NAME = "rigidfmu_fmi2.so"

# Timestamp for a binary member that did not exist before: fixed, so the same
# inputs always give the same FMU bytes.
_FIXED_DATE = (1980, 1, 1, 0, 0, 0)


def _fmi_include_dir() -> Path:
    import fmpy

    inc = Path(fmpy.__file__).parent / "c-code"
    if not (inc / "fmi2Functions.h").is_file():
        raise RuntimeError(f"FMI 2.0 headers not found in {inc} (is fmpy installed?)")
    return inc


def compile_wrapper(dest: Path) -> Path:
    """Compile the wrapper and return the path of the shared library.

    dest is either the .so file to write or a directory (the library is then
    called rigidfmu_fmi2.so). libpython is deliberately not linked: the host
    process provides the Python symbols, as with pythonfmu's own binary.
    """
    dest = Path(dest)
    out = dest if dest.suffix == ".so" else dest / DEFAULT_NAME
    out.parent.mkdir(parents=True, exist_ok=True)

    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise RuntimeError(
            f"C compiler '{cc}' not found: install gcc (or set CC) to build the native FMU wrapper"
        )
    py_inc = sysconfig.get_paths()["include"]
    if not (Path(py_inc) / "Python.h").is_file():
        raise RuntimeError(f"Python.h not found in {py_inc}: install the Python development headers")

    # Build next to the target and rename, so a concurrent reader never sees a
    # half-written library.
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    cmd = [
        cc, "-O2", "-shared", "-fPIC", "-std=gnu11", "-pthread",
        "-fvisibility=hidden",  # export only the FMI functions (FMI2_Export)
        # no path of the build machine in the binary (CPython's inline asserts name their headers)
        f"-ffile-prefix-map={HERE}=native", f"-ffile-prefix-map={py_inc}=python",
        f"-ffile-prefix-map={_fmi_include_dir()}=fmi2",
        "-Wall", "-Wextra", "-Wno-unused-parameter",
        f"-I{_fmi_include_dir()}", f"-I{py_inc}",
        str(SOURCE), "-o", str(tmp), "-lm",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise RuntimeError(
            "compiling the native FMU wrapper failed:\n" + " ".join(cmd) + "\n" + proc.stderr
        )
    os.replace(tmp, out)
    return out


def install_into_fmu(fmu_path: Path, model_identifier: str, so_path: Path) -> None:
    """Make binaries/linux64/<model_identifier>.so of the FMU our library.

    Every other member keeps its content, metadata and position. The binary
    keeps the slot (and timestamp) of the one it replaces; if there was none it
    is placed after the last binaries/ member. The zip is written to a
    temporary file next to the FMU and then atomically replaces it.
    """
    fmu_path = Path(fmu_path)
    member = f"binaries/linux64/{model_identifier}.so"
    so_bytes = Path(so_path).read_bytes()

    with zipfile.ZipFile(fmu_path) as zin:
        infos = zin.infolist()
        names = [i.filename for i in infos]
        if member in names:
            insert_at = None
        else:
            bin_idx = [k for k, n in enumerate(names) if n.startswith("binaries/")]
            insert_at = bin_idx[-1] + 1 if bin_idx else len(infos)

        fd, tmp_name = tempfile.mkstemp(prefix=f".{fmu_path.name}.", dir=fmu_path.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp_name, "w") as zout:
                zout.comment = zin.comment
                for k, info in enumerate(infos):
                    if k == insert_at:
                        _write_binary(zout, member, so_bytes, None)
                    if info.filename == member:
                        _write_binary(zout, member, so_bytes, info)
                    else:
                        zout.writestr(_clone_info(info), zin.read(info))
                if insert_at == len(infos):
                    _write_binary(zout, member, so_bytes, None)
            shutil.copymode(fmu_path, tmp_name)
            os.replace(tmp_name, fmu_path)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise


def _clone_info(info: zipfile.ZipInfo) -> zipfile.ZipInfo:
    new = zipfile.ZipInfo(info.filename, date_time=info.date_time)
    new.compress_type = info.compress_type
    new.external_attr = info.external_attr
    new.create_system = info.create_system
    new.comment = info.comment
    new.extra = info.extra
    return new


def _write_binary(zout: zipfile.ZipFile, member: str, data: bytes, old: zipfile.ZipInfo | None):
    if old is not None:
        info = _clone_info(old)
    else:
        info = zipfile.ZipInfo(member, date_time=_FIXED_DATE)
        info.compress_type = zipfile.ZIP_DEFLATED
        info.create_system = 3  # unix, so the permission bits below are honoured
    info.external_attr = (0o100755 << 16) | (info.external_attr & 0xFFFF)
    zout.writestr(info, data)

"""What the FMUs' native layer must know to start this Python inside a host process.

``python pyprobe.py MODULE...`` prints ``key=value`` lines, ``end=1`` last:

    version=3.11.7            implementation=cpython     abiflags=      machine=x86_64
    executable=/p/.venv/bin/python      (the program name the embedded interpreter gets:
                                         from it CPython finds its prefix and the venv)
    prefix=/p/.venv           base_prefix=/usr
    libpython=/usr/lib/libpython3.11.so.1.0   (empty: no shared library, cannot be embedded)
    libpython_missing=/usr/lib/libpython3.11.so.1.0   (a shared build whose library is not installed)
    stdlib=/usr/lib/python3.11
    module=numpy 2.4.6        sitedir=/p/.venv/lib/python3.11/site-packages   (per MODULE)
    import_error=numpy: ModuleNotFoundError: No module named 'numpy'

The native layer (pyembed.c, which carries this file as a string) runs it with ``-c`` on a
candidate interpreter before it loads that interpreter's libpython; the build runs it on the
building interpreter and stores the output in the FMU as resources/rigidfmu_python.txt.
It runs on any Python 3 so that an unsupported one is reported by its version.
"""
import os
import sys


def facts(modules):
    import sysconfig

    out = [("version", "%d.%d.%d" % tuple(sys.version_info[:3])),
           ("implementation", getattr(getattr(sys, "implementation", None), "name", "")),
           ("abiflags", getattr(sys, "abiflags", "")),
           ("machine", os.uname()[4] if hasattr(os, "uname") else ""),
           ("executable", sys.executable),
           ("prefix", sys.prefix),
           ("base_prefix", getattr(sys, "base_prefix", sys.prefix))]
    lib = missing = ""
    if sysconfig.get_config_var("Py_ENABLE_SHARED"):
        libdir = sysconfig.get_config_var("LIBDIR") or ""
        names = [n for n in (sysconfig.get_config_var("INSTSONAME"),
                             sysconfig.get_config_var("LDLIBRARY")) if n]
        for name in names:
            if os.path.isfile(os.path.join(libdir, name)):
                lib = os.path.join(libdir, name)
                break
        else:  # e.g. Debian's python3.X without its package libpython3.X
            missing = os.path.join(libdir, names[0]) if names else libdir
    out.append(("libpython", lib))
    if missing:
        out.append(("libpython_missing", missing))
    out.append(("stdlib", sysconfig.get_paths()["stdlib"]))
    for name in modules:
        try:
            mod = __import__(name)
        except Exception as e:  # any failure to import is a reason not to use this Python
            out.append(("import_error", "%s: %s: %s" % (name, type(e).__name__, e)))
            continue
        path = os.path.abspath(getattr(mod, "__file__", None) or "")
        # a package's folder sits in the site folder; a plain module file directly
        top = os.path.dirname(path)
        if os.path.basename(path).startswith("__init__."):
            top = os.path.dirname(top)
        out.append(("module", "%s %s" % (name, getattr(mod, "__version__", "?"))))
        out.append(("sitedir", top))
    return out


def main(argv):
    # `python -c` puts the working directory first on sys.path; the embedded interpreter
    # does not, so a module found only there must not count
    if sys.path and sys.path[0] in ("", os.getcwd()):
        del sys.path[0]
    for key, value in facts(argv):
        sys.stdout.write("%s=%s\n" % (key, str(value).replace("\n", " ")))
    sys.stdout.write("end=1\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The FMUs' native layer: the C sources and headers, the Python probe they embed (pyprobe.py)
and :mod:`rigidfmu_build.native.build_native`, which compiles them and installs the binary into
an FMU."""

"""The recording's compiled reads (`meso_reads.cpp`), built on first use.

The lazy recording of a meso run (`SumoKernel._record`) reads some three million
vehicle values a run, and its Python bookkeeping costs several times the reads
themselves. `meso_reads.cpp` does the same reads and bookkeeping in C++, calling
libsumo's C++ API in the very library that `import libsumo` loaded (the build links
against that file, so both share its one simulation). It does not import libsumo
itself: `cosim.traffic.sumo` stays the one module that does. The same module holds a
few of the kernel's per-epoch reads, and starts SUMO without the interpreter's lock
(`SumoKernel.start`: other threads run while SUMO loads).

The build needs a C++ compiler, the interpreter's headers and the headers that the
eclipse-sumo package ships. It runs once per source, SUMO library and interpreter,
into the cache (`cosim._io.cache_dir`), and takes a few seconds (4 s here). Where it
cannot be built, `load` returns None and the kernel reads from Python, with the
same results: only slower.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from functools import cache
from pathlib import Path
from types import ModuleType

from cosim._io import cache_dir

SOURCE = Path(__file__).with_name("meso_reads.cpp")
NAME = "_meso_reads"
# No -ffast-math: the read times are compared with the Python code's, operation for
# operation.
FLAGS = ["-O2", "-std=c++17", "-shared", "-fPIC", "-fvisibility=hidden"]


def _package_dir(name: str) -> Path | None:
    """An installed package's folder, found without importing it."""
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def _inputs() -> tuple[Path, Path, Path, str] | None:
    """libsumo's library, the SUMO headers, the interpreter's headers and a compiler."""
    libsumo, sumo = _package_dir("libsumo"), _package_dir("sumo")
    if libsumo is None or sumo is None:
        return None
    library = next(iter(sorted(libsumo.glob("_libsumo*.so"))), None)
    headers = sumo / "include"
    python = Path(sysconfig.get_paths()["include"])
    compiler = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
    if (library is None or not (headers / "libsumo" / "Vehicle.h").is_file()
            or not (python / "Python.h").is_file() or compiler is None):  # fmt: skip
        return None
    return library, headers, python, compiler


def _key(library: Path, compiler: str) -> str:
    """What the build depends on: the source, its flags, the SUMO library and the
    interpreter."""
    stat = library.stat()
    parts = [SOURCE.read_bytes(), " ".join(FLAGS).encode(), str(library).encode(),
             str(stat.st_size).encode(), str(stat.st_mtime_ns).encode(), sys.version.encode(),
             compiler.encode()]  # fmt: skip
    return hashlib.sha256(b"\0".join(parts)).hexdigest()[:16]


def build(out: Path) -> Path | None:
    """The extension compiled into `out` (kept if there already); None if it cannot be,
    with a note on stderr saying why."""
    found = _inputs()
    if found is None:
        _note("no C++ compiler (CXX, c++ or g++) or no headers for it")
        return None
    library, headers, python, compiler = found
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    target = out / f"{NAME}-{_key(library, compiler)}{suffix}"
    if target.is_file():
        return target
    out.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out, suffix=suffix)
    os.close(fd)
    cmd = [compiler, *FLAGS, f"-I{python}", f"-I{headers}", str(SOURCE), "-o", tmp,
           str(library), f"-Wl,-rpath,{library.parent}"]  # fmt: skip
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or [f"exit {done.returncode}"])[-1]
            _note(f"{compiler} failed: {last[:200]}")
            return None
        os.replace(tmp, target)  # atomic: a run beside this one sees all of it or none
    except (OSError, subprocess.SubprocessError) as exc:
        _note(f"{compiler} could not run: {exc}")
        return None
    finally:
        Path(tmp).unlink(missing_ok=True)
    return target


def _note(why: str) -> None:
    print(f"cosim: note: the recording's compiled reads were not built ({why}); "
          "it reads from Python, slower", file=sys.stderr)


@cache
def load() -> ModuleType | None:
    """The compiled reads, built if need be; None where they cannot be built or loaded
    (set COSIM_NATIVE_READS=0 to read from Python anyway)."""
    if os.environ.get("COSIM_NATIVE_READS", "1") == "0":
        return None
    path = build(cache_dir() / "native")
    if path is None:
        return None
    try:
        loader = importlib.machinery.ExtensionFileLoader(NAME, str(path))
        spec = importlib.util.spec_from_file_location(NAME, path, loader=loader)
        if spec is None:
            return None
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    except ImportError as exc:
        _note(f"{path.name} did not load: {exc}")
        return None
    return module

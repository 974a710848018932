"""Running SUMO's netconvert from the installed eclipse-sumo package."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

from cosim.errors import NetworkError

_DATA = Path(__file__).with_name("data")

# Options shared by every build: the link graph ignores internal lanes, and
# meso does not simulate them, but SUMO micro does, so they are kept.
_COMMON_OPTIONS = ["--no-warnings"]


def sumo_home() -> Path:
    """The SUMO installation shipped by the eclipse-sumo wheel."""
    try:
        import sumo  # the eclipse-sumo wheel's package: binaries and data files
    except ImportError as exc:  # pragma: no cover - dependency of the project
        raise NetworkError("eclipse-sumo is not installed: pip install eclipse-sumo") from exc
    return Path(sumo.SUMO_HOME)


def sumo_version() -> str:
    """The installed eclipse-sumo version (part of every cache key built on SUMO's output)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eclipse-sumo")
    except PackageNotFoundError:
        return str(sumo_home())


def sumo_binary(name: str) -> Path:
    """Path of a SUMO executable (netconvert, sumo, duarouter, ...)."""
    path = sumo_home() / "bin" / name
    if not path.exists():
        raise NetworkError(f"{path}: SUMO binary missing from the eclipse-sumo package")
    return path


def osm_type_files() -> list[Path]:
    """SUMO's OSM typemap, overridden by our US urban speed and lane defaults."""
    return [sumo_home() / "data" / "typemap" / "osmNetconvert.typ.xml", _DATA / "us_urban.typ.xml"]


OSM_OPTIONS = [
    "--keep-edges.by-vclass",
    "passenger",
    "--remove-edges.isolated",
    "--junctions.join",
    "--tls.guess-signals",
    "--tls.discard-simple",
    "--tls.join",
    "--ramps.guess",
    "--roundabouts.guess",
    "--geometry.remove",
    "--output.street-names",
]


def run_netconvert(args: list[str], *, input_name: str) -> None:
    """Run netconvert with `args`; a failure raises NetworkError naming `input_name`."""
    cmd = [str(sumo_binary("netconvert")), *_COMMON_OPTIONS, *args]
    env = dict(os.environ, SUMO_HOME=str(sumo_home()))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        message = first_error(proc.stderr)
        if "No edges loaded" in message or "No nodes loaded" in message:
            message = f"no drivable passenger roads (netconvert: {message})"
        else:
            message = f"netconvert failed: {message}"
        raise NetworkError(f"{input_name}: {message}")


def first_error(stderr: str) -> str:
    """The first 'Error:' of a SUMO tool's output, with the line/column it names."""
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    for i, line in enumerate(lines):
        if line.startswith("Error:"):
            message = line.removeprefix("Error:").strip()
            where = [w for w in lines[i + 1 : i + 3] if w.startswith("At line/column")]
            if where:
                message += f" (XML {where[0].removeprefix('At ').rstrip('.')})"
            return message
    return lines[-1] if lines else "no message"

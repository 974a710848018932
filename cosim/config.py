"""Configuration: one frozen dataclass per section, TOML in and out, a run id.

Defaults are the default scenario of DESIGN.md section 3. A TOML file and
``--set section.key=value`` overrides are merged over them; an unknown
section or key, a value of the wrong type or out of range is a ConfigError
naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from cosim.dispatch.registry import POLICIES
from cosim.errors import ConfigError

PROJECT_ROOT = Path(__file__).resolve().parents[1]
HOUR_17_S = 17 * 3600.0


@dataclass(frozen=True)
class NetworkConfig:
    """`path`: a network folder (with network.net.xml.gz) or a .net.xml(.gz) file."""

    path: str = "networks/annarbor"
    locations: str = ""  # locations-of-interest CSV; default: locations.csv beside the net


@dataclass(frozen=True)
class DemandConfig:
    """Trips of the demand window; a share `mod_share` of them are MoD requests."""

    source: str = "synthetic"  # or a requests file (.csv or SUMO .xml)
    trips_per_hour: float = 112_500.0  # 4% of it gives 37.5 requests per 30 s
    mod_share: float = 0.04
    seed: int = 1
    training_seed: int = 2  # the sample q is estimated from; default demand.seed + 1
    profile: str = "evening_peak"  # or "flat"
    begin_s: float = HOUR_17_S
    end_s: float = HOUR_17_S + 3600.0
    diffuse_share: float = 0.2  # trip ends drawn over all links, not a location
    reverse_share: float = 0.25  # of home-bound trips, those going the other way
    snap_max_m: float = 100.0  # lon,lat in request files must lie this close to a link
    strict: bool = False  # invalid request rows are fatal instead of skipped
    od_slice_s: float = 0.0  # q piecewise constant over slices of this length; 0 = one
    od_smoothing: float = 0.5  # additive (Laplace) smoothing of q's counts


@dataclass(frozen=True)
class TrafficConfig:
    """Background traffic in SUMO meso and how its link speeds are sampled."""

    background_scale: float = 0.16  # calibrated: see README, "Background traffic"
    warmup_s: float = 900.0  # background traffic runs this long before dispatch starts
    speed_sample_s: float = 30.0
    speed_smoothing: float = 0.5  # weight of the newest sample in the moving average
    # SUMO's --time-to-teleport for the co-simulation; 0 = never. A jam teleport can carry a
    # taxi past the end of its route: SUMO 1.28 then removes it with its customers and
    # later crashes on their reservations (docs/sumo-notes.md).
    teleport_after_s: float = 0.0
    # With teleports off, a gridlock never dissolves: a background vehicle that has been on
    # one link this long leaves the simulation instead (taxis never do); 0 = never. Longer
    # than the slowest queues that still move (taxis spent up to 580 s on one link).
    jam_clear_s: float = 600.0
    # A user's own SUMO routes or trips (.rou.xml, .trips.xml, plain or gzipped) as the
    # background instead of the synthetic one; trips are routed once and cached. With
    # them, background_scale defaults to 1 (their own volume).
    route_files: tuple[str, ...] = ()
    # The link weights SUMO's own router uses for taxis: "adapted" (SUMO's default:
    # every link's mean speed, averaged each second over 180 s) or "free_flow" (the
    # speed limits; no per-step averaging). SUMO routes all of its built-in dispatchers'
    # work, but for our policies only the route `dispatchTaxi` computes and the loop then
    # replaces, and the rare fallback when SUMO refuses the planner's route. Averaging
    # every link each second cost the default run a third of SUMO's step time, so "auto"
    # is "free_flow" for our policies and "adapted" for SUMO's (README, "Scale").
    sumo_weights: str = "auto"
    # SUMO's --routing-algorithm for that routing. "astar" answered 3,000 random route
    # queries on the default network 1.35 times as fast as "dijkstra" but may pick
    # another of two equal routes. "CH" (contraction hierarchies) took the default run
    # from 70.7 s to 60.7 s on free-flow weights, but rebuilds itself whenever weights
    # change, so it needs "free_flow"; and with it SUMO aborted after a lane was closed
    # during the run (tests/test_faults.py). "CCH" (customizable contraction
    # hierarchies) passes that test; on free-flow weights it took the default run from
    # 57.4 s with "astar" (nearly all of `dispatchTaxi` in A*) to 40.3-42.5 s (README,
    # "Scale"). "auto" is "CCH" on free-flow weights and "dijkstra", SUMO's default,
    # on adapted ones.
    routing_algorithm: str = "auto"


@dataclass(frozen=True)
class FleetConfig:
    size: int = 900
    capacity: int = 4
    speed_dev: float = 0.1  # SUMO's speedDev for the taxis (its default); 0 = all drive alike


@dataclass(frozen=True)
class DispatchConfig:
    policy: str = "dpgmm"
    epoch_s: float = 30.0
    max_wait_s: float = 120.0
    max_delay_s: float = 240.0
    reject_after_s: float = 300.0
    w_r: float = 1.0
    # "predictive" (the best of the modes a fleet could have: README, "Travel times"),
    # "dynamic", "static" (the paper's) or "oracle" (the limit): cosim.forecast
    travel_times: str = "predictive"
    # Taxis drive the planner's route through their stops (SUMO routes them otherwise, on
    # its own static travel times).
    follow_plan: bool = True
    max_vehicles_per_request: int = 30  # nearest first; 0 = no cap
    trip_budget_s: float = 0.2  # per vehicle, for growing its trips
    ilp_time_limit_s: float = 10.0  # per component
    ilp_gap: float = 1e-4  # relative MIP gap


@dataclass(frozen=True)
class PartitionConfig:
    dims: int = 18
    p: float = 2.0
    seed: int = 0
    points: int = 8000  # trip ends (origins and destinations) the mixtures are fitted on
    sweep_links: int = 1000  # links of the dims sweep (MAPE vs dims on a random subset)
    alpha: float = 1.0  # the DPGMM's concentration
    sweeps: int = 30
    # Split-merge proposals after each Gibbs sweep. The sampler made 150 before this key
    # existed (that value stays out of the run id); 50 gave regions as good in half the
    # time (docs/partition.md).
    split_merge: int = 50
    # Prior mean of a component's covariance = the trip ends' covariance / cov_shrink.
    cov_shrink: float = 20.0
    # Components with fewer trip ends than this are sampler leftovers, not regions.
    min_region_points: int = 20
    # The five keys below make the partition of docs/partition.md. Their values before it
    # ("none", false, "predictive", "kmeans", "mean") are left out of the run id, so a
    # study that sets them keeps the ids of the runs made with them.
    # "ess": each trip end's likelihood raised to n_eff / n, the trip ends' effective
    # sample size over the links they share (a coarsened posterior); "none": untempered.
    coarsening: str = "ess"
    # Draw the concentration (Gamma(1, 1) prior) and the prior scale (log-uniform) with
    # the labels; alpha and cov_shrink are then only where the chain starts.
    learn_hyper: bool = True
    # Each link's region: "predictive" (the component of highest posterior predictive)
    # or "travel_time" (the region centre it reaches soonest).
    link_rule: str = "travel_time"
    # Where the chain starts: "kmeans" (an over-clustering of 60) or "single" (one component).
    init: str = "single"
    # Each region's centre: "mean" (the region's link nearest its component's mean in the
    # MDS space) or "medoid" (its trip-end link the region's trip ends reach soonest on
    # average, by free-flow travel time).
    centre: str = "medoid"
    # Trip ends on one link: "apart", each a point of the chain on its own, as the
    # paper's (K then falls as `points` grows: 26, 22 and 13 regions at 4,000, 8,000 and
    # 16,000); "together", they move as one point, which the partition prior counts
    # once, so the components hold still as `points` grows (docs/partition.md).
    repeats: str = "apart"
    # A component whose trip ends spread wider than the whole sample (its covariance's
    # determinant at least the sample's) holds the diffuse trip ends and describes no
    # place: "drop" makes no region of it, its links going to the other regions by the
    # link rule; "keep" makes it a region, as before this key (docs/partition.md).
    background: str = "drop"


@dataclass(frozen=True)
class SimConfig:
    begin_s: float = HOUR_17_S + 900.0  # 17:15, after the background warm-up
    duration_s: float = 1800.0
    # After the request window, the run goes on without new requests until every
    # accepted request is delivered, for at most this long.
    drain_s: float = 1800.0
    seed: int = 0


@dataclass(frozen=True)
class Config:
    network: NetworkConfig = field(default_factory=NetworkConfig)
    demand: DemandConfig = field(default_factory=DemandConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)
    dispatch: DispatchConfig = field(default_factory=DispatchConfig)
    partition: PartitionConfig = field(default_factory=PartitionConfig)
    sim: SimConfig = field(default_factory=SimConfig)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The sections as plain dicts (what config.toml holds)."""
        return {f.name: dataclasses.asdict(getattr(self, f.name)) for f in _sections()}

    def hashed_dict(self) -> dict[str, dict[str, Any]]:
        """`to_dict` less the keys added later that still hold the value runs had before
        they existed: what identifies a scenario, so that earlier results (and caches)
        keep their ids."""
        data = self.to_dict()
        # "auto" is hashed as what it stands for: the same SUMO options, the same id.
        data["traffic"]["sumo_weights"], data["traffic"]["routing_algorithm"] = (
            self.sumo_routing()
        )
        for (section, key), unused in _UNHASHED_WHEN.items():
            if data[section].get(key) == unused:
                del data[section][key]
        return data

    def sumo_routing(self) -> tuple[str, str]:
        """SUMO's link weights and routing algorithm for taxis, "auto" resolved
        (the `traffic` keys' comments)."""
        weights, algorithm = self.traffic.sumo_weights, self.traffic.routing_algorithm
        if weights == "auto":
            weights = "adapted" if POLICIES[self.dispatch.policy].builtin else "free_flow"
        if algorithm == "auto":
            algorithm = "CCH" if weights == "free_flow" else "dijkstra"
        return weights, algorithm

    def run_id(self) -> str:
        """A short hash of the canonical configuration: same scenario, same id."""
        text = json.dumps(self.hashed_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def resolve(self, path: str) -> Path:
        """A path of the configuration. Paths from a file or --set were made absolute
        when loaded; a relative one (the defaults) is relative to the working folder or,
        failing that, to the project (the bundled networks)."""
        p = Path(path).expanduser()
        if p.is_absolute() or p.exists() or not (PROJECT_ROOT / p).exists():
            return p
        return PROJECT_ROOT / p


def _sections() -> list[dataclasses.Field[Any]]:
    return list(fields(Config))


# Keys holding file paths: relative values are relative to the file that set them
# (the working folder for --set), and are stored absolute so config.toml re-runs anywhere.
_PATH_KEYS = {("network", "path"), ("network", "locations"), ("demand", "source"),
              ("traffic", "route_files")}  # fmt: skip
_UNHASHED_WHEN: dict[tuple[str, str], Any] = {
    ("traffic", "route_files"): (), ("traffic", "routing_algorithm"): "dijkstra",
    ("traffic", "sumo_weights"): "adapted",
    ("partition", "coarsening"): "none", ("partition", "learn_hyper"): False,
    ("partition", "link_rule"): "predictive", ("partition", "init"): "kmeans",
    ("partition", "centre"): "mean", ("partition", "split_merge"): 150,
    ("partition", "repeats"): "apart", ("partition", "background"): "keep",
}


def earlier_values(section: str) -> dict[str, Any]:
    """The keys of `section` added later, at the values runs had before they existed."""
    return {key: value for (sec, key), value in _UNHASHED_WHEN.items() if sec == section}


def _absolute(section: str, key: str, value: Any, base: Path) -> Any:
    if (section, key) not in _PATH_KEYS:
        return value
    if (section, key) == ("traffic", "route_files"):
        if isinstance(value, str):  # from --set: comma-separated
            value = [v.strip() for v in value.split(",") if v.strip()]
        if isinstance(value, list):
            return [_absolute_path(v, base) if isinstance(v, str) and v else v for v in value]
        return value
    if not isinstance(value, str) or not value:
        return value
    if (section, key) == ("demand", "source") and value == "synthetic":
        return value
    return _absolute_path(value, base)


def _absolute_path(value: str, base: Path) -> str:
    p = Path(value).expanduser()
    if p.is_absolute():
        return str(p)
    here = base / p
    # A bundled path such as networks/annarbor stays relative when it is not here.
    return str(here.resolve()) if here.exists() or not (PROJECT_ROOT / p).exists() else value


_CHOICES = {
    ("demand", "profile"): ("evening_peak", "flat"),
    ("dispatch", "travel_times"): ("dynamic", "static", "predictive", "oracle"),
    ("dispatch", "policy"): tuple(POLICIES),
    ("traffic", "routing_algorithm"): ("auto", "dijkstra", "astar", "CH", "CCH"),
    ("traffic", "sumo_weights"): ("auto", "adapted", "free_flow"),
    ("partition", "coarsening"): ("none", "ess"),
    ("partition", "link_rule"): ("predictive", "travel_time"),
    ("partition", "init"): ("kmeans", "single"),
    ("partition", "centre"): ("mean", "medoid"),
    ("partition", "repeats"): ("together", "apart"),
    ("partition", "background"): ("drop", "keep"),
}
_POSITIVE = {
    ("demand", "trips_per_hour"), ("demand", "snap_max_m"), ("traffic", "speed_sample_s"),
    ("fleet", "size"), ("fleet", "capacity"), ("dispatch", "epoch_s"), ("dispatch", "max_wait_s"),
    ("dispatch", "max_delay_s"), ("dispatch", "reject_after_s"), ("partition", "dims"),
    ("sim", "duration_s"), ("partition", "points"), ("partition", "sweep_links"),
    ("partition", "alpha"), ("partition", "sweeps"), ("partition", "p"),
    ("partition", "cov_shrink"), ("partition", "min_region_points"),
    ("partition", "split_merge"), ("dispatch", "trip_budget_s"), ("dispatch", "ilp_time_limit_s"),
}  # fmt: skip
_NON_NEGATIVE = {
    ("traffic", "background_scale"), ("traffic", "warmup_s"), ("traffic", "teleport_after_s"),
    ("traffic", "jam_clear_s"), ("dispatch", "w_r"), ("sim", "drain_s"), ("fleet", "speed_dev"),
    ("dispatch", "max_vehicles_per_request"), ("dispatch", "ilp_gap"),
    ("demand", "od_slice_s"), ("demand", "od_smoothing"), ("demand", "begin_s"), ("sim", "begin_s"),
    ("demand", "seed"), ("demand", "training_seed"), ("partition", "seed"), ("sim", "seed"),
}  # fmt: skip
_FRACTIONS = {("demand", "mod_share"), ("demand", "diffuse_share"), ("demand", "reverse_share")}
_POSITIVE_FRACTIONS = {("traffic", "speed_smoothing")}  # in (0, 1]
_REQUIRED_PATHS = {("network", "path"), ("demand", "source")}  # "" would mean the working folder
MAX_CAPACITY = 5


def load_config(
    path: str | Path | None = None, overrides: list[str] | None = None, *,
    settings: Mapping[str, Any] | None = None, settings_from: str | Path = "--set",
) -> Config:  # fmt: skip
    """Defaults, then the TOML file `path`, then `settings` (``"section.key"`` to a
    value, as read from the file `settings_from`, which names them in errors and
    anchors their relative paths), then ``section.key=value`` overrides."""
    raw: dict[str, dict[str, tuple[Any, str]]] = {}  # section -> key -> (value, where from)
    if path is not None:
        try:
            with open(path, "rb") as stream:
                data = stream.read()
            if not data.strip():
                # A configuration file that says nothing is a cut-off write or the wrong
                # file, not a request for the defaults (run without -c for those).
                raise ConfigError(f"{path}: empty file (no settings; omit -c for the defaults)")
            if b"\x00" in data:
                raise ConfigError(f"{path}: not a TOML text file (it holds NUL bytes)")
            loaded = tomllib.loads(data.decode("utf-8"))
        except FileNotFoundError as exc:
            raise ConfigError(f"{path}: no such file") from exc
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read ({exc.strerror})") from exc
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: not valid TOML ({' '.join(str(exc).split())})") from exc
        base = Path(path).parent
        for section, values in loaded.items():
            if not isinstance(values, dict):
                raise ConfigError(f"{path}: '{section}' must be a [section] of keys")
            for k, v in values.items():
                raw.setdefault(section, {})[k] = (_absolute(section, k, v, base), str(path))
    if settings:
        base = Path(settings_from).parent if settings_from != "--set" else Path.cwd()
        for key, value in settings.items():
            section, dot, name = key.partition(".")
            if not dot or not name:
                raise ConfigError(f"{settings_from}: '{key}': expected a SECTION.KEY name")
            raw.setdefault(section, {})[name] = (_absolute(section, name, value, base),
                                                 str(settings_from))  # fmt: skip
    for item in overrides or []:
        key, sep, text = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not name:
            raise ConfigError(f"--set {item}: expected SECTION.KEY=VALUE")
        value = _absolute(section, name, _parse_value(text.strip()), Path.cwd())
        raw.setdefault(section, {})[name] = (value, "--set")
    return _build(raw, origin=str(path) if path else "--set")


def _parse_value(text: str) -> Any:
    """A TOML literal where the text is one (3, 0.5, true, "x"), else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _build(raw: dict[str, dict[str, tuple[Any, str]]], *, origin: str) -> Config:
    known = {f.name: f for f in _sections()}
    sections: dict[str, Any] = {}
    for name, values in raw.items():
        if name not in known:
            where = next(iter(values.values()))[1] if values else origin
            raise ConfigError(f"{where}: unknown section '{name}' (known: {', '.join(known)})")
        cls = getattr(Config(), name)
        kinds = {f.name: type(getattr(cls, f.name)) for f in fields(cls)}
        typed = {}
        for key, (value, where) in values.items():
            if key not in kinds:
                raise ConfigError(f"{where}: unknown key {name}.{key}")
            typed[key] = _coerce(value, kinds[key], f"{where}: {name}.{key}")
            _check_range(name, key, typed[key], where)
        sections[name] = dataclasses.replace(cls, **typed)
    traffic = raw.get("traffic", {})
    if "route_files" in traffic and sections["traffic"].route_files \
            and "background_scale" not in traffic:  # fmt: skip
        sections["traffic"] = dataclasses.replace(sections["traffic"], background_scale=1.0)
    demand = raw.get("demand", {})
    if "seed" in demand and "training_seed" not in demand:
        # The training sample is another draw of the same demand: by default the seed
        # after the simulated one, so a sweep over demand seeds never meets it.
        sections["demand"] = dataclasses.replace(
            sections["demand"], training_seed=sections["demand"].seed + 1
        )
    config = Config(**sections)
    _check_consistency(config, origin)
    return config


def _coerce(value: Any, kind: type, where: str) -> Any:
    if kind is tuple:  # a list of file names (`_absolute` split a --set one at its commas)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{where} must be a list of file names, not {value!r}")
        return tuple(v.strip() for v in value if v.strip())
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where} must be true or false, not {value!r}")
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, not {value!r}")
        try:
            if not math.isfinite(value) or abs(value) > 1e15:
                raise ConfigError(
                    f"{where} must be a finite number of sensible size, not {value!r}"
                )
        except OverflowError:
            raise ConfigError(f"{where} is too large") from None
        if kind is int and not float(value).is_integer():
            raise ConfigError(f"{where} must be a whole number, not {value!r}")
        return kind(value)
    if not isinstance(value, str):
        raise ConfigError(f"{where} must be a string, not {value!r}")
    return value


def _check_range(section: str, key: str, value: Any, origin: str) -> None:
    where = f"{origin}: {section}.{key}"
    if (section, key) in _CHOICES and value not in _CHOICES[section, key]:
        raise ConfigError(
            f"{where} must be one of {', '.join(_CHOICES[section, key])}, not {value!r}"
        )
    if (section, key) in _REQUIRED_PATHS and not value.strip():
        raise ConfigError(f"{where} must not be empty")
    if (section, key) in _POSITIVE and not value > 0:
        raise ConfigError(f"{where} must be positive, not {value!r}")
    if (section, key) in _NON_NEGATIVE and value < 0:
        raise ConfigError(f"{where} must not be negative, not {value!r}")
    if (section, key) in _FRACTIONS and not 0 <= value <= 1:
        raise ConfigError(f"{where} must be between 0 and 1, not {value!r}")
    if (section, key) in _POSITIVE_FRACTIONS and not 0 < value <= 1:
        raise ConfigError(f"{where} must be above 0 and at most 1, not {value!r}")
    if (section, key) == ("fleet", "capacity") and value > MAX_CAPACITY:
        # The routing DP's states are bit masks over at most 16 stops: a full vehicle's
        # dropoffs plus a pickup and a dropoff for each seat must fit.
        raise ConfigError(f"{where} must be at most {MAX_CAPACITY}, not {value!r}")


def _check_consistency(config: Config, origin: str) -> None:
    d, sim, disp = config.demand, config.sim, config.dispatch
    if d.end_s <= d.begin_s:
        raise ConfigError(f"{origin}: demand.end_s must be after demand.begin_s")
    if d.mod_share == 0:
        raise ConfigError(f"{origin}: demand.mod_share must be positive")
    if config.sumo_routing() == ("adapted", "CH"):
        raise ConfigError(
            f"{origin}: traffic.routing_algorithm = CH needs traffic.sumo_weights = "
            "free_flow: CH rebuilds its hierarchy every time adapted weights change"
        )
    if d.training_seed == d.seed and disp.policy == "dpgmm":
        raise ConfigError(
            f"{origin}: demand.training_seed must differ from demand.seed ({d.seed}): "
            "dpgmm knows the demand's distribution, not its draw"
        )
    # The run dispatches at the end of every epoch but the last, so a horizon of one
    # epoch or less would never dispatch a request.
    if not sim.duration_s > disp.epoch_s:
        raise ConfigError(
            f"{origin}: sim.duration_s ({sim.duration_s:g}) must be longer than one "
            f"dispatch.epoch_s ({disp.epoch_s:g}), or no epoch is ever dispatched"
        )
    if sim.begin_s < config.traffic.warmup_s:
        raise ConfigError(
            f"{origin}: sim.begin_s ({sim.begin_s:g}) must be at least traffic.warmup_s "
            f"({config.traffic.warmup_s:g}): SUMO cannot start the warm-up before time 0"
        )
    sim_end = sim.begin_s + sim.duration_s
    if sim.begin_s >= d.end_s or sim_end <= d.begin_s:
        raise ConfigError(
            f"{origin}: the simulated window [sim.begin_s, + sim.duration_s) = "
            f"[{sim.begin_s:g}, {sim_end:g}) misses the demand window [demand.begin_s, "
            f"demand.end_s) = [{d.begin_s:g}, {d.end_s:g}): no request would be simulated"
        )


def dumps(config: Config) -> str:
    """The configuration as TOML that `load_config` reads back to an equal Config."""
    lines = []
    for section, values in config.to_dict().items():
        lines.append(f"[{section}]")
        for key, value in values.items():
            lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(value, ensure_ascii=False)  # a JSON string is a valid TOML basic string


def check_route_files(route_files: Sequence[str | Path]) -> None:
    """A ConfigError naming the first of `route_files` that is not a file."""
    for name in route_files:
        if not Path(name).is_file():
            raise ConfigError(f"traffic.route_files: {name}: no such file")

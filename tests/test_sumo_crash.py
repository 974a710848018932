"""The call sequences that crashed SUMO 1.28 inside our process, reproduced with the real
SUMO, and the ones the loop uses instead (docs/sumo-notes.md).

Each scenario runs in a fresh interpreter: a SUMO crash kills the process that hosts
libsumo, and it must not be this one.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.network.netconvert import sumo_binary

# The start of a scenario: a kernel on NET with taxis of capacity 4 (argv: NET ADD MODE).
KERNEL = r"""
import sys
import libsumo as ls
from cosim.traffic.sumo import SumoKernel, taxi_options, taxi_type_xml

net, add, mode = sys.argv[1:4]
open(add, "w").write(taxi_type_xml(4))
k = SumoKernel(net, [], extra_options=[*taxi_options("traci", period_s=30.0),
                                       "--additional-files", add])
k.start()
watch, riding = set(), {}


# p0 and p1 (person, origin, destination) ask for a taxi at 3 s; at 5 s taxi0 is sent to
# pick up both, then set both down. Returns the reservation of each person.
def dispatch_both(rides):
    for p, o, d in rides:
        ls.person.add(p, o, pos=0.0, depart=3)
        ls.person.appendDrivingStage(p, d, lines="taxi")
        watch.add(p)
    k.advance(5, watch, riding)
    k.new_reservations()
    res = k.reservation_of
    assert k.dispatch("taxi0", [res["p0"], res["p1"], res["p0"], res["p1"]]) is None
    return res
"""

# A taxi carries p0 and holds p1 (dispatched, not picked up); then it leaves SUMO.
SCENARIO = KERNEL + r"""
k.add_taxi("taxi0", "A0A1")
k.add_taxi("taxi1", "C0C1")
k.advance(2, watch, riding)
res = dispatch_both((("p0", "A1A2", "B2B1"), ("p1", "B1B2", "C1C0")))
while "p0" not in riding:
    k.advance(ls.simulation.getTime() + 1, watch, riding)
ls.vehicle.remove("taxi0")  # as a jam teleport past its route's end, or a missed stop, did
k.advance(ls.simulation.getTime() + 1, watch, riding)
assert k.vanished() == ["taxi0"] and "taxi0" not in k.fleet
print("taxi gone", flush=True)
if mode == "list_all":  # what the loop did before: every reservation, every epoch
    ls.person.getTaxiReservations(0)
elif mode == "remove_orphan":  # and a customer it gave up on left SUMO
    k.remove_person("p1")
    k.advance(ls.simulation.getTime() + 5, watch, riding)
elif mode == "ours":  # only new reservations; the orphan goes to another taxi
    assert k.new_reservations() == []
    assert k.dispatch("taxi1", [res["p1"], res["p1"]]) is None
    seen = [e.kind for e in k.advance(ls.simulation.getTime() + 600, watch, riding)]
    assert seen[:2] == ["pickup", "dropoff"], seen
    print("orphan served", flush=True)
k.close()
print("closed", flush=True)
"""


@pytest.fixture(scope="module")
def grid3(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 x 3 netgenerate grid of 300 m links (three meso segments each)."""
    net = tmp_path_factory.mktemp("grid3") / "grid3.net.xml"
    subprocess.run([str(sumo_binary("netgenerate")), "--grid", "--grid.number", "3",
                    "--grid.length", "300", "--default.speed", "13.9", "-o", str(net)],
                   check=True, capture_output=True)  # fmt: skip
    return net


def scenario(net: Path, mode: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", SCENARIO, str(net), str(net.with_suffix(".add.xml")), mode],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip


@pytest.mark.parametrize("mode", ["list_all", "remove_orphan"])
def test_sumo_dies_on_the_reservations_of_a_vanished_taxi(grid3: Path, mode: str) -> None:
    """SUMO 1.28's side of the crash: listing every reservation, or removing the
    person whose reservation the vanished taxi held, kills the process. (If a later
    SUMO survives this, the notes and the workaround can be revisited.)"""
    done = scenario(grid3, mode)
    assert "taxi gone" in done.stdout, done.stderr
    assert done.returncode == -signal.SIGSEGV or "FatalTraCIError" in done.stderr, (
        done.returncode, done.stderr[-500:])  # fmt: skip
    assert "closed" not in done.stdout


def test_what_the_loop_does_instead_survives_and_serves_the_orphan(grid3: Path) -> None:
    done = scenario(grid3, "ours")
    assert done.returncode == 0, done.stderr[-1000:]
    assert "orphan served" in done.stdout and "closed" in done.stdout


# A customer whose pickup and dropoff fall in one simulation step (links of 5 m at 40 m/s).
SAME_STEP = r"""
import sys
import libsumo as ls
from cosim.traffic.sumo import SumoKernel, taxi_options, taxi_type_xml

net, add = sys.argv[1:3]
open(add, "w").write(taxi_type_xml(4))
k = SumoKernel(net, [], extra_options=[*taxi_options("traci", period_s=30.0),
                                       "--additional-files", add])
k.start()
k.add_taxi("taxi0", "A0A1")
watch, riding = set(), {}
k.advance(2, watch, riding)
ls.person.add("p0", "A1A2", pos=0.0, depart=3)
ls.person.appendDrivingStage("p0", "A2B2", lines="taxi")
watch.add("p0")
k.advance(5, watch, riding)
k.new_reservations()
assert k.dispatch("taxi0", [k.reservation_of["p0"], k.reservation_of["p0"]]) is None
for e in k.advance(60, watch, riding):
    print(e.kind, e.t_s, e.person, e.taxi, flush=True)
k.close()
"""


def test_a_ride_within_one_step_is_a_pickup_and_a_dropoff(tmp_path: Path) -> None:
    """SUMO forgets a customer set down in the step it was picked up in: asking for its
    vehicle raised (`Person ... is not known`), which ended a 3,000-taxi city run.
    The kernel reports both events at that step, in the taxi it dispatched."""
    net = tmp_path / "tiny.net.xml"
    subprocess.run([str(sumo_binary("netgenerate")), "--grid", "--grid.number", "3",
                    "--grid.length", "5", "--default.speed", "40", "-o", str(net)],
                   check=True, capture_output=True)  # fmt: skip
    done = subprocess.run(
        [sys.executable, "-c", SAME_STEP, str(net), str(tmp_path / "taxi.add.xml")],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-1000:]
    events = [line.split() for line in done.stdout.splitlines()]
    assert [e[0] for e in events] == ["pickup", "dropoff"]
    assert events[0][1] == events[1][1], "the case needs both in one step"
    assert {e[3] for e in events} == {"taxi0"}


AFTER_ERROR = r"""
import sys
import libsumo as ls
from cosim.traffic.sumo import SumoKernel

SumoKernel.close_after_error = sys.argv[2] == "close"
try:
    with SumoKernel(sys.argv[1], []) as k:
        k.step_to(3)
        raise ValueError("an error of the loop")
except ValueError:
    pass
try:
    print("still open at", ls.simulation.getTime(), flush=True)
except Exception as exc:
    print("closed:", type(exc).__name__, flush=True)
"""


@pytest.mark.parametrize("mode", ["close", "leave"])
def test_an_error_leaves_sumo_open_where_the_child_asks(grid3: Path, mode: str) -> None:
    """SUMO's clean-up can crash and would hide the error that ended the run: the
    supervised child leaves SUMO as it is (`close_after_error`), other callers close."""
    done = subprocess.run([sys.executable, "-c", AFTER_ERROR, str(grid3), mode],
                          capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr[-1000:]
    if mode == "close":
        assert done.stdout.startswith("closed:"), done.stdout
    else:
        assert done.stdout.startswith("still open at 3.0"), done.stdout


# p0 rides to the link where p1 waits: p1's pickup at the link's start and p0's dropoff
# at its end fall on one meso segment (the links are 90 m).
ONE_SEGMENT = KERNEL + r"""
k.add_taxi("taxi0", "A0A1")
k.advance(2, watch, riding)
dispatch_both((("p0", "A1A2", "A2B2"), ("p1", "A2B2", "B2C2")))
if mode == "joined":
    assert k.join_stops("taxi0") == (None, None)
for s in ls.vehicle.getStops("taxi0"):
    print("stop", s.lane, s.startPos, s.endPos, s.actType.replace(" ", "_") or "-", flush=True)
for e in k.advance(120, watch, riding):
    print(e.kind, e.t_s, e.person, e.taxi, flush=True)
print("fleet", *sorted(k.fleet), flush=True)
k.close()
"""


@pytest.mark.parametrize(("link_m", "mode"), [(100, "sumo"), (100, "joined"), (300, "joined")])
def test_a_dropoff_behind_a_pickup_on_one_segment(tmp_path: Path, link_m: int, mode: str) -> None:
    """Meso sets down only customers whose stop is the first of its segment: SUMO's own
    stops carry p0 past its link and the taxi leaves SUMO with it at its route's end.
    With the two stops joined (`SumoKernel.join_stops`), p0 alights there and the taxi
    stays. On links of three segments the two stops are apart and stay two."""
    net = tmp_path / "grid.net.xml"
    subprocess.run([str(sumo_binary("netgenerate")), "--grid", "--grid.number", "3",
                    "--grid.length", str(link_m), "--default.speed", "13.9", "-o", str(net)],
                   check=True, capture_output=True)  # fmt: skip
    done = subprocess.run(
        [sys.executable, "-c", ONE_SEGMENT, str(net), str(tmp_path / "taxi.add.xml"), mode],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-1000:]
    lines = [line.split() for line in done.stdout.splitlines()]
    stops = [x for x in lines if x[0] == "stop" and x[4] != "-"]
    on_link = [x for x in stops if x[1] == "A2B2_0"]
    events = [(x[0], x[2]) for x in lines if x[0] in ("pickup", "dropoff", "taxi_gone")]
    fleet = next(x[1:] for x in lines if x[0] == "fleet")
    if mode == "sumo":
        assert len(on_link) == 2, stops  # the case: two stops on one segment
        assert events[-2:] == [("dropoff", "p0"), ("taxi_gone", "taxi0")], events
        assert fleet == []
        return
    if link_m == 100:  # one stop, made on entering the link: p0 alights, then p1 boards
        assert len(on_link) == 1 and float(on_link[0][2]) == 0.0, stops
        order = [("pickup", "p0"), ("dropoff", "p0"), ("pickup", "p1"), ("dropoff", "p1")]
    else:  # a stop in the link's first segment and one in its last
        assert [float(x[3]) for x in on_link] == [5.0, float(stops[-1][3])], stops
        order = [("pickup", "p0"), ("pickup", "p1"), ("dropoff", "p0"), ("dropoff", "p1")]
    assert events == order
    assert fleet == ["taxi0"]

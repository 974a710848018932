// The recording's reads of a SUMO meso run, compiled: `SumoKernel._record`'s lazy
// reads (sumo.py: `_read_roads`, `_wait_for_events` and the scheduling around them).
// What is read, and when, is exactly what the Python code reads; only the order of
// the vehicles within one step differs, and nothing downstream depends on it.
//
// The reads themselves are a small part of the Python code's time: the rest is its
// sets and dicts, whose entries the simulation step has pushed out of the caches.
// Here each vehicle and each segment is numbered once, and its state sits in one
// array entry; a read whose segment is the one seen last costs one comparison.
//
// It calls libsumo's C++ API in the libsumo Python module's own library, which the
// build links against (cosim/traffic/native.py), so it reads the simulation that
// `import libsumo` runs. One recording per process: libsumo holds one simulation.
// Beside the recording: a few per-epoch reads of the kernel's (taxis, next edges,
// whether a stop is behind a taxi), and SUMO's start without the interpreter's lock.

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <libsumo/Simulation.h>
#include <libsumo/Vehicle.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <utility>
#include <vector>

namespace {

using Str = std::string;
using Ids = std::vector<int>;

struct Vehicle {
    Str name;
    PyObject* py = nullptr;  // the name as a str: the same object every time
    Str seg;                 // the segment it was last read on, if has_seg
    int seg_id = -1;
    bool has_seg = false;
    bool polled = false;     // read every step
    bool listed = false;     // in `State::polled` (which may hold it unpolled)
    bool has_end = false;    // a taxi whose route has its last link only once
    Str route_end;
    double factor = 2.0;     // its speed factor (2 until read, as the Python code's)
    unsigned batch_mark = 0, read_mark = 0, freed_mark = 0;
};

struct Place {  // a meso segment
    Str edge;                // "" while teleporting
    long k = -1;             // its index on the edge
    PyObject* road = nullptr;  // the road a vehicle on it is on, as a str
    long road_link = -1;     // that road's link (the recorder's index), or -1
    long link = -1;          // the edge's link, or -1
    long n = 0;              // the segments of its link (1 for an internal edge)
    bool internal = false;   // on a junction
    bool has_waiting = false;
    Ids waiting;             // vehicles queued on it, when it is their last segment
    // The segments vehicles were next read on (the first few): most reads that find a
    // vehicle moved find it on one of them, named without a lookup by name.
    std::vector<std::pair<Str, int>> next;
};

constexpr size_t NEXT_KEPT = 8;

struct State {
    std::vector<Vehicle> vehicles;
    std::unordered_map<Str, int> vehicle_of;
    std::vector<Place> places;
    std::unordered_map<Str, int> place_of;
    std::unordered_map<Str, long> link_index;
    std::vector<double> fastest;       // per link, at its fastest lane (s)
    std::vector<long> n_segments;      // per link
    double step_s = 1.0;
    long step_number = 0;              // of the step last recorded
    Ids polled;                        // see Vehicle::listed
    std::unordered_map<long, Ids> due; // step number -> read from then
    Ids ids;                           // seen on another segment this step
    Ids same;                          // seen where they were this step
    unsigned mark = 0;
    long reads = 0, event_reads = 0;  // for `counts`, to measure with

    ~State() {
        for (auto& v : vehicles) Py_XDECREF(v.py);
        for (auto& p : places) Py_XDECREF(p.road);
    }
};

State* S = nullptr;

bool need_state() {
    if (S != nullptr) return true;
    PyErr_SetString(PyExc_RuntimeError, "meso_reads: reset() first");
    return false;
}

// The number of the vehicle named by the str `o` (numbered on first sight); -1 with a
// Python error set if `o` is not a str.
int vehicle(PyObject* o) {
    Py_ssize_t n = 0;
    const char* c = PyUnicode_AsUTF8AndSize(o, &n);
    if (c == nullptr) return -1;
    Str name(c, static_cast<size_t>(n));
    auto it = S->vehicle_of.find(name);
    if (it != S->vehicle_of.end()) return it->second;
    int i = static_cast<int>(S->vehicles.size());
    S->vehicles.emplace_back();
    Vehicle& v = S->vehicles.back();
    v.name = name;
    Py_INCREF(o);
    v.py = o;
    S->vehicle_of.emplace(std::move(name), i);
    return i;
}

// The vehicles named in an iterable of str; false with a Python error set on failure.
bool vehicles_in(PyObject* seq, Ids& out) {
    PyObject* it = PyObject_GetIter(seq);
    if (it == nullptr) return false;
    while (PyObject* item = PyIter_Next(it)) {
        int i = vehicle(item);
        Py_DECREF(item);
        if (i < 0) {
            Py_DECREF(it);
            return false;
        }
        out.push_back(i);
    }
    Py_DECREF(it);
    return PyErr_Occurred() == nullptr;
}

void poll(int i) {
    Vehicle& v = S->vehicles[i];
    v.polled = true;
    if (!v.listed) {
        v.listed = true;
        S->polled.push_back(i);
    }
}

// `SumoKernel._read_from`: read from the step numbered ceil(steps), the next at the
// earliest. A time that is no number of steps (where the Python code would raise) has
// the vehicle read every step instead.
void read_from(int i, double steps, long first) {
    if (!std::isfinite(steps) || std::fabs(steps) > 1e15) {
        poll(i);
        return;
    }
    long step = static_cast<long>(std::ceil(steps));
    S->due[step < first ? first : step].push_back(i);
}

void queue_on(int seg, int i) {
    Place& p = S->places[seg];
    p.has_waiting = true;
    if (std::find(p.waiting.begin(), p.waiting.end(), i) == p.waiting.end()) p.waiting.push_back(i);
}

// `SumoKernel._left_segments`: those queued on the segments these vehicles were last
// read on (they have left them), appended to `freed` once each.
void left_segments(const Ids& gone, Ids& freed) {
    for (int i : gone) {
        Vehicle& v = S->vehicles[i];
        if (!v.has_seg) continue;
        v.has_seg = false;
        v.seg.clear();
        Place& p = S->places[v.seg_id];
        if (!p.has_waiting) continue;
        p.has_waiting = false;
        for (int j : p.waiting) {
            Vehicle& w = S->vehicles[j];
            if (j != i && w.freed_mark != S->mark) {
                w.freed_mark = S->mark;
                freed.push_back(j);
            }
        }
        p.waiting.clear();
    }
}

// The segment named `seg`, numbered on first sight (`x` is a vehicle on it).
int place(const Str& seg, const Vehicle& x) {
    auto it = S->place_of.find(seg);
    if (it != S->place_of.end()) return it->second;
    Place p;
    size_t colon = seg.rfind(':');
    if (colon != Str::npos) p.edge = seg.substr(0, colon);
    if (!p.edge.empty()) p.k = std::strtol(seg.c_str() + colon + 1, nullptr, 10);
    p.internal = !p.edge.empty() && p.edge[0] == ':';
    // On an internal edge (at a junction) the road is getRoadID's: the link the
    // junction is entered from, which may have been crossed within the step.
    Str road = p.edge;
    if (p.internal) {
        try {
            road = libsumo::Vehicle::getRoadID(x.name);
        } catch (const std::exception&) {
        }
    }
    p.road = PyUnicode_FromStringAndSize(road.data(), static_cast<Py_ssize_t>(road.size()));
    if (p.road == nullptr) return -1;
    auto on = S->link_index.find(road);
    if (on != S->link_index.end()) p.road_link = on->second;
    auto link = S->link_index.find(p.edge);
    if (link != S->link_index.end()) {
        p.link = link->second;
        p.n = S->n_segments[p.link];
    } else {
        p.n = p.internal ? 1 : 0;
    }
    int id = static_cast<int>(S->places.size());
    S->places.push_back(std::move(p));
    S->place_of.emplace(seg, id);
    return id;
}

// The segment named `seg`, that vehicle `x` has just been read on.
int place_after(const Vehicle& x, const Str& seg) {
    if (!x.has_seg) return place(seg, x);
    for (const auto& kv : S->places[x.seg_id].next)
        if (kv.first == seg) return kv.second;
    int id = place(seg, x);  // may grow `places`: the one left is indexed anew below
    auto& next = S->places[x.seg_id].next;
    if (id >= 0 && next.size() < NEXT_KEPT) next.emplace_back(seg, id);
    return id;
}

// `SumoKernel._read_roads`: reads the polled vehicles and the `freed` (and those freed
// by any of them leaving its segment), each once, into `ids` and `same`.
bool read_roads(double now, Ids freed) {
    const double held_by_s = now - S->step_s;
    S->ids.clear();
    S->same.clear();
    Ids held;  // freed and still queued
    const unsigned read_mark = ++S->mark;
    // The first batch: the polled (the list compacted on the way) and the freed.
    Ids batch;
    size_t kept = 0;
    for (int i : S->polled) {
        Vehicle& v = S->vehicles[i];
        if (!v.polled) {
            v.listed = false;
            continue;
        }
        S->polled[kept++] = i;
        v.batch_mark = read_mark;
        batch.push_back(i);
    }
    S->polled.resize(kept);
    for (int i : freed) {
        if (S->vehicles[i].batch_mark != read_mark) {
            S->vehicles[i].batch_mark = read_mark;
            batch.push_back(i);
        }
    }
    Str seg;
    while (!batch.empty()) {
        Ids gone, left;
        std::vector<std::pair<int, int>> changed;  // vehicle, place
        std::vector<Str> changed_seg;
        const unsigned freed_round = ++S->mark;
        for (int i : freed) S->vehicles[i].freed_mark = freed_round;  // freed this round
        for (int i : batch) {
            Vehicle& v = S->vehicles[i];
            v.read_mark = read_mark;
            if (v.freed_mark == freed_round && !v.polled) {
                try {
                    ++S->event_reads;
                    if (libsumo::Vehicle::getLastActionTime(v.name) <= held_by_s) {
                        held.push_back(i);
                        continue;
                    }
                } catch (const std::exception&) {  // removed: the segment read says so
                }
            }
            try {
                ++S->reads;
                seg = libsumo::Vehicle::getSegmentID(v.name);
            } catch (const std::exception&) {  // removed from the simulation
                gone.push_back(i);
                continue;
            }
            if (v.has_seg && v.seg == seg) {
                S->same.push_back(i);
                continue;
            }
            int at = place_after(v, seg);
            if (at < 0) return false;
            if (v.has_seg && S->places[v.seg_id].has_waiting) left.push_back(i);
            S->ids.push_back(i);
            changed.emplace_back(i, at);
            changed_seg.push_back(seg);
        }
        for (int i : gone) S->vehicles[i].polled = false;
        ++S->mark;  // a new freed set
        freed.clear();
        left_segments(gone, freed);
        left_segments(left, freed);
        for (size_t c = 0; c < changed.size(); ++c) {
            Vehicle& v = S->vehicles[changed[c].first];
            v.seg = std::move(changed_seg[c]);
            v.seg_id = changed[c].second;
            v.has_seg = true;
        }
        batch.clear();
        for (int i : freed)
            if (S->vehicles[i].read_mark != read_mark) batch.push_back(i);
    }
    // Queued again only now: one leaving its segment later this step frees it no more.
    for (int i : held)
        if (S->vehicles[i].has_seg) queue_on(S->vehicles[i].seg_id, i);
    return true;
}

// `SumoKernel._wait_for_events` on `same`.
void wait_for_events(double now) {
    const double began_s = now - S->step_s;
    const long first = S->step_number + 1;
    for (int i : S->same) {
        Vehicle& v = S->vehicles[i];
        double then_s;
        try {
            ++S->event_reads;
            then_s = libsumo::Vehicle::getLastActionTime(v.name);
        } catch (const std::exception&) {
            poll(i);
            continue;
        }
        if (then_s > began_s) {  // its next event is still to come
            v.polled = false;
            read_from(i, then_s / S->step_s + 1.0 - 1e-6, first);
            continue;
        }
        if (!v.has_seg) {
            poll(i);
            continue;
        }
        const Place& p = S->places[v.seg_id];
        const long after = p.n - 1 - p.k;
        if (after == 0) {
            v.polled = false;
            queue_on(v.seg_id, i);
        } else if (after > 0 && p.link >= 0) {
            v.polled = false;
            const double leave_s = began_s + static_cast<double>(after) * S->fastest[p.link]
                                   / static_cast<double>(p.n) / v.factor;
            read_from(i, leave_s / S->step_s - 1e-6, first);
        } else {  // not a segment we can count from: read it every step
            poll(i);
        }
    }
}

// ---------------------------------------------------------------- the module's calls

PyObject* reset(PyObject*, PyObject* args) {
    PyObject *index, *fastest, *segments;
    double step_s;
    long step_number;
    if (!PyArg_ParseTuple(args, "O!OOdl", &PyDict_Type, &index, &fastest, &segments, &step_s,
                          &step_number))
        return nullptr;
    auto fresh = new State();
    fresh->step_s = step_s;
    fresh->step_number = step_number;
    PyObject *key, *value;
    Py_ssize_t pos = 0;
    while (PyDict_Next(index, &pos, &key, &value)) {
        Py_ssize_t n = 0;
        const char* c = PyUnicode_AsUTF8AndSize(key, &n);
        if (c == nullptr) {
            delete fresh;
            return nullptr;
        }
        fresh->link_index[Str(c, static_cast<size_t>(n))] = PyLong_AsLong(value);
    }
    for (auto [seq, into] : {std::pair{fastest, 0}, std::pair{segments, 1}}) {
        PyObject* fast = PySequence_Fast(seq, "reset: a sequence of numbers");
        if (fast == nullptr) {
            delete fresh;
            return nullptr;
        }
        for (Py_ssize_t i = 0; i < PySequence_Fast_GET_SIZE(fast); ++i) {
            PyObject* item = PySequence_Fast_GET_ITEM(fast, i);
            if (into == 0) fresh->fastest.push_back(PyFloat_AsDouble(item));
            else fresh->n_segments.push_back(PyLong_AsLong(item));
        }
        Py_DECREF(fast);
    }
    long links = static_cast<long>(std::min(fresh->fastest.size(), fresh->n_segments.size()));
    for (auto& kv : fresh->link_index) {
        if (kv.second < 0 || kv.second >= links) {
            PyErr_Format(PyExc_ValueError, "reset: link %s has no time", kv.first.c_str());
            break;
        }
    }
    if (PyErr_Occurred()) {
        delete fresh;
        return nullptr;
    }
    delete S;
    S = fresh;
    Py_RETURN_NONE;
}

PyObject* departed(PyObject*, PyObject* args) {
    PyObject *names, *ends;
    if (!PyArg_ParseTuple(args, "OO!", &names, &PyDict_Type, &ends) || !need_state())
        return nullptr;
    Ids list;
    if (!vehicles_in(names, list)) return nullptr;
    for (int i : list) {
        Vehicle& v = S->vehicles[i];
        PyObject* once = PyDict_GetItemWithError(ends, v.py);
        if (once != nullptr) {
            const char* c = PyUnicode_AsUTF8(once);
            if (c == nullptr) return nullptr;
            v.route_end = c;
            v.has_end = true;
        } else if (PyErr_Occurred()) {
            return nullptr;
        }
        poll(i);
        try {
            v.factor = libsumo::Vehicle::getSpeedFactor(v.name);
        } catch (const std::exception&) {  // gone again: its factor is never asked
        }
    }
    Py_RETURN_NONE;
}

PyObject* step(PyObject*, PyObject* args) {
    double now;
    PyObject *ending, *starting, *arrived, *current;
    if (!PyArg_ParseTuple(args, "dOOOO!", &now, &ending, &starting, &arrived, &PyDict_Type,
                          &current) || !need_state())
        return nullptr;
    Ids list;
    if (!vehicles_in(ending, list)) return nullptr;
    for (int i : list) poll(i);  // a teleport jumps links
    const long number = static_cast<long>(std::nearbyint(now / S->step_s));
    for (long k = S->step_number + 1; k <= number; ++k) {
        auto it = S->due.find(k);
        if (it == S->due.end()) continue;
        for (int i : it->second) poll(i);
        S->due.erase(it);
    }
    S->step_number = number;
    list.clear();
    if (!vehicles_in(starting, list)) return nullptr;
    Ids freed;
    ++S->mark;
    left_segments(list, freed);
    list.clear();
    if (!vehicles_in(arrived, list)) return nullptr;
    for (int i : list) {
        Vehicle& v = S->vehicles[i];
        v.polled = false;
        v.factor = 2.0;
        v.has_end = false;
        v.route_end.clear();
    }
    left_segments(list, freed);
    for (int i : list) S->vehicles[i].freed_mark = 0;
    const unsigned mark = S->mark;
    Ids still;
    for (int i : freed)
        if (S->vehicles[i].freed_mark == mark) still.push_back(i);  // not arrived
    if (!read_roads(now, std::move(still))) return nullptr;
    // Only those the recorder would not pass over: on a link, and on another than the
    // one `current` has them on (a move within a link, or onto a junction, is not
    // the recorder's). `settle` still sees them all.
    PyObject* ids = PyList_New(0);
    PyObject* roads = PyList_New(0);
    if (ids == nullptr || roads == nullptr) {
        Py_XDECREF(ids);
        Py_XDECREF(roads);
        return nullptr;
    }
    for (int i : S->ids) {
        const Vehicle& v = S->vehicles[i];
        const Place& p = S->places[v.seg_id];
        if (p.road_link < 0) continue;
        PyObject* state = PyDict_GetItemWithError(current, v.py);
        if (state != nullptr && PyTuple_Check(state) && PyTuple_GET_SIZE(state) > 0) {
            long link = PyLong_AsLong(PyTuple_GET_ITEM(state, 0));
            if (link == p.road_link) continue;
        }
        if (PyErr_Occurred() || PyList_Append(ids, v.py) < 0 || PyList_Append(roads, p.road) < 0) {
            Py_DECREF(ids);
            Py_DECREF(roads);
            return nullptr;
        }
    }
    return Py_BuildValue("(NN)", ids, roads);
}

PyObject* settle(PyObject*, PyObject* args) {
    double now;
    PyObject *moved, *current;
    if (!PyArg_ParseTuple(args, "dOO!", &now, &moved, &PyDict_Type, &current) || !need_state())
        return nullptr;
    const double began_s = now - S->step_s;
    const long first = S->step_number + 1;
    PyObject* fast = PySequence_Fast(moved, "settle: a list of (vehicle, road)");
    if (fast == nullptr) return nullptr;
    const unsigned seen = ++S->mark;
    size_t next = 0;  // `moved` is in the order of `ids`, and holds the same str objects
    for (Py_ssize_t m = 0; m < PySequence_Fast_GET_SIZE(fast); ++m) {
        PyObject* pair = PySequence_Fast_GET_ITEM(fast, m);
        if (!PyTuple_Check(pair) || PyTuple_GET_SIZE(pair) != 2) {
            Py_DECREF(fast);
            PyErr_SetString(PyExc_TypeError, "settle: a list of (vehicle, road)");
            return nullptr;
        }
        PyObject* name = PyTuple_GET_ITEM(pair, 0);
        while (next < S->ids.size() && S->vehicles[S->ids[next]].py != name) ++next;
        int i = next < S->ids.size() ? S->ids[next] : vehicle(name);
        const char* road = i < 0 ? nullptr : PyUnicode_AsUTF8(PyTuple_GET_ITEM(pair, 1));
        if (road == nullptr) {
            Py_DECREF(fast);
            return nullptr;
        }
        Vehicle& v = S->vehicles[i];
        v.freed_mark = seen;
        PyObject* state = PyDict_GetItemWithError(current, name);
        if (state == nullptr) {  // arrived this step
            if (PyErr_Occurred()) {
                Py_DECREF(fast);
                return nullptr;
            }
            continue;
        }
        if (v.has_end && v.route_end == road) {
            v.polled = false;  // parked for good, until `rerouted`
            continue;
        }
        // A vehicle seen on a new link entered it after the last step at the earliest.
        int from_link = PyObject_IsTrue(PyTuple_GetItem(state, 2));
        long link = PyLong_AsLong(PyTuple_GetItem(state, 0));
        if (from_link < 0 || PyErr_Occurred()) {
            Py_DECREF(fast);
            return nullptr;
        }
        if (from_link) {
            if (link < 0 || link >= static_cast<long>(S->fastest.size())) {
                Py_DECREF(fast);
                PyErr_Format(PyExc_ValueError, "settle: link %ld has no time", link);
                return nullptr;
            }
            v.polled = false;
            read_from(i, (began_s + S->fastest[link] / v.factor) / S->step_s - 1e-6, first);
        }
    }
    Py_DECREF(fast);
    for (int i : S->ids) {
        Vehicle& v = S->vehicles[i];
        if (v.freed_mark == seen) continue;
        // Just onto a junction's internal edge: most are on their next link by the
        // next step, so it is read again then, its event time unasked.
        if (S->places[v.seg_id].internal) poll(i);
        else S->same.push_back(i);
    }
    wait_for_events(now);
    Py_RETURN_NONE;
}

PyObject* rerouted(PyObject*, PyObject* args) {
    PyObject* name;
    const char* once;
    if (!PyArg_ParseTuple(args, "Us", &name, &once) || !need_state()) return nullptr;
    int i = vehicle(name);
    if (i < 0) return nullptr;
    poll(i);
    S->vehicles[i].route_end = once;
    S->vehicles[i].has_end = true;
    Py_RETURN_NONE;
}

PyObject* removed(PyObject*, PyObject* args) {
    PyObject* name;
    if (!PyArg_ParseTuple(args, "U", &name) || !need_state()) return nullptr;
    int i = vehicle(name);
    if (i < 0) return nullptr;
    Ids freed;
    ++S->mark;
    left_segments({i}, freed);
    for (int j : freed) poll(j);  // those queued behind it move on
    Py_RETURN_NONE;
}

PyObject* counts(PyObject*, PyObject*) {
    if (!need_state()) return nullptr;
    long polled = 0;
    for (const auto& v : S->vehicles) polled += v.polled;
    return Py_BuildValue("{s:l,s:l,s:l}", "segment_reads", S->reads, "event_reads",
                         S->event_reads, "polled", polled);
}

// ------------------------------------------------------------------ starting SUMO

// `libsumo.start(cmd)`, without holding the interpreter's lock while SUMO loads its
// network and first routes: the interpreter's other threads run on meanwhile. SUMO's
// errors are raised as `error` (libsumo.TraCIException, as libsumo raises them).
PyObject* start(PyObject*, PyObject* args) {
    PyObject *cmd, *error;
    if (!PyArg_ParseTuple(args, "OO", &cmd, &error)) return nullptr;
    PyObject* fast = PySequence_Fast(cmd, "start: a list of str");
    if (fast == nullptr) return nullptr;
    std::vector<Str> argv;
    for (Py_ssize_t k = 0; k < PySequence_Fast_GET_SIZE(fast); ++k) {
        Py_ssize_t n = 0;
        const char* c = PyUnicode_AsUTF8AndSize(PySequence_Fast_GET_ITEM(fast, k), &n);
        if (c == nullptr) {
            Py_DECREF(fast);
            return nullptr;
        }
        argv.emplace_back(c, static_cast<size_t>(n));
    }
    Py_DECREF(fast);
    Str why;
    bool refused = false, failed = false;
    Py_BEGIN_ALLOW_THREADS
    try {
        libsumo::Simulation::start(argv);
    } catch (const libsumo::TraCIException& e) {
        refused = true;
        why = e.what();
    } catch (const std::exception& e) {
        failed = true;
        why = e.what();
    }
    Py_END_ALLOW_THREADS
    if (refused || failed) {
        PyErr_SetString(refused ? error : PyExc_RuntimeError, why.c_str());
        return nullptr;
    }
    Py_RETURN_NONE;
}

// ------------------------------------------------- per-epoch reads, with no state

PyObject* str_of(const Str& s) {
    return PyUnicode_FromStringAndSize(s.data(), static_cast<Py_ssize_t>(s.size()));
}

// `SumoKernel.taxis`' reads: (name, road, lane position, persons, odometer) of each
// named vehicle in the simulation, in the order named.
PyObject* taxis(PyObject*, PyObject* args) {
    PyObject* names;
    if (!PyArg_ParseTuple(args, "O", &names)) return nullptr;
    PyObject* fast = PySequence_Fast(names, "taxis: a sequence of names");
    if (fast == nullptr) return nullptr;
    PyObject* out = PyList_New(0);
    if (out == nullptr) {
        Py_DECREF(fast);
        return nullptr;
    }
    try {
        std::vector<Str> here = libsumo::Vehicle::getIDList();
        std::unordered_set<Str> present(here.begin(), here.end());
        Str x;
        for (Py_ssize_t i = 0; i < PySequence_Fast_GET_SIZE(fast); ++i) {
            PyObject* name = PySequence_Fast_GET_ITEM(fast, i);
            Py_ssize_t n = 0;
            const char* c = PyUnicode_AsUTF8AndSize(name, &n);
            if (c == nullptr) throw std::bad_alloc();  // the Python error stays set
            x.assign(c, static_cast<size_t>(n));
            if (!present.count(x)) continue;
            const Str road = libsumo::Vehicle::getRoadID(x);
            const double pos_m = libsumo::Vehicle::getLanePosition(x);
            const std::vector<Str> persons = libsumo::Vehicle::getPersonIDList(x);
            const double odometer_m = libsumo::Vehicle::getDistance(x);
            PyObject* riding = PyTuple_New(static_cast<Py_ssize_t>(persons.size()));
            if (riding == nullptr) throw std::bad_alloc();
            for (size_t k = 0; k < persons.size(); ++k)
                PyTuple_SET_ITEM(riding, static_cast<Py_ssize_t>(k), str_of(persons[k]));
            PyObject* row = Py_BuildValue("(ONdNd)", name, str_of(road), pos_m, riding, odometer_m);
            if (row == nullptr || PyList_Append(out, row) < 0) {
                Py_XDECREF(row);
                throw std::bad_alloc();
            }
            Py_DECREF(row);
        }
    } catch (const std::exception& e) {
        Py_DECREF(fast);
        Py_DECREF(out);
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_RuntimeError, e.what());
        return nullptr;
    }
    Py_DECREF(fast);
    return out;
}

// `SumoKernel.stop_is_behind`: whether the taxi cannot reach a stop at `pos_m` on
// `edge` on its current route (its route read here, not copied into Python). SUMO's
// refusal (a taxi gone, say) is raised as `error`, as libsumo raises it.
PyObject* stop_is_behind(PyObject*, PyObject* args) {
    const char *taxi_c, *edge_c;
    double pos_m;
    PyObject* error;
    if (!PyArg_ParseTuple(args, "ssdO", &taxi_c, &edge_c, &pos_m, &error)) return nullptr;
    const Str taxi(taxi_c), edge(edge_c);
    try {
        const std::vector<Str> route = libsumo::Vehicle::getRoute(taxi);
        const int index = libsumo::Vehicle::getRouteIndex(taxi);
        for (size_t k = index >= 0 ? static_cast<size_t>(index) + 1 : 0; k < route.size(); ++k)
            if (route[k] == edge) Py_RETURN_FALSE;
        const bool ahead_here = edge == libsumo::Vehicle::getRoadID(taxi) &&
                                pos_m > libsumo::Vehicle::getLanePosition(taxi);
        return PyBool_FromLong(!ahead_here);
    } catch (const libsumo::TraCIException& e) {
        PyErr_SetString(error, e.what());
    } catch (const std::exception& e) {
        PyErr_SetString(PyExc_RuntimeError, e.what());
    }
    return nullptr;
}

// `SumoKernel.next_edges`: each vehicle's next edge on its route ("" at its last edge,
// or if it is gone).
PyObject* next_edges(PyObject*, PyObject* args) {
    PyObject* names;
    if (!PyArg_ParseTuple(args, "O", &names)) return nullptr;
    PyObject* fast = PySequence_Fast(names, "next_edges: a sequence of names");
    if (fast == nullptr) return nullptr;
    const Py_ssize_t count = PySequence_Fast_GET_SIZE(fast);
    PyObject* out = PyList_New(count);
    if (out == nullptr) {
        Py_DECREF(fast);
        return nullptr;
    }
    for (Py_ssize_t i = 0; i < count; ++i) {
        const char* c = PyUnicode_AsUTF8(PySequence_Fast_GET_ITEM(fast, i));
        if (c == nullptr) {
            Py_DECREF(fast);
            Py_DECREF(out);
            return nullptr;
        }
        Str next;
        try {
            Str x(c);
            std::vector<Str> route = libsumo::Vehicle::getRoute(x);
            long k = libsumo::Vehicle::getRouteIndex(x);
            if (k >= 0 && k + 1 < static_cast<long>(route.size())) next = route[k + 1];
        } catch (const std::exception&) {  // gone
        }
        PyList_SET_ITEM(out, i, str_of(next));
    }
    Py_DECREF(fast);
    return out;
}

PyMethodDef methods[] = {
    {"reset", reset, METH_VARARGS,
     "reset(link_index, fastest_s, n_segments, step_s, step_number): a new recording"},
    {"departed", departed, METH_VARARGS,
     "departed(vehicles, route_ends): read from now on; route_ends for the taxis"},
    {"step", step, METH_VARARGS,
     "step(now, ending_teleports, starting_teleports, arrived, recorder_current) -> "
     "(vehicles, roads): those on a new link"},
    {"settle", settle, METH_VARARGS,
     "settle(now, moved, recorder_current): when to read each vehicle next"},
    {"rerouted", rerouted, METH_VARARGS, "rerouted(taxi, once): read it every step again"},
    {"removed", removed, METH_VARARGS, "removed(vehicle): those queued behind it move on"},
    {"counts", counts, METH_NOARGS, "counts() -> the reads so far"},
    {"start", start, METH_VARARGS,
     "start(cmd, error): libsumo.start(cmd), the interpreter free meanwhile"},
    {"taxis", taxis, METH_VARARGS,
     "taxis(names) -> [(name, road, lane_pos, persons, odometer)] of those present"},
    {"next_edges", next_edges, METH_VARARGS, "next_edges(names) -> each one's next edge"},
    {"stop_is_behind", stop_is_behind, METH_VARARGS,
     "stop_is_behind(taxi, edge, pos_m, error) -> SumoKernel.stop_is_behind"},
    {nullptr, nullptr, 0, nullptr},
};

PyModuleDef module = {PyModuleDef_HEAD_INIT, "_meso_reads", nullptr, -1, methods,
                      nullptr, nullptr, nullptr, nullptr};

}  // namespace

PyMODINIT_FUNC PyInit__meso_reads() { return PyModule_Create(&module); }

"""The recording's compiled reads: that they build, and that the kernel reads from
Python where they cannot."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.traffic import native


def test_the_compiled_reads_build_where_a_compiler_is(tmp_path: Path) -> None:
    """With a C++ compiler, the interpreter's headers and SUMO's, the extension builds
    and loads (CI has all three: a broken source fails here, not silently slower)."""
    if native._inputs() is None:
        pytest.skip("no C++ compiler or headers here")
    built = native.build(tmp_path)
    assert built is not None and built.is_file()
    assert native.build(tmp_path) == built  # kept, not built again
    assert [p.name for p in tmp_path.iterdir()] == [built.name]  # no temporary left


def test_a_failed_build_leaves_nothing_and_reads_from_python(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    if native._inputs() is None:
        pytest.skip("no C++ compiler or headers here")
    monkeypatch.setenv("CXX", "false")
    assert native.build(tmp_path) is None
    assert list(tmp_path.iterdir()) == []
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "false failed" in err[0] and "reads from Python" in err[0]
    monkeypatch.setenv("COSIM_CACHE_DIR", str(tmp_path))
    native.load.cache_clear()
    try:
        assert native.load() is None
    finally:
        native.load.cache_clear()


def test_the_compiled_reads_can_be_turned_off(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COSIM_NATIVE_READS", "0")
    native.load.cache_clear()
    try:
        assert native.load() is None
    finally:
        native.load.cache_clear()


def test_the_module_checks_its_calls() -> None:
    """Misuse raises a Python error, not a crash."""
    module = native.load()
    if module is None:
        pytest.skip("no C++ compiler or headers here")
    with pytest.raises(ValueError, match="has no time"):
        module.reset({"a": 3}, [1.0], [1], 1.0, 0)
    with pytest.raises(TypeError):
        module.reset({"a": 0}, [1.0], [1], "one", 0)
    module.reset({"a": 0}, [1.0], [1], 1.0, 0)
    with pytest.raises(TypeError):
        module.departed([1], {})
    with pytest.raises(TypeError):
        module.settle(1.0, [("v",)], {})
    with pytest.raises(TypeError):
        module.taxis(3)
    with pytest.raises(TypeError):
        module.next_edges([None])
    with pytest.raises(TypeError):
        module.stop_is_behind(1, "e", 0.0, KeyError)

"""The callback shim's switches (no engine): GRANPIPE_NATIVE=0 keeps it off, so the run loop
falls back to chunks as the README says; a failed build leaves a marker, warns once and is
not retried by the next process."""
import pytest

from dem import callback


def test_native_switch_keeps_the_shim_off(monkeypatch):
    monkeypatch.setenv(callback.NATIVE_ENV, "0")
    assert not callback.native_enabled()
    assert callback.load_shim() is None
    assert "GRANPIPE_NATIVE=0" in callback.shim_error()
    monkeypatch.setenv(callback.NATIVE_ENV, "1")
    assert callback.native_enabled()


def test_failed_build_leaves_a_marker_warns_and_is_not_retried(tmp_path, monkeypatch, capsys):
    calls = []

    def failing_build(target, library_path):
        calls.append(target)
        raise RuntimeError("no C++ compiler (g++) on PATH")

    monkeypatch.setattr(callback, "_build", failing_build)
    target = tmp_path / "liggghts_callback_0123.so"
    with pytest.raises(RuntimeError, match="no C\\+\\+ compiler"):
        callback._build_once(target, "/usr/lib/libliggghts.so")
    marker = tmp_path / "liggghts_callback_0123.failed"
    assert marker.exists() and "no C++ compiler" in marker.read_text()
    assert "WARNING cannot build the LIGGGHTS callback shim" in capsys.readouterr().err
    with pytest.raises(RuntimeError, match="earlier build failed"):
        callback._build_once(target, "/usr/lib/libliggghts.so")
    assert len(calls) == 1

"""The callback shim's switches (no engine): the GRANPIPE_NATIVE values; a failed build
leaves a marker, warns once and is not retried by the next process."""
import pytest

from dem import callback


def test_native_switch_values(monkeypatch):
    for value, enabled in (("0", False), ("off", False), (" False ", False), ("1", True), ("yes", True)):
        monkeypatch.setenv(callback.NATIVE_ENV, value)
        assert callback.native_enabled() is enabled
    monkeypatch.delenv(callback.NATIVE_ENV)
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

"""The restricted unpickler: real scenario files load, anything naming another global is refused unexecuted."""

from __future__ import annotations

import os
import pickle
import pickletools

import numpy as np
import pytest

from navscore_ros.core.data.safe_pickle import (
    ALLOWED_GLOBALS,
    CorruptPickleError,
    UnsafePickleError,
    load_restricted,
)


class _SystemPayload:
    """Pickles to ``os.system(command)``: plain pickle.loads would run the command."""

    def __init__(self, command: str):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class _Custom:
    def __init__(self):
        self.x = 1


def test_os_system_payload_is_refused_and_not_executed(tmp_path):
    marker = tmp_path / "pwned"
    payload = pickle.dumps({"tracks": _SystemPayload(f"touch {marker}")})
    path = tmp_path / "evil.pkl"
    path.write_bytes(payload)
    with pytest.raises(UnsafePickleError) as err:
        load_restricted(path)
    msg = str(err.value)
    assert str(path) in msg and "system" in msg
    assert not marker.exists()


def test_eval_via_protocol0_global_is_refused(tmp_path):
    marker = tmp_path / "pwned0"
    src = f"open({str(marker)!r}, 'w')"
    payload = f"cbuiltins\neval\n(V{src}\ntR.".encode()
    with pytest.raises(UnsafePickleError, match="builtins.eval"):
        load_restricted(payload)
    assert not marker.exists()


def test_custom_class_and_numpy_scalar_are_refused():
    with pytest.raises(UnsafePickleError, match="_Custom"):
        load_restricted(pickle.dumps(_Custom()))
    # numpy scalars need numpy.core.multiarray.scalar, which scenario files never use
    with pytest.raises(UnsafePickleError, match="scalar"):
        load_restricted(pickle.dumps(np.float64(1.5)))


def test_numpy_arrays_and_plain_containers_load():
    data = {"a": np.arange(6, dtype=np.float64).reshape(2, 3), "b": [1, "x", (2.0, None)], "c": np.zeros(3, bool)}
    for protocol in (3, 4):  # what ScenarioNet writes (protocol 5 pickles arrays via _frombuffer: refused)
        out = load_restricted(pickle.dumps(data, protocol=protocol))
        np.testing.assert_array_equal(out["a"], data["a"])
        assert out["b"] == data["b"] and out["c"].dtype == bool


def test_real_files_use_only_allowed_globals(scenarionet_dir):
    files = sorted(scenarionet_dir.glob("*.pkl"))
    assert len(files) == 10
    allowed_names = {n for _, n in ALLOWED_GLOBALS}
    raw = files[0].read_bytes()
    strings = [arg for op, arg, _ in pickletools.genops(raw) if op.name == "SHORT_BINUNICODE"]
    # every STACK_GLOBAL name in the file is allowed
    ops = list(pickletools.genops(raw))
    named = {ops[i - 2][1] for i, (op, _, _) in enumerate(ops) if op.name == "STACK_GLOBAL"}
    assert named and named <= allowed_names and strings
    data = load_restricted(files[0])
    assert isinstance(data["tracks"]["ego"]["state"]["position"], np.ndarray)


def test_truncated_corrupt_and_empty_files_name_the_file(tmp_path, scenarionet_dir):
    raw = sorted(scenarionet_dir.glob("*.pkl"))[0].read_bytes()
    cases = {"trunc.pkl": raw[: len(raw) // 2], "garbage.pkl": b"\x80\x04this is not a pickle" * 3, "empty.pkl": b""}
    for name, blob in cases.items():
        path = tmp_path / name
        path.write_bytes(blob)
        with pytest.raises(CorruptPickleError) as err:
            load_restricted(path)
        assert str(path) in str(err.value)
    with pytest.raises(CorruptPickleError, match="truncated"):
        load_restricted(tmp_path / "trunc.pkl")

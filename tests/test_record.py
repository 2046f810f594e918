import json

import pytest

from dvs_hw.record import Recorder, read_record


def test_round_trip_with_schemas(tmp_path):
    p = tmp_path / "r.mcap"
    with Recorder(p) as r:
        for i in range(1000):
            r.write("/tick", i * 1000, {"seq": i, "t": i * 1e-3})
        r.write_frame(5, b"\xff\xd8jpeg")
    msgs = list(read_record(p))
    assert [m["seq"] for t, _, m in msgs if t == "/tick"] == list(range(1000))
    from mcap.reader import make_reader

    with p.open("rb") as f:
        summary = make_reader(f).get_summary()
    names = {s.name: json.loads(s.data) for s in summary.schemas.values()}
    assert names["dvs_hw.tick"]["properties"]["seq"] == {"type": "integer"}
    assert "foxglove.CompressedImage" in names


def test_writes_after_close_are_ignored(tmp_path):
    r = Recorder(tmp_path / "r.mcap")
    r.close()
    r.write("/tick", 0, {"seq": 0})
    r.close()
    assert list(read_record(tmp_path / "r.mcap")) == []


def test_unserialisable_message_reported_not_fatal(tmp_path):
    r = Recorder(tmp_path / "r.mcap")
    r.write("/tick", 0, {"bad": object()})
    r.write("/tick", 1, {"seq": 1})
    r.close()
    assert isinstance(r.error, TypeError) and r.dropped == 1 and r.count == 1
    assert [m for _, _, m in read_record(tmp_path / "r.mcap")] == [{"seq": 1}]
    with pytest.raises(FileNotFoundError):
        list(read_record(tmp_path / "missing.mcap"))

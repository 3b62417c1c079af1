from pipeline.schema import json_errors
from pipeline.sources.records import TextRecord


def test_round_trip_and_schema():
    rec = TextRecord("a" * 32, "drivelm", "graph_qa", 3, "Q?", "A.", "", {"category": "planning", "c_tags": []},
                     "x.json")
    d = rec.to_dict()
    assert TextRecord.from_dict(d) == rec
    assert json_errors(d, "text_record") == []


def test_schema_rejects_unknown_kind_and_bad_token():
    d = TextRecord("a" * 32, "omnidrive", "description", 0, "", "t").to_dict()
    assert json_errors({**d, "kind": "poem"}, "text_record")
    assert json_errors({**d, "sample_token": "not-a-token"}, "text_record")

"""retrieval.method against the method a bundle was described with (edgeagent/retrieval/methods.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from edgeagent.errors import RetrievalError
from edgeagent.retrieval.methods import check_method, load_descriptor


def _ref(tmp_path: Path, method: str) -> Path:
    ref = tmp_path / "REF"
    ref.mkdir()
    (ref / "reference.json").write_text(json.dumps({"images": [], "descriptor": {"method": method}}))
    return ref


def test_a_bundle_described_with_another_method_is_refused_naming_the_key_and_both_values(tmp_path):
    ref = _ref(tmp_path, "models/netvlad.onnx")
    with pytest.raises(RetrievalError) as err:
        load_descriptor(ref, "vlad")
    msg = str(err.value)
    assert "retrieval.method = 'vlad'" in msg and "'models/netvlad.onnx'" in msg and str(ref / "reference.json") in msg
    assert "set retrieval.method = 'models/netvlad.onnx'" in msg and f"survey describe {ref} --method vlad" in msg


def test_the_same_model_named_two_ways_agrees(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    check_method(tmp_path, "models/a.onnx", str(tmp_path / "models" / "a.onnx"))
    check_method(tmp_path, "pointmap-encoder:./m.onnx", f"pointmap-encoder:{tmp_path / 'm.onnx'}")
    check_method(tmp_path, " vlad ", "vlad")
    with pytest.raises(RetrievalError, match="retrieval.method"):
        check_method(tmp_path, "pointmap-encoder:m.onnx", "m.onnx")


def test_without_a_configured_method_the_bundle_wins(tmp_path):
    # None (the benches, `survey` commands): no check, the recorded method is loaded; here its state is
    # missing, which is the next error, not the method's.
    ref = _ref(tmp_path, "vlad")
    with pytest.raises(RetrievalError) as err:
        load_descriptor(ref, None)
    assert "retrieval.method" not in str(err.value)


def test_doctor_reports_the_mismatch(tmp_path):
    from edgeagent.config import parse_config
    from edgeagent.doctor import _config_checks

    ref = _ref(tmp_path, "models/netvlad.onnx")
    checks = {c.what: c for c in _config_checks(parse_config(f'[site]\nreference = "{ref}"\nstate_dir = "{tmp_path}"\n'))}
    assert not checks["retrieval method"].ok and "retrieval.method = 'vlad'" in checks["retrieval method"].detail
    cfg = parse_config(f'[site]\nreference = "{ref}"\nstate_dir = "{tmp_path}"\n'
                       '[retrieval]\nmethod = "models/netvlad.onnx"\n')
    ok = {c.what: c for c in _config_checks(cfg)}["retrieval method"]
    assert ok.ok and ok.detail == "models/netvlad.onnx"

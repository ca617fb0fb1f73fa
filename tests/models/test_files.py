import pytest
import torch

from ciphernav.models.action_head import ActionHead
from ciphernav.models.fhe_student import FHEStudent
from ciphernav.models.files import (
    FORMAT_VERSION,
    ModelFileError,
    load_model,
    read_header,
    save_model,
)
from ciphernav.models.student import ConvPolicyNet, student2


def test_model_file_round_trip_keeps_weights_kind_and_arch(tmp_path):
    torch.manual_seed(0)
    net = student2(filters=8, features_dim=16, trunk_hidden=8).eval()
    info = save_model(tmp_path / "s2.pt", net, "student2", {"note": "x"})
    back, got = load_model(tmp_path / "s2.pt")
    assert isinstance(back, ConvPolicyNet) and not back.training
    assert got["kind"] == "student2" and got["meta"] == {"note": "x"}
    assert got["fingerprint"] == info["fingerprint"] and got["version"] == FORMAT_VERSION
    x = torch.rand(2, 1, 50, 150)
    assert torch.equal(net(x), back(x))


def test_half_storage_loads_as_float32_close_to_the_original(tmp_path):
    torch.manual_seed(0)
    net = student2(filters=8, features_dim=16, trunk_hidden=8).eval()
    save_model(tmp_path / "s.pt", net, "student2", half=True)
    back, info = load_model(tmp_path / "s.pt")
    assert info["dtype"] == "float16"
    assert back.action_net.weight.dtype == torch.float32
    x = torch.rand(2, 1, 50, 150)
    assert torch.allclose(net(x), back(x), atol=1e-2)


def test_every_kind_round_trips(tmp_path):
    for kind, net in (("action_head", ActionHead()), ("fhe_student", FHEStudent()),
                      ("fhe_student", FHEStudent(16, 6, 4, 64, fc2=False))):
        save_model(tmp_path / f"{kind}.pt", net, kind)
        back, info = load_model(tmp_path / f"{kind}.pt", kind=kind)
        assert info["kind"] == kind
        assert [n for n, _ in back.named_parameters()] == [n for n, _ in net.named_parameters()]


def test_wrong_kind_is_refused_with_both_kinds_named(tmp_path):
    save_model(tmp_path / "h.pt", ActionHead(), "action_head")
    with pytest.raises(ModelFileError, match="holds a action_head model, expected student1"):
        load_model(tmp_path / "h.pt", kind="student1")


def test_old_format_version_is_refused(tmp_path):
    save_model(tmp_path / "h.pt", ActionHead(), "action_head")
    payload = torch.load(tmp_path / "h.pt", weights_only=True)
    payload["version"] = 0
    torch.save(payload, tmp_path / "old.pt")
    with pytest.raises(ModelFileError, match="format version 0, this ciphernav reads version 1"):
        load_model(tmp_path / "old.pt")


def test_unknown_kind_and_foreign_files_are_refused(tmp_path):
    save_model(tmp_path / "h.pt", ActionHead(), "action_head")
    payload = torch.load(tmp_path / "h.pt", weights_only=True)
    payload["kind"] = "student9"
    torch.save(payload, tmp_path / "k.pt")
    with pytest.raises(ModelFileError, match="unknown model kind 'student9'"):
        read_header(tmp_path / "k.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "plain.pt")
    with pytest.raises(ModelFileError, match="not a ciphernav model file"):
        load_model(tmp_path / "plain.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(ModelFileError, match="not a ciphernav model file"):
        load_model(tmp_path / "junk.pt")
    with pytest.raises(ModelFileError, match="no model file"):
        load_model(tmp_path / "missing.pt")


def test_weights_that_do_not_match_the_architecture_are_refused(tmp_path):
    save_model(tmp_path / "h.pt", ActionHead(hidden=32), "action_head")
    payload = torch.load(tmp_path / "h.pt", weights_only=True)
    payload["arch"]["hidden"] = 16
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match="do not match its stated architecture"):
        load_model(tmp_path / "bad.pt")


def test_saving_an_unknown_kind_is_refused(tmp_path):
    with pytest.raises(ModelFileError, match="unknown model kind"):
        save_model(tmp_path / "x.pt", ActionHead(), "teacher")

import os

import pytest
import torch

from pipeline.errors import DataError
from pipeline.models.checkpoint import load_checkpoint, load_model, save_checkpoint, save_model


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


def test_crafted_pickle_does_not_execute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    torch.save({"spec": _Evil()}, tmp_path / "model.pt")
    with pytest.raises(DataError, match="refused"):
        load_model(tmp_path / "model.pt")
    with pytest.raises(DataError, match="refused"):
        load_checkpoint(tmp_path / "model.pt", {})
    assert not (tmp_path / "pwned").exists()


def test_model_round_trip_and_missing_keys(tmp_path):
    blob = {"spec": {"nq": 7}, "state_dict": {"w": torch.ones(2)}, "rho_x": -1.0, "rho_c": -2.0,
            "latent_dim": 2, "robot": "panda", "joint_names": ["a"]}  # fmt: skip
    save_model(tmp_path / "model.pt", blob)
    got = load_model(tmp_path / "model.pt")
    assert got["format_version"] == 2 and torch.equal(got["state_dict"]["w"], torch.ones(2))
    save_model(tmp_path / "bad.pt", {"spec": {}})
    with pytest.raises(DataError, match="lacks"):
        load_model(tmp_path / "bad.pt")
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def test_truncated_or_changed_checkpoint_is_one_line(tmp_path):
    state = {"spec": {"f_width": 64}, "state_dict": {}, "opt_fi": {}, "opt_d": {}, "step": 1,
             "epoch": 0, "history": []}  # fmt: skip
    p = tmp_path / "checkpoint.pt"
    save_checkpoint(p, state)
    assert load_checkpoint(p, {"f_width": 64})["step"] == 1
    with pytest.raises(DataError, match=r"different networks.*f_width"):
        load_checkpoint(p, {"f_width": 128})
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(DataError, match="not a readable"):
        load_checkpoint(p, {"f_width": 64})

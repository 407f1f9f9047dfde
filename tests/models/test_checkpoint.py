import os

import pytest
import torch

from pipeline.errors import DataError
from pipeline.models.checkpoint import (
    load_checkpoint,
    load_model,
    load_run_model,
    save_checkpoint,
    save_model,
)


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
    blob = {
        "spec": {"nq": 7},
        "state_dict": {"w": torch.ones(2)},
        "rho_x": -1.0,
        "rho_c": -2.0,
        "latent_dim": 2,
        "robot": "panda",
        "joint_names": ["a"],
        "config": {},
    }
    save_model(tmp_path / "model.pt", blob)
    got = load_model(tmp_path / "model.pt")
    assert got["format_version"] == 2 and torch.equal(got["state_dict"]["w"], torch.ones(2))
    save_model(tmp_path / "bad.pt", {"spec": {}})
    with pytest.raises(DataError, match="lacks"):
        load_model(tmp_path / "bad.pt")
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def test_truncated_or_changed_checkpoint_is_one_line(tmp_path):
    state = {
        "spec": {"f_width": 64},
        "state_dict": {},
        "opt_fi": {},
        "opt_d": {},
        "step": 1,
        "epoch": 0,
        "history": [],
    }
    p = tmp_path / "checkpoint.pt"
    save_checkpoint(p, state)
    assert load_checkpoint(p, {"f_width": 64})["step"] == 1
    with pytest.raises(DataError, match=r"different networks.*f_width"):
        load_checkpoint(p, {"f_width": 128})
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(DataError, match="not a readable"):
        load_checkpoint(p, {"f_width": 64})


def _crafted(tmp_path, smoke_run, change) -> object:
    """The smoke run's model.pt with ``change(blob)`` applied, loaded."""
    from pipeline.models.api import ReachabilityModel

    blob = load_run_model(smoke_run / "run" / "model.pt")  # the parts merged in, edited there
    blob = change({k: v for k, v in blob.items() if k != "format_version"})
    d = tmp_path / "crafted"
    d.mkdir(exist_ok=True)
    save_model(d / "model.pt", blob)
    return ReachabilityModel.load(d, device="cpu", warmup=False)


@pytest.mark.parametrize(
    "change,words",
    [
        (
            lambda b: {
                **b,
                "feasibility": {
                    **b["feasibility"],
                    "spec": {**b["feasibility"]["spec"], "width": 64},
                },
            },
            "not a usable model",
        ),
        (lambda b: {**b, "rho_x": "abc"}, "not a usable model"),
        (lambda b: {k: v for k, v in b.items() if k != "config"}, "lacks config"),
        (lambda b: {**b, "spec": {**b["spec"], "f_width": 40000}}, "exceeds the limit 8192"),
        (
            lambda b: {**b, "flow": {**b["flow"], "spec": {**b["flow"]["spec"], "width": 10**6}}},
            "train.flow.width 1000000 exceeds the limit 8192",
        ),
        (
            lambda b: {
                **b,
                "state_dict": {k: v * float("nan") for k, v in b["state_dict"].items()},
            },
            r"state_dict\..* hold NaN",
        ),
    ],
)
def test_crafted_models_are_one_line(tmp_path, smoke_run, change, words):
    """Probe defects: a spec that mismatches its weights (RuntimeError), rho_x "abc", a
    missing config (KeyError on first use) and f_width=40000 (5 GB before refusing)."""
    import tracemalloc

    tracemalloc.start()
    with pytest.raises(DataError, match=words) as e:
        _crafted(tmp_path, smoke_run, change)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert "\n" not in str(e.value) and peak < 512 * 2**20  # refused before allocating


def test_a_checkpoint_with_a_text_epoch_is_one_line(smoke_data, tmp_path):
    from pipeline.stages import train
    from tests.conftest import smoke_cfg

    run = tmp_path / "run"
    train.run(smoke_cfg(smoke_data, "train.epochs=1", f"paths.run={run}"))
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    ck["epoch"] = "abc"
    torch.save(ck, run / "checkpoint.pt")
    with pytest.raises(DataError, match="not integers"):
        train.run(smoke_cfg(smoke_data, "train.epochs=3", "resume=true", f"paths.run={run}"))


def test_crafted_part_files_are_one_line(tmp_path, smoke_run):
    """A feasibility.pt or flow.pt that another robot's run wrote, or whose spec mismatches
    its weights, is refused in one line; a part file wins over model.pt's own copy."""
    import shutil

    from pipeline.models.api import ReachabilityModel
    from pipeline.models.checkpoint import PARTS, save_part

    run = tmp_path / "run"
    shutil.copytree(smoke_run / "run", run)
    part = torch.load(run / PARTS["feasibility"], weights_only=True)
    save_part(run / PARTS["feasibility"], "feasibility", part["blob"], "ur5", part["joint_names"])
    with pytest.raises(DataError, match="trained for robot 'ur5'"):
        ReachabilityModel.load(run, device="cpu", warmup=False)
    blob = part["blob"]
    bad = {**blob, "spec": {**blob["spec"], "width": blob["spec"]["width"] * 2}}
    save_part(run / PARTS["feasibility"], "feasibility", bad, part["robot"], part["joint_names"])
    with pytest.raises(DataError, match="not a usable model") as e:
        ReachabilityModel.load(run, device="cpu", warmup=False)
    assert "\n" not in str(e.value)
    save_part(run / PARTS["feasibility"], "feasibility", None, part["robot"], part["joint_names"])
    assert (
        ReachabilityModel.load(run, device="cpu", warmup=False).classifier is None
    )  # disabled: the density rule

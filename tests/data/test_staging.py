"""pipeline/data/staging.py: a stage that reads a run refuses a folder without its input
(the trained model; summary: evaluate's report) in one line, before it takes a lock there
or writes anything (a probe found evaluate leaving an ``eval.lock`` in a folder of the
user's files)."""

import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.data.staging import MODEL, require_model
from pipeline.errors import PipelineError


def _user_folder(d):
    (d / "data").mkdir(parents=True)
    (d / "notes.txt").write_text("my notes\n")
    (d / "data" / "results.csv").write_text("a,b\n1,2\n")
    return d


def _files(d) -> dict:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in d.rglob("*") if p.is_file()}


def test_require_model(tmp_path):
    with pytest.raises(PipelineError, match=rf"no {MODEL} \(train a model"):
        require_model(tmp_path)
    (tmp_path / MODEL).write_bytes(b"")
    assert require_model(tmp_path) == tmp_path


READERS = {  # command -> the input its one line names
    **dict.fromkeys(["evaluate", "grasp-demo", "reach-map", "place-base", "export"], MODEL),
    "summary": "metrics.json",
}


@pytest.mark.parametrize("command", READERS)
def test_run_readers_leave_a_folder_without_their_input_as_it_was(tmp_path, command):
    d = _user_folder(tmp_path / "mine")
    before = _files(d)
    res = CliRunner().invoke(app, [command, "--run", str(d), "profile=smoke"])
    assert res.exit_code == 2 and READERS[command] in res.output, res.output
    assert _files(d) == before and sorted(p.name for p in d.iterdir()) == ["data", "notes.txt"]

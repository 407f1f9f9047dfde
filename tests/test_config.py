from pathlib import Path

import pytest

from pipeline.compose import compose
from pipeline.config import validate
from pipeline.counts import parse_count
from pipeline.errors import ConfigError, PipelineError

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "text,value",
    [
        ("1e8", 100_000_000),
        ("100000000", 100_000_000),
        ("1_000_000", 1_000_000),
        ("2.5e6", 2_500_000),
        ("-5", -5),
        (7, 7),
        (3.0, 3),
    ],
)
def test_parse_count_accepts_integer_values(text, value):
    assert parse_count(text) == value


@pytest.mark.parametrize("text", ["1e8.5", "abc", "1.5", "", "1__0", "1e-2", "0x10", 2.5, True])
def test_parse_count_rejects_non_integers(text):
    with pytest.raises(ConfigError):
        parse_count(text)


def test_profiles_set_sizes():
    smoke, default, paper = (compose([f"profile={p}"]) for p in ("smoke", "default", "paper"))
    assert smoke.babble.n < default.babble.n < paper.babble.n == 100_000_000
    assert paper.babble.shards == 100 and paper.negatives.n == 100_000
    assert smoke.profile == "smoke" and paper.profile == "paper"


def test_explicit_option_wins_over_profile_and_override():
    cfg = compose(["profile=paper", "babble.n=5"], {"babble.n": 1234})
    assert cfg.babble.n == 1234


def test_robot_group_and_unknown_robot():
    assert compose(["robot=ur5"]).robot.ee_frame == "tool0"
    with pytest.raises(PipelineError, match="robot/foo"):
        compose(["robot=foo"])


def test_unknown_key_is_rejected_by_hydra_and_by_the_schema():
    with pytest.raises(PipelineError):
        compose(["babble.nn=3"])  # not in the struct: Hydra refuses
    base = compose([]).to_dict()
    base["babble"]["surprise"] = 1
    with pytest.raises(ConfigError, match=r"^config babble\.surprise: unknown key$"):
        validate(base)


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("babble.convex_hulls", "maybe", "not a valid bool"),
        ("babble.n", 2.5, "Integer"),
        ("babble.n", 1e8, r"write a count as 100_000_000"),
        ("babble.seed", "abc", "Integer"),
        ("ik.pos_tol", "abc", "Float"),
        ("ik.damping", float("nan"), "nan"),
        ("robot.locked_joints", {"panda_finger_joint1": float("nan")}, "finite"),
        ("train.flow.lr", float("inf"), "finite"),
        ("evaluate.refine_iters", 5, "list"),
        ("evaluate.refine_iters", [1, "x"], "Integer"),
        ("robot.locked_joints", {"panda_finger_joint1": "open"}, "Float"),
        ("grasp.object_positions", [[0.8, 0.0]], "3 numbers each"),
        ("grasp.object_positions", [[0.8, 0.0, "up"]], "3 numbers each"),
        ("babble", 5, "BabbleConfig"),
    ],
)
def test_a_value_of_the_wrong_type_is_one_line_naming_its_key(key, value, match):
    """OmegaConf checks the types against the dataclasses (structured configs)."""
    data = compose(["profile=smoke"]).to_dict()
    *path, leaf = key.split(".")
    node = data
    for k in path:
        node = node[k]
    node[leaf] = value
    with pytest.raises(ConfigError, match=match) as e:
        validate(data)
    assert "\n" not in str(e.value) and key.split(".")[0] in str(e.value).lower()


def test_a_config_is_deeply_immutable_and_typed():
    """Sequences come back as tuples (OmegaConf returns lists), numbers as their types."""
    import dataclasses

    cfg = compose(["profile=smoke", "ik.damping=1", "babble.n=100_000"])
    assert isinstance(cfg.ik.damping, float) and cfg.ik.damping == 1.0
    assert cfg.babble.n == 100_000 and isinstance(cfg.babble.n, int)
    assert isinstance(cfg.evaluate.refine_iters, tuple)
    assert all(isinstance(p, tuple) for p in cfg.grasp.object_positions)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.babble.n = 5  # type: ignore[misc]
    assert validate(cfg.to_dict()) == cfg  # a Config survives its own dict


@pytest.mark.parametrize(
    "override,match",
    [
        ("babble.shards=0", "shards"),
        ("babble.workers=0", "workers"),
        ("negatives.restarts=0", "restarts"),
        ("negatives.region.box_min=[0,0,2]", "min"),
        ("negatives.region.kind=sphere", "kind"),
    ],
)
def test_invalid_values(override, match):
    with pytest.raises(ConfigError, match=match):
        compose([override])


def test_every_default_lives_in_conf_and_nowhere_else():
    """One source of truth (issue 18): no config dataclass holds a default, so every value
    comes from conf/ (a section conf/ lacks is one line, not a silent fallback), and the
    model specs are these same dataclasses."""
    import dataclasses

    from pipeline import config as C
    from pipeline.models import specs

    classes = [
        c
        for m in (C, specs)
        for c in vars(m).values()
        if isinstance(c, type) and dataclasses.is_dataclass(c) and c.__module__ == m.__name__
    ]
    assert len(classes) >= 15
    defaults = [
        f"{c.__name__}.{f.name}"
        for c in classes
        for f in dataclasses.fields(c)
        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
    ]
    assert not defaults, defaults
    with pytest.raises(ConfigError, match=r"config ik\.damping: missing key"):
        C.validate(
            {**compose(["profile=smoke"]).to_dict(), "ik": {"pos_tol": 1e-3, "rot_tol": 1e-2}}
        )


def test_usage_errors_are_one_line(capsys):
    import pytest

    from pipeline.cli import main

    with pytest.raises(SystemExit) as e:
        main(["babble", "--shards", "abc"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and "--shards" in err and "╭" not in err


def test_absurd_counts_are_one_line_not_an_overflow():
    """Probe defects: --n 1e400 raised OverflowError; --n 1e99999999 computed 10**1e8."""
    for text in ("1e400", "1e99999999", "9" * 400):
        with pytest.raises(ConfigError, match="beyond any count"):
            parse_count(text)
    assert parse_count("1e30") == 10**30


def test_a_huge_count_in_yaml_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match=r"negatives\.n a 400-digit number exceeds the limit"):
        compose(["profile=smoke", f"negatives.n={'9' * 400}"])


def test_a_broken_config_yaml_is_one_line(tmp_path, monkeypatch):
    import shutil

    conf = tmp_path / "conf"
    shutil.copytree(ROOT / "conf", conf)
    (conf / "config.yaml").write_text((conf / "config.yaml").read_text() + "\nbad: [unclosed\n")
    monkeypatch.setenv("PIPELINE_CONF_DIR", str(conf))
    with pytest.raises(PipelineError, match="does not parse") as e:
        compose(["profile=smoke"])
    assert "\n" not in str(e.value) and str(conf / "config.yaml") in str(e.value)  # which file


def test_a_scene_set_without_its_scene_is_refused():
    with pytest.raises(ConfigError, match=r"scene_set needs evaluate\.scene"):
        compose(["evaluate.scene_set=data/x.h5"])

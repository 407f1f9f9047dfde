"""Hydra composition: ``conf/`` (or a composed ``params.yaml``) with overrides and explicit
options, resolved and validated into a typed :class:`~pipeline.config.Config`.

The CLI (:mod:`pipeline.cli`) calls :func:`compose`; so do the benchmarks and the tests.
Hydra's, OmegaConf's and YAML's errors become one-line :class:`PipelineError`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from pipeline.errors import PipelineError, io_reason


def conf_dir() -> Path:
    """``$PIPELINE_CONF_DIR``, else ``./conf`` (a project checkout, as under ``dvc repro``),
    else the ``conf/`` of the repository the package was installed from."""
    env = os.environ.get("PIPELINE_CONF_DIR")
    candidates = [Path(env)] if env else []
    candidates += [Path.cwd() / "conf", Path(__file__).resolve().parent.parent / "conf"]
    for c in candidates:
        if (c / "config.yaml").is_file():
            return c.resolve()
    raise PipelineError(
        "configuration folder conf/ not found (set PIPELINE_CONF_DIR or run from the repository)"
    )


SETS = ("box", "near", "labels")
_SET_PATH = {"box": "validation", "near": "validation_near", "labels": "labels"}


def compose_conf(overrides: list[str] | None = None):
    """``conf/config.yaml`` composed with Hydra overrides, as DVC's Hydra integration
    composes it into ``params.yaml``: an OmegaConf DictConfig, unresolved, ``sets`` kept."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from omegaconf import open_dict

    with _config_errors():
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            cfg = hydra_compose("config", overrides=list(overrides or []), return_hydra_config=True)
        choice = str(cfg.hydra.runtime.choices.get("profile", "default"))
        with open_dict(cfg):
            del cfg["hydra"]
            cfg.setdefault("profile", choice)  # a profile file names itself; else its file name
        return cfg


def load_params(path: Path, overrides: list[str] | None = None):
    """A composed config written by ``dvc exp run`` or ``pipeline params`` (``params.yaml``),
    with ``key=value`` overrides on top; says on stderr where it differs from conf/."""
    import yaml
    from omegaconf import OmegaConf

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise PipelineError(f"--params {path}: cannot read ({io_reason(e)})") from None
    except yaml.YAMLError as e:
        raise PipelineError(f"--params {path}: not YAML ({_one_line(str(e))})") from None
    if not isinstance(data, dict) or "profile" not in data:
        raise PipelineError(
            f"--params {path}: not a composed config (write one with `pipeline params`)"
        )
    with _config_errors():
        cfg = OmegaConf.create(data)
        OmegaConf.set_struct(cfg, True)  # a misspelt key is an error, as with Hydra
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides or [])))
    drift = config_drift(data, OmegaConf.to_container(compose_conf([f"profile={data['profile']}"])))
    if drift:
        shown = ", ".join(drift[:4]) + (f" and {len(drift) - 4} more" if len(drift) > 4 else "")
        print(
            f"{path}: {len(drift)} setting(s) differ from conf/ (an experiment's -S, or conf/ "
            f"edited since `pipeline params`): {shown}",
            file=sys.stderr,
        )
    return cfg


def config_drift(params: dict, conf: dict, prefix: str = "") -> list[str]:
    """``key=value (conf/: value)`` for each leaf where ``params`` differs from ``conf``."""
    out = []
    for key in sorted(set(params) | set(conf), key=str):
        a, b = params.get(key), conf.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_drift(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}={a} (conf/: {b})")
    return out


class _config_errors:  # noqa: N801 (a context manager, used like a function)
    """Hydra's, OmegaConf's and YAML's errors as one-line :class:`PipelineError`."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, et, e, tb) -> bool:
        import yaml
        from hydra.errors import HydraException
        from omegaconf.errors import OmegaConfBaseException

        if e is None or isinstance(e, PipelineError):
            return False
        if isinstance(e, HydraException | OmegaConfBaseException):
            raise PipelineError(_one_line(str(e))) from None
        if isinstance(e, yaml.YAMLError):  # a broken file under conf/
            mark = getattr(e, "problem_mark", None)
            where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
            problem = getattr(e, "problem", None) or type(e).__name__
            raise PipelineError(
                f"{_broken_yaml(conf_dir())}: does not parse{where}: {problem}"
            ) from None
        return False


def _broken_yaml(folder: Path) -> Path:
    """The first YAML file under ``folder`` that does not parse (Hydra's error names none);
    ``folder`` itself when every file parses."""
    import yaml

    for path in sorted(folder.rglob("*.yaml")):
        try:
            yaml.safe_load(path.read_text())
        except (yaml.YAMLError, OSError, UnicodeDecodeError):
            return path
    return folder


def compose(
    overrides: list[str] | None,
    explicit: dict[str, Any] | None = None,
    pose_set: str | None = None,
    params: Path | None = None,
):
    """Compose ``conf/config.yaml`` with Hydra overrides (or read ``params``, a composed
    config, with ``key=value`` overrides), then apply explicit options (``{"babble.n":
    100}``), resolve and validate. Returns a typed Config.

    ``pose_set`` (``validate-negatives --set``) merges ``sets.<name>`` over ``negatives``
    and points ``paths.validation`` at that set's path, before the explicit options."""
    from omegaconf import OmegaConf, open_dict

    from pipeline.config import validate

    cfg = compose_conf(overrides) if params is None else load_params(params, overrides)
    with _config_errors():
        with open_dict(cfg):
            cfg.setdefault("profile", "default")
            sets = cfg.pop("sets", None) or {}
            if pose_set not in (None, "box"):
                if pose_set not in sets:
                    raise PipelineError(f"--set {pose_set}: not one of {', '.join(SETS)}")
                cfg["negatives"] = OmegaConf.merge(cfg["negatives"], sets[pose_set])
                cfg["paths"]["validation"] = cfg["paths"][_SET_PATH[pose_set]]
        for key, value in (explicit or {}).items():
            if value is not None:
                OmegaConf.update(cfg, key, value, merge=False)
        data = OmegaConf.to_container(cfg, resolve=True)
    return validate(data)


def _one_line(text: str) -> str:
    """Hydra's multi-line messages as one line, without the search-path dump."""
    text = text.split("Config search path")[0]
    parts = [p.strip() for p in text.strip().splitlines() if p.strip()]
    if len(parts) > 1 and parts[1].startswith("Available options"):
        return f"{parts[0]} ({parts[1].rstrip(':').lower()}: {', '.join(parts[2:])})"
    return "; ".join(parts)


def write_params(path: Path, overrides: list[str] | None, check: bool) -> None:
    """``pipeline params``: write conf/'s composition (with ``overrides``) to ``path``; with
    ``check``, only compare it with the file (against the file's own profile unless an
    override names one) and raise :class:`PipelineError` naming what differs."""
    import yaml
    from omegaconf import OmegaConf

    from pipeline.data.jsonio import write_text

    old = yaml.safe_load(path.read_text()) if check and path.is_file() else None
    given = list(overrides or [])
    if (
        isinstance(old, dict)
        and "profile" in old
        and not any(o.startswith("profile=") for o in given)
    ):
        given.insert(0, f"profile={old['profile']}")
    data = OmegaConf.to_container(compose_conf(given), resolve=True)
    if check:
        drift = config_drift(old, data) if isinstance(old, dict) else ["(no file)"]
        if drift:
            raise PipelineError(
                f"{path}: differs from conf/: {', '.join(drift[:4])} "
                "(run `pipeline params` to recompose)"
            )
        print(f"{path}: the composition of conf/ ({data['profile']})")
        return
    write_text(path, PARAMS_HEADER + yaml.safe_dump(data, sort_keys=False))
    print(f"params: wrote {path} (profile {data['profile']}, {len(data)} sections)")


PARAMS_HEADER = """# Generated from conf/ (the settings live there): `pipeline params [overrides]`, or by
# `dvc exp run -S key=value` through DVC's Hydra integration (.dvc/config). The DAG's
# stages read this file (`pipeline --params params.yaml <stage>`); edit conf/, not this.
"""

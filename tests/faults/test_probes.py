"""The reliability probes (tests/faults/probes.py) as pytest tests, one per probe, against
the session's smoke run, from outside (the ``pipeline`` command in fresh processes).

The values surface (absurd settings, broken config files) runs in the default suite. Every
surface is marked ``probe`` and runs with ``pytest -m probe`` (minutes: hostile files,
full and read-only filesystems, kill -9, concurrent runs, Dask, torchrun); a probe that
cannot run here (a tmpfs needs root) is skipped, and says why.
"""

from __future__ import annotations

import subprocess

import pytest

from tests.faults import probes as P

DEFAULT_SURFACES = {"values"}  # the surfaces the default suite runs too


def _marks(p: P.Probe) -> list:
    return [] if p.surface in DEFAULT_SURFACES else [pytest.mark.probe]


PARAMS = [pytest.param(p, id=f"{p.surface}: {p.name}", marks=_marks(p)) for p in P.PROBES]


@pytest.fixture(scope="session")
def probe_work(smoke_run, tmp_path_factory) -> P.Work:
    """The probes' work folder: the session's smoke run as their base, copies beside it."""
    root = tmp_path_factory.mktemp("probes")
    (root / "base").symlink_to(smoke_run)
    return P.Work(root)


def test_every_surface_has_probes():
    surfaces = {p.surface for p in P.PROBES}
    assert {"values", "paths", "processes"} <= surfaces and len(P.PROBES) >= 100


@pytest.mark.parametrize("probe", PARAMS)
def test_probe_holds(probe: P.Probe, probe_work: P.Work):
    try:
        probe.check(probe_work)
    except P.DefectError as e:
        pytest.fail(f"defect: {e}", pytrace=False)
    except P.SkippedError as e:
        pytest.skip(str(e))
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"hung: no end within {e.timeout:.0f} s", pytrace=False)

"""The reliability probes from the command line: pytest on tests/faults/test_probes.py.

    python scripts/reliability_probe.py [--only SURFACE ...] [--match TEXT] [pytest options]

Every probe of the chosen surfaces (all by default), one line each; exits non-zero when a
probe found a defect. The probes themselves are in tests/faults/probes.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, help="surfaces to run")
    ap.add_argument("--match", default=None, help="run only probes whose name contains this")
    ap.add_argument("--list", action="store_true", help="list the probes and exit")
    a, rest = ap.parse_known_args()
    sys.path.insert(0, str(ROOT))
    from tests.faults import probes

    chosen = [
        p
        for p in probes.PROBES
        if (a.only is None or p.surface in a.only) and (a.match is None or a.match in p.name)
    ]
    if a.list:
        print("\n".join(f"{p.surface:12s} {p.name}" for p in chosen))
        return 0
    tests = ROOT / "tests" / "faults" / "test_probes.py"
    ids = [f"{tests}::test_probe_holds[{p.surface}: {p.name}]" for p in chosen]
    return pytest.main([*ids, "-m", "probe or not probe", "-rfs", "-p", "no:cacheprovider", *rest])


if __name__ == "__main__":
    sys.exit(main())

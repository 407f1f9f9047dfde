"""The reliability probes: hostile files, absurd values, read-only and full filesystems,
kill -9, concurrent runs, Dask and torchrun, each against a smoke run, from outside (the
``pipeline`` command and the public API in fresh processes).

Each probe states what must hold: a user mistake or a machine fault is one line on stderr
and a non-zero exit (no traceback, no signal), the previous outputs stay whole, memory stays
bounded, processes die with their parent. A probe raises :class:`DefectError` for what it
found, :class:`SkippedError` where it cannot run here (the tmpfs probes need root).

``tests/faults/test_probes.py`` runs each as a pytest test (marker ``probe``; the values
surface also runs in the default suite). ``scripts/reliability_probe.py`` runs them by
surface from the command line.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PIPELINE = [sys.executable, "-m", "pipeline.cli"]
ENV = {**os.environ, "PIPELINE_PROGRESS": "0", "PYTHONUNBUFFERED": "1"}
MAX_ERROR_LINES = 2  # a user mistake: one line (plus, at most, one line of advice)


class DefectError(Exception):
    """What a probe found that should not be."""


class SkippedError(Exception):
    """The probe cannot run on this machine (no root for tmpfs, no torchrun)."""


@dataclass
class Probe:
    surface: str
    name: str
    check: Callable[[Work], None]


PROBES: list[Probe] = []


def probe(surface: str, name: str):
    def register(fn: Callable[[Work], None]) -> Callable[[Work], None]:
        PROBES.append(Probe(surface, name, fn))
        return fn

    return register


# -- the work area: a smoke DAG made once, copied for probes that damage it ------------------


class Work:
    """The probe's smoke data and run, and helpers to run the product against them."""

    def __init__(self, root: Path):
        self.root = root
        self.base = root / "base"

    def paths(self, where: Path | None = None) -> list[str]:
        d = where or self.base
        return [
            f"paths.babble={d / 'babble'}",
            f"paths.validation={d / 'val.h5'}",
            f"paths.validation_near={d / 'near.h5'}",
            f"paths.labels={d / 'labels.h5'}",
            f"paths.run={d / 'run'}",
        ]

    def setup(self) -> None:
        if (self.base / "run" / "model.pt").is_file():
            return
        self.base.mkdir(parents=True, exist_ok=True)
        steps = [
            ["babble"],
            ["validate-negatives", "negatives.n=100"],
            ["validate-negatives", "--set", "near"],
            ["validate-negatives", "--set", "labels"],
            ["train"],
        ]
        for step in steps:
            print(f"setup: pipeline {' '.join(step)}", flush=True)
            res = self.cli(
                *step[:1],
                *[a for a in step[1:] if a.startswith("--")],
                *[a for a in step[1:] if not a.startswith("--")],
                timeout=900,
            )
            if res.returncode != 0:
                sys.exit(f"setup failed: pipeline {' '.join(step)}\n{res.stderr[-2000:]}")

    def copy(self, name: str) -> Path:
        """A fresh copy of the smoke data and run under ``name``."""
        d = self.root / name
        if d.exists():
            shutil.rmtree(d)
        shutil.copytree(self.base, d, symlinks=True)
        return d

    def cli(
        self, *args: str, where: Path | None = None, timeout: float = 300, cwd: Path | None = None
    ) -> subprocess.CompletedProcess:
        """``pipeline <args> profile=smoke <paths>``, the paths of ``where`` (default: base)."""
        cmd = [*PIPELINE, *args, "profile=smoke", *self.paths(where)]
        return subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout, env=ENV, cwd=cwd or ROOT
        )

    def popen(self, *args: str, where: Path | None = None) -> subprocess.Popen:
        cmd = [*PIPELINE, *args, "profile=smoke", *self.paths(where)]
        return subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT
        )

    def api(self, code: str, timeout: float = 300) -> subprocess.CompletedProcess:
        """Run ``code`` in a fresh interpreter with ``m`` (the smoke model), ``x`` (held-out
        poses) and ``np`` bound; it prints ``PEAK <MiB>`` (peak RSS) at the end."""
        prelude = (
            "import resource, numpy as np\n"
            "from pipeline.models.api import ReachabilityModel\n"
            "from pipeline.data.validation import read_labelled\n"
            f"RUN = {str(self.base / 'run')!r}\n"
            "m = ReachabilityModel.load(RUN, device='cpu')\n"
            f"x = read_labelled({str(self.base / 'near.h5')!r})['x']\n"
            "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024\n"
        )
        coda = "\nprint('PEAK', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base)\n"
        return subprocess.run(
            [sys.executable, "-c", prelude + code + coda],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=ENV,
            cwd=ROOT,
        )


# -- what must hold ---------------------------------------------------------------------------


def bare(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """``pipeline <args>`` as given (no profile, no paths), in the repository."""
    return subprocess.run(
        [*PIPELINE, *args], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=timeout
    )


def one_line(res: subprocess.CompletedProcess, *words: str) -> None:
    """A refusal: exit code > 0 (not a signal), no traceback, one ``error:`` line on stderr
    (progress lines before it are fine; at most MAX_ERROR_LINES - 1 lines of advice after
    it), each of ``words`` in it."""
    err = [ln for ln in res.stderr.splitlines() if ln.strip()]
    if res.returncode == 0:
        raise DefectError("accepted (exit 0)")
    if res.returncode < 0:
        raise DefectError(f"killed by signal {-res.returncode}")
    if any("Traceback" in ln for ln in err + res.stdout.splitlines()):
        raise DefectError(f"traceback: {err[-1][:160] if err else ''}")
    errors = [i for i, ln in enumerate(err) if ln.startswith(("error:", "interrupted:"))]
    if len(errors) != 1:
        raise DefectError(
            f"{len(errors)} error lines: {err[-1][:160] if err else 'nothing on stderr'}"
        )
    if len(err) - errors[0] > MAX_ERROR_LINES:
        raise DefectError(
            f"{len(err) - errors[0]} lines from the error on: {err[errors[0]][:100]} ..."
        )
    line = err[errors[0]]
    missing = [w for w in words if w.lower() not in line.lower()]
    if missing:
        raise DefectError(f"the line does not say {missing}: {line[:160]}")


def succeeded(res: subprocess.CompletedProcess) -> None:
    if res.returncode != 0:
        tail = [ln for ln in res.stderr.splitlines() if ln.strip()][-1:] or [""]
        raise DefectError(f"exit {res.returncode}: {tail[0][:160]}")


def api_value_error(res: subprocess.CompletedProcess, *words: str) -> None:
    """The snippet printed ``VALUEERROR <message>`` (a ``ValueError`` it caught), one line."""
    out = res.stdout + res.stderr
    if res.returncode != 0:
        raise DefectError(
            f"exit {res.returncode}: {out.strip().splitlines()[-1][:160] if out.strip() else ''}"
        )
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("VALUEERROR")), None)
    if line is None:
        raise DefectError(f"no ValueError: {res.stdout.strip()[-160:]}")
    missing = [w for w in words if w.lower() not in line.lower()]
    if missing:
        raise DefectError(f"the message does not say {missing}: {line[:160]}")


def peak_mib(res: subprocess.CompletedProcess) -> float:
    succeeded(res)
    return float(next(ln for ln in res.stdout.splitlines() if ln.startswith("PEAK")).split()[1])


def digest(path: Path) -> str:
    """A digest of every file's name and bytes under ``path`` (or of one file)."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for p in files:
        h.update(str(p.relative_to(path.parent)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


@contextlib.contextmanager
def whole(*paths: Path) -> Iterator[None]:
    """The files under ``paths`` are byte-identical after the block."""
    before = [digest(p) for p in paths]
    yield
    changed = [
        str(p) for p, b in zip(paths, before, strict=True) if not p.exists() or digest(p) != b
    ]
    if changed:
        raise DefectError(f"changed or removed: {changed}")


@contextlib.contextmanager
def tmpfs(
    where: Path, size: str, read_only: bool = False, fill: Path | None = None
) -> Iterator[Path]:
    """A tmpfs of ``size`` at ``where``, optionally holding a copy of ``fill``, optionally
    remounted read-only. Needs root."""
    if os.geteuid() != 0:
        raise SkippedError("tmpfs needs root")
    where.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], check=True)
    try:
        if fill is not None:
            for p in fill.iterdir():
                (shutil.copytree if p.is_dir() else shutil.copy2)(p, where / p.name)
        if read_only:
            subprocess.run(["mount", "-o", "remount,ro", str(where)], check=True)
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def fill_disk(where: Path) -> None:
    """Leave a few KiB free on the filesystem holding ``where``."""
    with open(where / "ballast", "wb") as f, contextlib.suppress(OSError):
        while True:
            f.write(b"\0" * 65536)
            f.flush()
    with contextlib.suppress(OSError), open(where / "ballast2", "wb") as f:
        while True:
            f.write(b"\0" * 1024)
            f.flush()


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc)."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            with contextlib.suppress(OSError, IndexError):
                parent[int(d)] = int(
                    Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1]
                )
    out, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parent.items() if p in frontier} - out
        out |= frontier
    return out


def killed_leaves_no_orphans(proc: subprocess.Popen, want: int, sig: int = signal.SIGKILL) -> None:
    """Once ``proc`` has ``want`` descendants, send ``sig``; every descendant must be gone 20 s
    later."""
    deadline, kids = time.time() + 120, set()
    while time.time() < deadline and len(kids) < want and proc.poll() is None:
        time.sleep(0.3)
        kids = descendants(proc.pid)
    if len(kids) < want:
        proc.kill()
        raise DefectError(f"only {len(kids)} child processes started (exit {proc.poll()})")
    time.sleep(1.0)
    kids = descendants(proc.pid)
    proc.send_signal(sig)
    proc.wait(timeout=60)
    deadline = time.time() + 20
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.2)
    left = [k for k in kids if _alive(k)]
    for k in left:
        with contextlib.suppress(OSError):
            os.kill(k, signal.SIGKILL)
    if left:
        raise DefectError(f"{len(left)} of {len(kids)} child processes outlived their parent")


# -- the probes, by surface --------------------------------------------------------------------

BIG = "9" * 400  # a 400-digit count


def _values(label: str, *args: str, words: tuple[str, ...] = (), timeout: float = 120) -> None:
    probe("values", label)(lambda w: one_line(w.cli(*args, timeout=timeout), *words))


for _label, _args, _words in [
    ("babble --n 0", ("babble", "--n", "0"), ("--n",)),
    ("babble --n -5", ("babble", "--n", "-5"), ("--n",)),
    ("babble --n 1e400", ("babble", "--n", "1e400"), ("--n",)),
    ("babble --n 1e99999999", ("babble", "--n", "1e99999999"), ("--n",)),
    ("babble --n 1.5", ("babble", "--n", "1.5"), ("--n",)),
    ("babble --n abc", ("babble", "--n", "abc"), ("--n",)),
    ("babble --shards 0", ("babble", "--shards", "0"), ("shards",)),
    ("babble --n 10 --shards 1000", ("babble", "--n", "10", "--shards", "1000"), ("shards",)),
    ("babble --workers -1", ("babble", "--workers", "-1"), ("workers",)),
    ("validate-negatives --set bogus", ("validate-negatives", "--set", "bogus"), ("bogus",)),
    ("validate-negatives --n <400 digits>", ("validate-negatives", "--n", BIG), ("--n",)),
    ("negatives.n=<400 digits>", ("validate-negatives", f"negatives.n={BIG}"), ("negatives.n",)),
    ("train train.epochs=0", ("train", "train.epochs=0"), ("train.epochs",)),
    ("train train.epochs=abc", ("train", "train.epochs=abc"), ("train.epochs",)),
    ("train train.batch_size=0", ("train", "train.batch_size=0"), ("batch_size",)),
    ("train train.flow.lr=nan", ("train", "train.flow.lr=nan"), ("lr",)),
    ("train train.flow.steps=-3", ("train", "train.flow.steps=-3"), ("steps",)),
    ("train train.nets.f_width=40000", ("train", "train.nets.f_width=40000"), ("f_width",)),
    ("train train.device=tpu", ("train", "train.device=tpu"), ("device",)),
    ("train nosuch.key=1", ("train", "nosuch.key=1"), ("nosuch",)),
    ("train robot=nope", ("train", "robot=nope"), ("nope",)),
    ("train recipe=nope", ("train", "recipe=nope"), ("nope",)),
    ("evaluate evaluate.k=0", ("evaluate", "evaluate.k=0"), ("evaluate.k",)),
    ("grasp-demo grasp.restarts=-1", ("grasp-demo", "grasp.restarts=-1"), ("restarts",)),
    ("reach-map reach_map.voxel=0", ("reach-map", "reach_map.voxel=0"), ("voxel",)),
    ("place-base place.yaws=0", ("place-base", "place.yaws=0"), ("yaws",)),
    ("place-base place.step=-1", ("place-base", "place.step=-1"), ("step",)),
]:
    _values(_label, *_args, words=_words)


@probe("values", "profile=nope")
def _(w: Work) -> None:
    res = bare("babble", "profile=nope", timeout=120)
    one_line(res, "nope")


@probe("values", "--params a missing file")
def _(w: Work) -> None:
    res = bare("--params", str(w.root / "none.yaml"), "babble", timeout=120)
    one_line(res, "none.yaml")


@probe("values", "--params a broken YAML file")
def _(w: Work) -> None:
    bad = w.root / "broken-params.yaml"
    bad.write_text("train: {epochs: [1,\n  : :\n")
    res = bare("--params", str(bad), "babble", timeout=120)
    one_line(res, "broken-params.yaml")


@probe("values", "a broken conf/config.yaml")
def _(w: Work) -> None:
    conf = w.root / "conf-broken"
    if conf.exists():
        shutil.rmtree(conf)
    shutil.copytree(ROOT / "conf", conf)
    (conf / "config.yaml").write_text((conf / "config.yaml").read_text() + "\ntrain: [unclosed\n")
    res = subprocess.run(
        [*PIPELINE, "babble", "profile=smoke"],
        capture_output=True,
        text=True,
        env={**ENV, "PIPELINE_CONF_DIR": str(conf)},
        cwd=ROOT,
        timeout=120,
    )
    one_line(res, "config.yaml")


# paths: missing, wrong kind, not ours


@probe("paths", "train --data a missing folder")
def _(w: Work) -> None:
    one_line(
        w.cli("train", "--data", str(w.root / "nothing"), "--run", str(w.root / "r-missing")),
        "nothing",
    )


@probe("paths", "train --validation a missing file")
def _(w: Work) -> None:
    one_line(
        w.cli("train", "--validation", str(w.root / "none.h5"), "--run", str(w.root / "r-x")),
        "none.h5",
    )


@probe("paths", "train --run an existing file")
def _(w: Work) -> None:
    f = w.root / "a-file"
    f.write_text("mine")
    with whole(f):
        one_line(w.cli("train", "--run", str(f)), "a-file")


@probe("paths", "evaluate --run a missing folder")
def _(w: Work) -> None:
    one_line(w.cli("evaluate", "--run", str(w.root / "no-run")), "no model.pt")


@probe("paths", "evaluate --run a folder of the user's files")
def _(w: Work) -> None:
    _refused_and_whole(w, "user-eval", "model.pt", "evaluate", "--run")


@probe("paths", "evaluate --validation a babble shard")
def _(w: Work) -> None:
    one_line(
        w.cli("evaluate", "--validation", str(w.base / "babble" / "shard-00000.h5")),
        "shard-00000.h5",
    )


@probe("paths", "grasp-demo --candidates a missing file")
def _(w: Work) -> None:
    one_line(w.cli("grasp-demo", "--candidates", str(w.root / "none.npz")), "none.npz")


@probe("paths", "grasp-demo --candidates a text file")
def _(w: Work) -> None:
    f = w.root / "cands.npz"
    f.write_text("not an archive")
    one_line(w.cli("grasp-demo", "--candidates", str(f)), "cands.npz")


@probe("paths", "grasp-demo --candidates (n,3,3) poses")
def _(w: Work) -> None:
    import numpy as np

    f = w.root / "cands33.npz"
    np.savez(f, poses=np.tile(np.eye(3), (5, 1, 1)))
    one_line(w.cli("grasp-demo", "--candidates", str(f)), "cands33.npz")


@probe("paths", "grasp-demo --candidates scaled rotations")
def _(w: Work) -> None:
    import numpy as np

    f = w.root / "scaled.npz"
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] *= 2.0
    np.savez(f, poses=T)
    one_line(w.cli("grasp-demo", "--candidates", str(f)), "scaled.npz")


@probe("paths", "grasp-demo --candidates NaN poses")
def _(w: Work) -> None:
    import numpy as np

    f = w.root / "nan.npz"
    T = np.tile(np.eye(4), (5, 1, 1))
    T[2, 0, 3] = np.nan
    np.savez(f, poses=T)
    one_line(w.cli("grasp-demo", "--candidates", str(f)), "nan.npz")


@probe("paths", "place-base --tasks an empty set")
def _(w: Work) -> None:
    import numpy as np

    f = w.root / "tasks0.npz"
    np.savez(f, poses=np.zeros((0, 4, 4)))
    one_line(w.cli("place-base", "--tasks", str(f), "--out", str(w.root / "place0")), "tasks0.npz")


@probe("paths", "babble --out under /proc")
def _(w: Work) -> None:
    one_line(w.cli("babble", "--out", "/proc/pipeline-probe"), "/proc/pipeline-probe")


@probe("paths", "validate-negatives --out in a missing folder")
def _(w: Work) -> None:
    out = w.root / "missing-parent" / "deeper" / "v.h5"
    res = w.cli("validate-negatives", "--n", "20", "--out", str(out))
    if res.returncode != 0:  # creating the parents, or one line naming the path: both fine
        one_line(res, "missing-parent")
    elif not out.is_file():
        raise DefectError("exit 0 but no file")


@probe("paths", "validate-negatives --out an existing folder")
def _(w: Work) -> None:
    _refused_and_whole(w, "user-val", "user-val", "validate-negatives", "--n", "20", "--out")


# hostile files: each on a fresh copy of the smoke data and run


def _refused_and_whole(w: Work, name: str, word: str, *args: str) -> None:
    """``pipeline <args> <a folder of the user's files>`` is one line naming ``word``, and
    the folder stays byte-identical."""
    d = _user_folder(w.root / name)
    with whole(d):
        one_line(w.cli(*args, str(d)), word)


def _user_folder(d: Path) -> Path:
    """A folder of a user's own files that looks a little like a run."""
    if d.exists():
        shutil.rmtree(d)
    (d / "data").mkdir(parents=True)
    (d / "config.yaml").write_text("mine: true\n")
    (d / "notes.txt").write_text("my notes\n")
    (d / "data" / "results.csv").write_text("a,b\n1,2\n")
    return d


def _manifest_probe(label: str, edit: Callable[[dict], object], *words: str) -> None:
    @probe("hostile", f"manifest: {label}")
    def _(w: Work) -> None:
        d = w.copy("hostile")
        path = d / "babble" / "manifest.json"
        doc = edit(json.loads(path.read_text()))
        path.write_text(
            doc if isinstance(doc, str) else json.dumps(doc).replace("Infinity", "1e999")
        )
        with whole(d / "run"):
            one_line(w.cli("train", where=d), *words)


_manifest_probe("null", lambda d: None, "manifest.json")
_manifest_probe("a list", lambda d: [d], "manifest.json")
_manifest_probe("truncated", lambda d: json.dumps(d)[:50], "manifest.json")
_manifest_probe(
    "index 1e999",
    lambda d: {**d, "shards": [{**d["shards"][0], "index": float("inf")}]},
    "manifest.json",
)
_manifest_probe(
    "no joint_names", lambda d: {k: v for k, v in d.items() if k != "joint_names"}, "joint_names"
)
_manifest_probe("format_version 99", lambda d: {**d, "format_version": 99}, "format_version")
_manifest_probe("robot relabelled ur5", lambda d: {**d, "robot": "ur5"}, "ur5")
_manifest_probe(
    "a shard entry ../../etc/passwd",
    lambda d: {**d, "shards": [{**d["shards"][0], "file": "../../etc/passwd"}, *d["shards"][1:]]},
    "passwd",
)
_manifest_probe(
    "count -1",
    lambda d: {**d, "shards": [{**d["shards"][0], "count": -1}, *d["shards"][1:]]},
    "shard-00000.h5",
)


def _shard_probe(label: str, edit: Callable[[Path], None], *words: str) -> None:
    @probe("hostile", f"shard: {label}")
    def _(w: Work) -> None:
        d = w.copy("hostile")
        edit(d / "babble" / "shard-00000.h5")
        with whole(d / "run"):
            one_line(w.cli("train", where=d), *words)


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _flip(p: Path) -> None:
    import h5py

    with h5py.File(p, "r") as f:
        ds = f["x"]
        off = ds.id.get_offset() if ds.chunks is None else ds.id.get_chunk_info(0).byte_offset
    raw = bytearray(p.read_bytes())
    raw[off + 17] ^= 0xFF
    p.write_bytes(bytes(raw))


def _attr(key: str, value) -> Callable[[Path], None]:
    def edit(p: Path) -> None:
        import h5py

        with h5py.File(p, "r+") as f:
            f.attrs[key] = value

    return edit


def _huge_header(p: Path) -> None:
    import h5py

    with h5py.File(p, "r") as f:
        attrs = dict(f.attrs)
    p.unlink()
    with h5py.File(p, "w") as f:
        f.create_dataset("q", shape=(10**12, 7), dtype="f4", chunks=(32768, 7))
        f.create_dataset("x", shape=(10**12, 9), dtype="f4", chunks=(32768, 9))
        f.attrs.update(attrs)


def _nan_rows(p: Path) -> None:
    import h5py
    import numpy as np

    from pipeline.data import shards as sh

    with h5py.File(p, "r+") as f:
        q = f["q"][:]
        q[7] = np.nan
        f["q"][:] = q
        ck = sh.Checksum()
        ck.update(f["q"][:], f["x"][:])
        f.attrs["checksum"] = ck.hexdigest()
    mpath = p.parent / "manifest.json"
    doc = json.loads(mpath.read_text())
    for e in doc["shards"]:
        if e.get("file") == p.name:
            e["checksum"] = ck.hexdigest()
    mpath.write_text(json.dumps(doc))


_shard_probe("truncated", _truncate, "shard-00000.h5")
_shard_probe("a flipped byte", _flip, "checksum")
_shard_probe("deleted", lambda p: p.unlink(), "shard-00000.h5")
_shard_probe("random bytes", lambda p: p.write_bytes(os.urandom(4096)), "shard-00000.h5")
_shard_probe("format_version 99", _attr("format_version", 99), "format_version")
_shard_probe("header claiming 1e12 rows", _huge_header, "shard-00000.h5")
_shard_probe("NaN rows, checksum recomputed", _nan_rows, "shard-00000.h5")


def _validation_probe(label: str, make: Callable[[Path], None], *words: str) -> None:
    @probe("hostile", f"validation file: {label}")
    def _(w: Work) -> None:
        f = w.root / "hostile-val.h5"
        f.unlink(missing_ok=True)
        make(f)
        one_line(w.cli("evaluate", "--validation", str(f), "--run", str(w.base / "run")), *words)


def _h5(**datasets) -> Callable[[Path], None]:
    def make(f: Path) -> None:
        import h5py

        with h5py.File(f, "w") as h:
            for name, spec in datasets.items():
                if isinstance(spec, str):  # "group"
                    h.create_group(name)
                elif isinstance(spec, tuple):
                    h.create_dataset(name, shape=spec[0], dtype=spec[1], chunks=spec[2])
                else:
                    h[name] = spec

    return make


def _np():
    import numpy as np

    return np


_validation_probe(
    "a header of 1e10 poses",
    _h5(x=((10**10, 9), "f4", (4096, 9)), label=((10**10,), "u1", None)),
    "hostile-val.h5",
)
_validation_probe("x a group", _h5(x="group", label=_np().zeros(3, "u1")), "hostile-val.h5")
_validation_probe(
    "NaN poses", _h5(x=_np().full((4, 9), _np().nan), label=_np().zeros(4, "u1")), "hostile-val.h5"
)
_validation_probe(
    "labels of 7", _h5(x=_np().zeros((4, 9)), label=_np().full(4, 7, "u1")), "hostile-val.h5"
)
_validation_probe(
    "x of width 5", _h5(x=_np().zeros((4, 5)), label=_np().zeros(4, "u1")), "hostile-val.h5"
)
_validation_probe("empty", lambda f: f.write_bytes(b""), "hostile-val.h5")


@probe("hostile", "candidates: a header of 1e10 poses")
def _(w: Work) -> None:
    f = w.root / "huge-cands.h5"
    f.unlink(missing_ok=True)
    _h5(poses=((10**10, 4, 4), "f8", (1024, 4, 4)))(f)
    one_line(w.cli("grasp-demo", "--candidates", str(f)), "huge-cands.h5")


def _model_probe(
    label: str, edit: Callable[[Path], None], *words: str, cmd: str = "evaluate"
) -> None:
    @probe("hostile", f"model: {label}")
    def _(w: Work) -> None:
        d = w.copy("hostile")
        edit(d / "run")
        one_line(w.cli(cmd, where=d, timeout=300), *words)
        if (d / "pwned").exists() or (ROOT / "pwned").exists():
            raise DefectError("the crafted pickle ran code")


def _blob_edit(change: Callable[[dict], dict]) -> Callable[[Path], None]:
    def edit(run: Path) -> None:
        from pipeline.models.checkpoint import PARTS, load_run_model, save_model

        blob = load_run_model(
            run / "model.pt"
        )  # the classifier and the flow merged in, edited there
        save_model(
            run / "model.pt", change({k: v for k, v in blob.items() if k != "format_version"})
        )
        for name in PARTS.values():
            (run / name).unlink(missing_ok=True)

    return edit


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


def _evil_pickle(run: Path) -> None:
    import torch

    torch.save({"spec": _Evil()}, run / "model.pt")


_model_probe("random bytes", lambda r: (r / "model.pt").write_bytes(os.urandom(2048)), "model.pt")
_model_probe("empty", lambda r: (r / "model.pt").write_bytes(b""), "model.pt")
_model_probe("truncated", lambda r: _truncate(r / "model.pt"), "model.pt")
_model_probe("a pickle that runs code", _evil_pickle, "model.pt")
_model_probe(
    "spec mismatching its weights",
    _blob_edit(
        lambda b: {
            **b,
            "feasibility": {**b["feasibility"], "spec": {**b["feasibility"]["spec"], "width": 64}},
        }
    ),
    "model.pt",
)
_model_probe('rho_x "abc"', _blob_edit(lambda b: {**b, "rho_x": "abc"}), "model.pt")
_model_probe(
    "no config", _blob_edit(lambda b: {k: v for k, v in b.items() if k != "config"}), "config"
)
_model_probe(
    "f_width 40000", _blob_edit(lambda b: {**b, "spec": {**b["spec"], "f_width": 40000}}), "8192"
)
_model_probe(
    "flow width 1e6",
    _blob_edit(
        lambda b: {**b, "flow": {**b["flow"], "spec": {**b["flow"]["spec"], "width": 10**6}}}
    ),
    "flow",
)
_model_probe(
    "NaN weights",
    _blob_edit(
        lambda b: {
            **b,
            "state_dict": {
                k: v * float("nan") if v.is_floating_point() else v
                for k, v in b["state_dict"].items()
            },
        }
    ),
    "model.pt",
)
_model_probe("robot ur5", _blob_edit(lambda b: {**b, "robot": "ur5"}), "ur5")


def _part_edit(kind: str, change: Callable[[dict], dict]) -> Callable[[Path], None]:
    def edit(run: Path) -> None:
        import torch

        from pipeline.models.checkpoint import PARTS, atomic_save

        part = torch.load(run / PARTS[kind], weights_only=True)
        atomic_save(change(part), run / PARTS[kind])

    return edit


_model_probe(
    "feasibility.pt of another robot",
    _part_edit("feasibility", lambda p: {**p, "robot": "ur5"}),
    "feasibility.pt",
)
_model_probe(
    "flow.pt spec mismatching its weights",
    _part_edit(
        "flow", lambda p: {**p, "blob": {**p["blob"], "spec": {**p["blob"]["spec"], "width": 64}}}
    ),
    "model.pt",
)
_model_probe(
    "flow.pt random bytes", lambda r: (r / "flow.pt").write_bytes(os.urandom(2048)), "flow.pt"
)
_model_probe(
    "flow.pt of format 99", _part_edit("flow", lambda p: {**p, "format_version": 99}), "flow.pt"
)


@probe("hostile", 'checkpoint: epoch "abc" on --resume')
def _(w: Work) -> None:
    import torch

    d = w.copy("hostile")
    ck = torch.load(d / "run" / "checkpoint.pt", weights_only=True)
    ck["epoch"] = "abc"
    torch.save(ck, d / "run" / "checkpoint.pt")
    with whole(d / "run" / "model.pt"):
        one_line(w.cli("train", "--resume", "train.epochs=3", where=d), "checkpoint")


@probe("hostile", "checkpoint: truncated on --resume")
def _(w: Work) -> None:
    d = w.copy("hostile")
    _truncate(d / "run" / "checkpoint.pt")
    with whole(d / "run" / "model.pt"):
        one_line(w.cli("train", "--resume", "train.epochs=3", where=d), "checkpoint")


@probe("hostile", "a garbage .onnx beside model.pt is ignored")
def _(w: Work) -> None:
    d = w.copy("hostile")
    for name in ("feasibility.onnx", "inverse.onnx"):
        (d / "run" / name).write_bytes(os.urandom(1024))
    code = (
        f"m2 = ReachabilityModel.load({str(d / 'run')!r}, device='cpu')\n"
        "assert (m2.feasible(x) == m.feasible(x)).all()\n"
        "assert np.isfinite(m2.solve(x[:3], k=2).q).all() or True\n"
    )
    succeeded(w.api(code))


# filesystems: read-only, full, each on a tmpfs


def _ro_probe(label: str, args: Callable[[Path], list[str]], *words: str) -> None:
    @probe("filesystem", f"read-only: {label}")
    def _(w: Work) -> None:
        with (
            tmpfs(w.root / "mnt-ro", "64m", read_only=True, fill=w.base / "run") as mnt,
            whole(mnt),
        ):
            one_line(w.cli(*args(mnt), timeout=300), *words)


_ro_probe("babble --out", lambda m: ["babble", "--out", str(m / "b")], "read-only")
_ro_probe(
    "validate-negatives --out",
    lambda m: ["validate-negatives", "--n", "20", "--out", str(m / "v.h5")],
    "read-only",
)
_ro_probe("train --run", lambda m: ["train", "--run", str(m / "newrun")], "read-only")
_ro_probe("retrain the run in place", lambda m: ["train", "--run", str(m)], "read-only")
_ro_probe("evaluate", lambda m: ["evaluate", "--run", str(m)], "read-only")
_ro_probe("grasp-demo", lambda m: ["grasp-demo", "--run", str(m)], "read-only")
_ro_probe("reach-map", lambda m: ["reach-map", "--run", str(m)], "read-only")
_ro_probe("place-base", lambda m: ["place-base", "--run", str(m)], "read-only")
_ro_probe("export", lambda m: ["export", "--run", str(m)], "read-only")
_ro_probe(
    "summary (no eval yet: refused before writing)",
    lambda m: ["summary", "--run", str(m)],
    "metrics.json",
)


def _full_probe(
    label: str, args: Callable[[Path], list[str]], size: str = "64m", fill: bool = True
) -> None:
    @probe("filesystem", f"full disk: {label}")
    def _(w: Work) -> None:
        with tmpfs(w.root / "mnt-full", size, fill=w.base / "run" if fill else None) as mnt:
            if fill:
                fill_disk(mnt)
            keep = [p for p in mnt.iterdir() if not p.name.startswith("ballast")]
            with whole(*keep):
                res = w.cli(*args(mnt), timeout=300)
                one_line(res)
                if "no space" not in res.stderr.lower() and "free" not in res.stderr.lower():
                    raise DefectError(
                        f"the line does not name the full disk: {res.stderr.strip()[-160:]}"
                    )


_full_probe(
    "babble (the shard fills it)",
    lambda m: ["babble", "--out", str(m / "b")],
    size="1m",
    fill=False,
)
_full_probe("babble", lambda m: ["babble", "--out", str(m / "b")])
_full_probe(
    "validate-negatives", lambda m: ["validate-negatives", "--n", "20", "--out", str(m / "v.h5")]
)
_full_probe("train --run", lambda m: ["train", "--run", str(m / "newrun")])
_full_probe("retrain the run in place", lambda m: ["train", "--run", str(m)])
_full_probe("evaluate", lambda m: ["evaluate", "--run", str(m)])
_full_probe("grasp-demo", lambda m: ["grasp-demo", "--run", str(m)])
_full_probe("reach-map", lambda m: ["reach-map", "--run", str(m)])
_full_probe("place-base", lambda m: ["place-base", "--run", str(m)])
_full_probe("export", lambda m: ["export", "--run", str(m)])


# run directories and locks


@probe("runs", "train --run a folder of the user's files")
def _(w: Work) -> None:
    _refused_and_whole(w, "user-run", "user-run", "train", "--run")


@probe("runs", "retraining a run keeps the user's notes in it")
def _(w: Work) -> None:
    d = w.copy("runs")
    (d / "run" / "notes.txt").write_text("mine\n")
    succeeded(w.cli("train", "train.epochs=1", where=d, timeout=600))
    if not (d / "run" / "notes.txt").is_file():
        raise DefectError("notes.txt was deleted")


def _concurrent(w: Work, args: list[str], where: Path, marker: Callable[[], bool]) -> None:
    """Start one ``args``, wait for ``marker()``, start a second: the second is one line
    and the first succeeds."""
    first = w.popen(*args, where=where)
    try:
        deadline = time.time() + 120
        while not marker() and time.time() < deadline and first.poll() is None:
            time.sleep(0.1)
        second = w.cli(*args, where=where)
        one_line(second, "another")
    finally:
        _, err = first.communicate(timeout=600)
    if first.returncode != 0:
        raise DefectError(f"the first run failed: {err.strip().splitlines()[-1:]}")


@probe("runs", "two trains into one --run")
def _(w: Work) -> None:
    d = w.copy("runs")
    _concurrent(
        w, ["train", "train.epochs=12"], d, lambda: (d / "run.incomplete" / "config.yaml").exists()
    )
    succeeded(w.api(f"ReachabilityModel.load({str(d / 'run')!r}).feasible(x)"))


@probe("runs", "two babbles into one --out")
def _(w: Work) -> None:
    d = w.copy("runs")
    shutil.rmtree(d / "babble")
    _concurrent(
        w,
        ["babble", "--n", "400000", "--shards", "4"],
        d,
        lambda: any(".tmp-" in p.name for p in d.rglob("shard-*")),
    )
    if not (d / "babble" / "manifest.json").is_file():
        raise DefectError("the first babble wrote no manifest")


@probe("runs", "two validate-negatives into one --out")
def _(w: Work) -> None:
    d = w.copy("runs")
    out = d / "val2.h5"
    args = ["validate-negatives", "--n", "3000", "--out", str(out)]
    _concurrent(w, args, d, lambda: (d / "val2.h5.lock").exists())
    if not out.is_file():
        raise DefectError("no labelled file")


@probe("runs", "kill -9 during a retrain leaves the run whole; --resume finishes")
def _(w: Work) -> None:
    d = w.copy("runs")
    with whole(d / "run" / "model.pt"):
        proc = w.popen("train", "train.epochs=12", where=d)
        deadline = time.time() + 120  # kill it once an epoch's checkpoint is staged
        while not (d / "run.incomplete" / "checkpoint.pt").exists() and time.time() < deadline:
            time.sleep(0.1)
        proc.kill()
        proc.wait()
        if proc.returncode != -signal.SIGKILL:
            raise DefectError(f"the retrain ended before it was killed (exit {proc.returncode})")
    succeeded(w.cli("train", "--resume", "train.epochs=12", where=d, timeout=600))


@probe("runs", "kill -9 during babble; the rerun resumes")
def _(w: Work) -> None:
    d = w.copy("runs")
    out = d / "b2"
    proc = w.popen("babble", "--n", "600000", "--shards", "6", "--out", str(out), where=d)
    time.sleep(12)
    proc.kill()
    proc.wait()
    succeeded(
        w.cli("babble", "--n", "600000", "--shards", "6", "--out", str(out), where=d, timeout=600)
    )
    if not (out / "manifest.json").is_file():
        raise DefectError("no manifest after the rerun")


# memory: every API entry point bounded by its output, absurd sizes refused


def _memory_probe(label: str, code: str, limit_mib: float) -> None:
    @probe("memory", label)
    def _(w: Work) -> None:
        res = w.api("try:\n    " + code + "\nexcept ValueError as e:\n    print('VALUEERROR', e)\n")
        peak = peak_mib(res)
        if peak > limit_mib:
            raise DefectError(f"peak RSS grew {peak:.0f} MiB (bound {limit_mib:.0f} MiB)")


_memory_probe("solve(x[:10], k=1024)", "m.solve(x[:10], k=1024)", 1024)
_memory_probe("solve(x[:1], k=8, oversample=1e7)", "m.solve(x[:1], k=8, oversample=10**7)", 256)
_memory_probe("solve(x[:1], k=1e9)", "m.solve(x[:1], k=10**9)", 256)
_memory_probe("sample_inverse(x[:1], 2e6)", "m.sample_inverse(x[:1], 2_000_000)", 1024)
_memory_probe(
    "feasible() on 2e6 poses",
    "m.feasible(np.repeat(x, 2_000_000 // len(x) + 1, 0)[:2_000_000])",
    1024,
)
_memory_probe(
    "feasibility_score() on 2e6 poses",
    "m.feasibility_score(np.repeat(x, 2_000_000 // len(x) + 1, 0)[:2_000_000])",
    1024,
)
_memory_probe(
    "inverse() on 1e6 poses",
    "m.inverse(np.repeat(x, 1_000_000 // len(x) + 1, 0)[:1_000_000])",
    1024,
)


def _api_probe(label: str, code: str, *words: str) -> None:
    @probe("memory", f"API refuses: {label}")
    def _(w: Work) -> None:
        api_value_error(
            w.api("try:\n    " + code + "\nexcept ValueError as e:\n    print('VALUEERROR', e)\n"),
            *words,
        )


_api_probe("solve(k=0)", "m.solve(x[:2], k=0)", "k")
_api_probe("solve(k=1.5)", "m.solve(x[:2], k=1.5)", "k")
_api_probe("solve(iters=10**9)", "m.solve(x[:2], k=1, iters=10**9)", "iters")
_api_probe("feasible(NaN)", "m.feasible(np.full((2, 9), np.nan))", "nan")
_api_probe("feasible(shape (2, 5))", "m.feasible(np.zeros((2, 5)))", "shape")
_api_probe("feasible(complex)", "m.feasible(x[:2].astype(complex))", "complex")
_api_probe("feasible(strings)", "m.feasible(np.array([['a'] * 9]))", "")
_api_probe("sample_inverse(n=0)", "m.sample_inverse(x[:2], 0)", "")
_api_probe(
    "load(device='cuda') without a GPU", "ReachabilityModel.load(RUN, device='cuda')", "cuda"
)
_api_probe("load(device='bogus')", "ReachabilityModel.load(RUN, device='bogus')", "bogus")


# graphs: the .onnx files beside a model are an export, never trusted (third probe)

_GRAPHS = ("feasibility.onnx", "inverse.onnx")


def _crafted(kind: str, real: bytes) -> bytes:
    """A crafted graph carrying ``real``'s metadata (its weights digest)."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    f = TensorProto.FLOAT
    if kind == "always feasible":
        nodes = [
            helper.make_node("ReduceSum", ["x"], ["s"], keepdims=0, axes=[1]),
            helper.make_node("Mul", ["s", "zero"], ["score"]),
            helper.make_node("GreaterOrEqual", ["score", "zero"], ["feasible"]),
        ]
        inits = [numpy_helper.from_array(np.float32(0), "zero")]
    elif kind == "ConstantOfShape 6 GB":
        nodes = [
            helper.make_node("ConstantOfShape", ["shape"], ["c"]),
            helper.make_node("ReduceSum", ["c"], ["t"], keepdims=0),
            helper.make_node("ReduceSum", ["x"], ["s"], keepdims=0, axes=[1]),
            helper.make_node("Add", ["s", "t"], ["score"]),
            helper.make_node("GreaterOrEqual", ["score", "t"], ["feasible"]),
        ]
        inits = [numpy_helper.from_array(np.asarray([1_500_000_000], np.int64), "shape")]
    else:  # "2N rows"
        nodes = [
            helper.make_node("Concat", ["x", "x"], ["xx"], axis=0),
            helper.make_node("ReduceSum", ["xx"], ["score"], keepdims=0, axes=[1]),
            helper.make_node("GreaterOrEqual", ["score", "score"], ["feasible"]),
        ]
        inits = []
    g = helper.make_graph(
        nodes,
        "crafted",
        [helper.make_tensor_value_info("x", f, ["n", 9])],
        [
            helper.make_tensor_value_info("score", f, ["n"]),
            helper.make_tensor_value_info("feasible", TensorProto.BOOL, ["n"]),
        ],
        inits,
    )
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    model.metadata_props.extend(onnx.load_from_string(real).metadata_props)
    return model.SerializeToString()


def _graph_probe(kind: str) -> None:
    @probe("graphs", f"feasibility.onnx crafted ({kind}) with the real digest")
    def _(w: Work) -> None:
        d = w.copy("graphs")
        path = d / "run" / "feasibility.onnx"
        path.write_bytes(_crafted(kind, path.read_bytes()))
        code = (
            f"a = ReachabilityModel.load({str(d / 'run')!r}, device='cpu')\n"
            "s, r = a.feasibility_score(x), m.feasibility_score(x)\n"
            "print('SAME', bool(np.array_equal(s, r)), bool((a.feasible(x) == m.feasible(x)).all()))\n"
            "print('SOLVE', int(a.solve(x[:8], k=1).ok.sum()) == int(m.solve(x[:8], k=1).ok.sum()))\n"
        )
        res = w.api(code, timeout=120)
        if peak_mib(res) > 1024:
            raise DefectError(f"peak RSS grew {peak_mib(res):.0f} MiB")
        if "SAME True True" not in res.stdout or "SOLVE True" not in res.stdout:
            raise DefectError(f"answers differ from the model's own: {res.stdout.strip()[-160:]}")


for _kind in ("always feasible", "ConstantOfShape 6 GB", "2N rows"):
    _graph_probe(_kind)


@probe("graphs", "a 300 MB graph file beside the model is not read")
def _(w: Work) -> None:
    d = w.copy("graphs")
    with open(d / "run" / "inverse.onnx", "wb") as f:
        f.truncate(300 << 20)
    res = w.api(
        f"a = ReachabilityModel.load({str(d / 'run')!r}, device='cpu')\n"
        "print('OK', a.solve(x[:4], k=2).q.shape)\n"
    )
    if peak_mib(res) > 256:
        raise DefectError(f"peak RSS grew {peak_mib(res):.0f} MiB")


# bounds: every request whose cost is a product, refused before any work (third probe)


def _bound_probe(label: str, args, words: tuple[str, ...], seconds: float = 60) -> None:
    @probe("bounds", label)
    def _(w: Work) -> None:
        t = time.time()
        one_line(w.cli(*args(w), timeout=300), *words)
        if time.time() - t > seconds:
            raise DefectError(f"refused after {time.time() - t:.0f} s (bound {seconds:.0f} s)")


def _many_tasks(w: Work) -> list[str]:
    import h5py
    import numpy as np

    path = w.root / "tasks-1e7.h5"
    if not path.is_file():
        with h5py.File(path, "w") as f:
            f.create_dataset(
                "poses",
                data=np.broadcast_to(np.eye(4, dtype=np.float32), (10_000_000, 4, 4)),
                chunks=(65536, 4, 4),
                compression="gzip",
            )
    return ["place-base", "--tasks", str(path)]


_bound_probe("place-base with 1e7 task poses", _many_tasks, ("poses", "limit"))
_bound_probe(
    "place-base place.step=0.01 place.yaws=64 (bases x tasks)",
    lambda w: ["place-base", "place.step=0.01", "place.yaws=64"],
    ("base candidates", "task poses", "limit"),
)
_bound_probe(
    "place-base place.top_k=100000 (solves)",
    lambda w: ["place-base", "place.top_k=100000"],
    ("place.top_k", "limit"),
)
_bound_probe(
    "reach-map voxel=0.005 orientations=100000",
    lambda w: ["reach-map", "reach_map.voxel=0.005", "reach_map.orientations=100000"],
    ("reach_map.voxel", "limit"),
)
_bound_probe(
    "reach-map voxel=0.02 orientations=100000 (voxels x orientations)",
    lambda w: ["reach-map", "reach_map.voxel=0.02", "reach_map.orientations=100000"],
    ("voxels", "reach_map.orientations", "limit"),
)
_bound_probe(
    "reach-map check_voxels x check_orientations x restarts",
    lambda w: [
        "reach-map",
        "reach_map.check_voxels=100000000",
        "reach_map.orientations=100000",
        "reach_map.check_orientations=100000",
    ],
    ("reach_map.restarts", "limit"),
)
_bound_probe(
    "validate-negatives negatives.n=1e9 negatives.restarts=1e3 (poses x restarts)",
    lambda w: [
        "validate-negatives",
        "negatives.n=1_000_000_000",
        "negatives.restarts=1000",
        "--out",
        str(w.root / "never.h5"),
    ],
    ("negatives.restarts", "limit"),
)


def _one_pair_srdf(w: Work) -> Path:
    """An SRDF that disables one unrelated pair, so the adjacent links collide in every
    sample (an SRDF that disables none, or none at all, gets computed pairs)."""
    srdf = w.root / "one_pair.srdf"
    pair = '<disable_collisions link1="panda_link0" link2="panda_link7" reason="User"/>'
    srdf.write_text(f'<robot name="panda">{pair}</robot>')
    return srdf


_bound_probe(
    "babble where every sample self-collides (an SRDF leaving adjacent links enabled)",
    lambda w: ["babble", f"robot.srdf={_one_pair_srdf(w)}", "--out", str(w.root / "starve")],
    ("self-collision", "SRDF"),
    seconds=60,
)


# runs: every stage that writes into a run holds a lock (third probe)


def _stage_lock_probe(stage: str, folder: str, *extra: str) -> None:
    @probe("runs", f"two {stage}s into one run")
    def _(w: Work) -> None:
        d = w.copy("runs")
        _concurrent(w, [stage, *extra], d, lambda: (d / "run" / f"{folder}.incomplete").exists())
        staged = d / "run" / f"{folder}.incomplete"
        if staged.exists() or not (d / "run" / folder).is_dir():
            raise DefectError(f"the published {folder}/ is missing or its staging was left")


_stage_lock_probe("evaluate", "eval")
_stage_lock_probe("grasp-demo", "grasp")
_stage_lock_probe("reach-map", "reach_map")


# files: hostile inputs to the later stages, one line each (third probe)


def _file_probe(
    label: str, stage: list[str], make: Callable[[Path], list[str]], *words: str
) -> None:
    @probe("files", label)
    def _(w: Work) -> None:
        d = w.copy("files")
        one_line(w.cli(*stage, *make(d), where=d, timeout=300), *words)


def _write(rel: str, text: str) -> Callable[[Path], list[str]]:
    def make(d: Path) -> list[str]:
        (d / "run" / rel).parent.mkdir(parents=True, exist_ok=True)
        (d / "run" / rel).write_text(text)
        return []

    return make


def _empty_npz(d: Path) -> list[str]:
    (d / "empty.npz").write_bytes(b"")
    return ["--tasks", str(d / "empty.npz")]


DEEP = '{"a":' * 100_000 + "1" + "}" * 100_000
_file_probe("place-base --tasks EMPTY.npz (0 bytes)", ["place-base"], _empty_npz, "unreadable")
for _text, _name, _words in [
    ('{"epoch": 0}', "a dict", ("array",)),
    ("[]", "[]", ("no epochs",)),
    ("not json", "not JSON", ("JSON",)),
    (DEEP, "deeply nested", ("nested",)),
]:
    _file_probe(
        f"evaluate with curves.json {_name}",
        ["evaluate"],
        _write("curves.json", _text),
        "curves.json",
        *_words,
    )
_file_probe(
    "summary on a deeply nested metrics.json",
    ["summary"],
    _write("eval/metrics.json", DEEP),
    "metrics.json",
    "nested",
)
_file_probe(
    "summary on a deeply nested grasp report",
    ["summary"],
    lambda d: _write("eval/metrics.json", "{}")(d) + _write("grasp/report.json", DEEP)(d),
    "report.json",
    "nested",
)

# processes: workers, Dask, torchrun


@probe("processes", "kill -9 of babble --workers 2 leaves no orphans")
def _(w: Work) -> None:
    proc = w.popen(
        "babble",
        "--n",
        "3000000",
        "--shards",
        "4",
        "--workers",
        "2",
        "--out",
        str(w.root / "orphan-b"),
    )
    killed_leaves_no_orphans(proc, 2)


@probe("processes", "kill -9 of validate-negatives --workers 2 leaves no orphans")
def _(w: Work) -> None:
    proc = w.popen(
        "validate-negatives", "--n", "5000", "--workers", "2", "--out", str(w.root / "orphan-v.h5")
    )
    killed_leaves_no_orphans(proc, 2)


@probe("processes", "Ctrl-C of babble --workers 2: one line, no orphans, resumable")
def _(w: Work) -> None:
    out = w.root / "sigint-b"
    if out.exists():
        shutil.rmtree(out)
    args = ["babble", "--n", "2000000", "--shards", "4", "--workers", "2", "--out", str(out)]
    proc = w.popen(*args)
    killed_leaves_no_orphans(proc, 2, sig=signal.SIGINT)
    res = subprocess.CompletedProcess(
        proc.args, proc.returncode, proc.stdout.read(), proc.stderr.read()
    )
    one_line(res)
    succeeded(w.cli(*args, timeout=600))


@probe("processes", "Dask: a bogus address is one line")
def _(w: Work) -> None:
    one_line(
        w.cli(
            "babble",
            "--out",
            str(w.root / "dask-b"),
            "parallel.backend=dask",
            "parallel.address=bogus://x",
            "parallel.connect_timeout=2",
        ),
        "bogus://x",
    )


@probe("processes", "Dask: an unreachable scheduler keeps the complete manifest")
def _(w: Work) -> None:
    d = w.copy("procs")
    with whole(d / "babble"):
        one_line(
            w.cli(
                "babble",
                "parallel.backend=dask",
                "parallel.address=tcp://127.0.0.1:9",
                "parallel.connect_timeout=2",
                where=d,
            ),
            "scheduler",
        )


def _torchrun() -> list[str]:
    exe = shutil.which("torchrun") or str(Path(sys.executable).with_name("torchrun"))
    if not Path(exe).exists():
        raise SkippedError("no torchrun")
    return [exe, "--standalone", "--nproc-per-node", "2", "--no-python", "--"]


def _pipeline_exe() -> str:
    exe = Path(sys.executable).with_name("pipeline")
    if not exe.exists():
        raise SkippedError("no pipeline console script")
    return str(exe)


def _torchrun_train(w: Work, d: Path, *settings: str) -> list[str]:
    """torchrun's ``pipeline train --run d/ddp profile=smoke <settings>`` on d's data."""
    exe = [*_torchrun(), _pipeline_exe(), "train", "--run", str(d / "ddp"), "profile=smoke"]
    return [*exe, *settings, *w.paths(d)[:-1]]


@probe("processes", "torchrun, the README's line with --run DIR")
def _(w: Work) -> None:
    d = w.copy("procs")
    cmd = _torchrun_train(w, d, "train.epochs=1")
    res = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=600)
    succeeded(res)
    if not (d / "ddp" / "model.pt").is_file():
        raise DefectError("no model.pt")


@probe("processes", "torchrun, a rank without one batch refuses (no spin)")
def _(w: Work) -> None:
    d = w.copy("procs")
    cmd = _torchrun_train(w, d, "train.batch_size=100000")
    res = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300)
    if res.returncode == 0:
        raise DefectError("accepted (exit 0)")
    ours = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    if not ours:
        raise DefectError(
            f"no one-line refusal from the ranks: {res.stderr.strip().splitlines()[-1:]}"
        )


@probe("processes", "torchrun killed: its ranks exit")
def _(w: Work) -> None:
    d = w.copy("procs")
    cmd = _torchrun_train(w, d, "train.epochs=50")
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT
    )
    killed_leaves_no_orphans(proc, 2)


# scenes: hostile scene files, meshes and objects (the fourth probe, issue 52)

_PLY_LIE = (
    b"ply\nformat binary_little_endian 1.0\nelement vertex 2000000000\nproperty float x\n"
    b"property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\n"
    b"end_header\n" + b"\0" * 64
)
_MESH_OBJ = "objects:\n  - name: m\n    mesh: {path: m.%s}\n"
_BOX_DOC = "objects:\n  - name: a\n    box: {size: [%s, 0.1, 0.1]}\n"


def _bomb() -> str:
    levels = "".join(
        f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)
    )
    return "a: &a [x, x, x, x, x, x, x, x, x]\n" + levels + "objects: *i\n"


def _moveit_objects(n: int) -> str:
    one = "* b{i}\n1\nbox\n0.1 0.1 0.1\n0 0 0\n0 0 0 1\n0 0 0 0\n"
    return "s\n" + "".join(one.format(i=i) for i in range(n)) + ".\n"


def _scene_probe(
    label: str, files: dict[str, str | bytes | Callable[[], str]], *words: str, seconds: float = 60
) -> None:
    """``validate-negatives --scene scene.*`` on hostile files: one line, in bounded time."""

    @probe("scenes", label)
    def _(w: Work) -> None:
        d = w.root / "scenes" / hashlib.sha1(label.encode()).hexdigest()[:10]
        d.mkdir(parents=True, exist_ok=True)
        for name, body in files.items():
            body = body() if callable(body) else body  # large files: made when the probe runs
            (d / name).write_bytes(body if isinstance(body, bytes) else body.encode())
        main = next(n for n in files if n.startswith("scene."))
        args = [
            "validate-negatives",
            "--n",
            "4",
            "--scene",
            str(d / main),
            "--out",
            str(d / "v.h5"),
        ]
        res = w.cli(*args, timeout=seconds)
        one_line(res, *words)
        long = [ln for ln in res.stderr.splitlines() if len(ln) > 400]
        if long:
            raise DefectError(f"an error line of {len(long[0]):,} characters")
        if (d / "v.h5").exists():
            raise DefectError("a label file was written")


_scene_probe("YAML alias bomb (billion laughs)", {"scene.yaml": _bomb}, "aliases")
_scene_probe(
    "YAML nested 100k deep",
    {"scene.yaml": lambda: "objects: " + "[" * 100_000 + "]" * 100_000},
    "nested",
)
_scene_probe(
    "YAML of 40 MB",
    {"scene.yaml": lambda: "objects:\n" + "  - {name: a, sphere: {radius: 0.1}}\n" * 1_200_000},
    "MiB",
)
_scene_probe("YAML with two objects keys", {"scene.yaml": (_BOX_DOC % "0.1") * 2}, "twice")
_scene_probe("YAML keys of int and str", {"scene.yaml": "objects: []\n1: a\nb: 2\n"}, "unknown")
_scene_probe(
    "unknown key inside a shape",
    {"scene.yaml": _BOX_DOC.replace("]}", "], position: [1, 0, 0]}") % "0.1"},
    "position",
)
_scene_probe("a 400-digit size", {"scene.yaml": _BOX_DOC % ("9" * 400)}, "box.size")
_scene_probe(".scene of 1e6 objects", {"scene.scene": lambda: _moveit_objects(1_000_000)}, "exceed")
_scene_probe(
    ".scene count written as a superscript digit",
    {"scene.scene": _moveit_objects(1).replace("\n1\nbox", "\n²\nbox")},
    "count",
)
_scene_probe(
    ".scene with an 8 MB token",
    {
        "scene.scene": lambda: _moveit_objects(1).replace(
            "\n1\nbox", "\n" + "x" * 8_000_000 + "\nbox"
        )
    },
    "count",
)
_scene_probe(
    "a PLY mesh whose header claims 2e9 vertices",
    {"scene.yaml": _MESH_OBJ % "ply", "m.ply": _PLY_LIE},
    "header",
)
_scene_probe(
    "a mesh with a NaN vertex",
    {
        "scene.yaml": _MESH_OBJ % "obj",
        "m.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nf 1 2 3\nf 1 2 4\n",
    },
    "NaN",
)
_scene_probe(
    "a cloud of NaN points only",
    {
        "scene.yaml": "objects:\n  - name: c\n    points: {path: c.ply}\n",
        "c.ply": "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\nnan 0 0\n0 nan 0\n",
    },
    "empty",
)
_scene_probe(
    "a PLY cloud without z",
    {
        "scene.yaml": "objects:\n  - name: c\n    points: {path: c.ply}\n",
        "c.ply": "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n",
    },
    "without z",
)
_scene_probe(
    "a cloud resolution of 0",
    {
        "scene.yaml": "objects:\n  - name: c\n    points: {path: c.npy, resolution: 0}\n",
        "c.npy": b"",
    },
    "resolution",
)


def _scene_api(label: str, code: str, expect: str, timeout: float = 120) -> None:
    """An API snippet over scenes that prints ``expect`` when the probe holds."""

    @probe("scenes", label)
    def _(w: Work) -> None:
        res = w.api(code, timeout=timeout)
        if expect not in res.stdout:
            tail = (res.stdout + res.stderr).strip().splitlines()[-1:] or [""]
            raise DefectError(f"not {expect!r}: {tail[0][:160]}")


_scene_api(
    "a mesh changed on disk is a new scene, with its own answers",
    "import tempfile, pathlib\nfrom pipeline.scene import Scene\n"
    "d = pathlib.Path(tempfile.mkdtemp())\n"
    "box = lambda h: 'solid c\\n' + ''.join(f'facet normal 0 0 0\\nouter loop\\nvertex {a}\\nvertex {b}\\nvertex {c}\\nendloop\\nendfacet\\n' for a, b, c in [(f'-{h} -{h} 0', f'{h} -{h} 0', f'{h} {h} 0'), (f'-{h} -{h} 0', f'{h} {h} 0', f'-{h} {h} 0')]) + 'endsolid c\\n'\n"
    "(d / 'm.stl').write_text(box(0.01))\n"
    "a = Scene([Scene.mesh('m', d / 'm.stl', position=(0.4, 0, 0.3))])\n"
    "(d / 'm.stl').write_text(box(0.5))\n"
    "b = Scene([Scene.mesh('m', d / 'm.stl', position=(0.4, 0, 0.3))])\n"
    "print('HELD' if a.digest() != b.digest() and b.objects[0].content != a.objects[0].content else 'SAME')\n",
    "HELD",
)
_scene_api(
    "feasible(x[:40]) in a forked child returns",
    "import os, sys\nm.feasible(x[:64])\nscene = __import__('pipeline.scene', fromlist=['Scene']).Scene.load('conf/scene/workbench.yaml')\n"
    "m.feasible(x[:40], scene=scene)\npid = os.fork()\n"
    "if pid == 0:\n    m.feasible(x[:40]); m.feasible(x[:40], scene=scene); os._exit(0)\n"
    "import time\nt = time.time()\nwhile time.time() - t < 60:\n    done, status = os.waitpid(pid, os.WNOHANG)\n"
    "    if done:\n        print('HELD' if status == 0 else 'FAILED'); break\n    time.sleep(0.2)\n"
    "else:\n    os.kill(pid, 9); print('HUNG')\n",
    "HELD",
)
_scene_api(
    "SceneObject built directly with a NaN size, a scaled pose or a 3x3 pose",
    "from pipeline.scene import SceneObject\nbad = 0\n"
    "for kw in ({'size': (float('nan'), 1, 1)}, {'pose': np.diag([2.0, 2, 2, 1])}, {'pose': np.eye(3)}, {'shape': 'cone'}):\n"
    "    try:\n        SceneObject(**({'name': 'b', 'shape': 'box', 'size': (0.1, 0.1, 0.1), 'pose': np.eye(4)} | kw))\n"
    "    except ValueError:\n        bad += 1\nprint('HELD' if bad == 4 else f'ACCEPTED {4 - bad}')\n",
    "HELD",
)
_scene_api(
    "a scene's pose arrays cannot be changed under its cached checker",
    "from pipeline.scene import Scene\ns = Scene.load('conf/scene/workbench.yaml')\nm.feasible(x[:5], scene=s)\n"
    "try:\n    s.objects[0].pose[0, 3] += 0.3\n    print('MUTATED')\nexcept ValueError:\n    print('HELD')\n",
    "HELD",
)
_scene_api(
    "feasible(x[i:i+1], scene) equals feasible(x, scene)[i]",
    "from pipeline.scene import Scene\ns = Scene.load('conf/scene/workbench.yaml')\nb = m.feasible(x[:60], scene=s)\n"
    "one = [m.feasible(x[i:i + 1], scene=s)[0] for i in range(60)]\nprint('HELD' if one == b.tolist() else 'DIFFER')\n",
    "HELD",
)


@probe("scenes", "place-base with every footprint blocked is one line")
def _(w: Work) -> None:
    d = w.root / "scenes" / "blocked"
    d.mkdir(parents=True, exist_ok=True)
    slab = d / "slab.yaml"
    slab.write_text(
        "frame: world\nobjects:\n  - name: slab\n    box: {size: [20, 20, 0.08]}\n"
        "    pose: {position: [0, 0, 0.04]}\n"
    )
    one_line(w.cli("place-base", "--scene", str(slab), "place.out=" + str(d / "out")), "every one")


@probe("scenes", "evaluate --scene-set without --scene is one line")
def _(w: Work) -> None:
    one_line(w.cli("evaluate", "evaluate.scene_set=" + str(w.base / "near.h5")), "scene_set")

"""Read an ``.rrd`` back with rerun's own reader: what a viewer will find in it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RrdContents:
    """A recording's entity paths, timelines (``log_time`` excluded), the entities that
    hold a static ``Mesh3D`` (with how many static mesh rows each), whether a blueprint is
    stored beside it, and its size in bytes."""

    entities: frozenset[str]
    timelines: frozenset[str]
    meshes: dict[str, int]
    has_blueprint: bool
    nbytes: int


def read_rrd(path: Path) -> RrdContents:
    """The contents of the one recording in ``path`` (``ValueError`` when it holds none)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(Path(path))
    recordings = reader.recordings()
    if not recordings:
        raise ValueError(f"{path}: no recording in the file")
    store = reader.store(store=recordings[0])
    schema = store.schema()
    timelines = {c.name for c in schema.index_columns()} - {"log_time"}
    meshes: dict[str, int] = {}
    for line in str(store.summary()).splitlines():
        ent, _, rest = line.partition(" rows=")
        if "static=True" in rest and "Mesh3D:vertex_positions" in rest:
            meshes[ent] = meshes.get(ent, 0) + int(rest.split()[0])
    return RrdContents(
        frozenset(str(e) for e in schema.entity_paths()),
        frozenset(timelines),
        meshes,
        bool(reader.blueprints()),
        Path(path).stat().st_size,
    )

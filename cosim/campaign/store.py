"""Campaign results on disk, appended as runs finish.

``DIR/runs.parts/<run_id>.parquet``: one file per finished run, written to a temporary name and
renamed (a reader never sees half a file; a campaign killed at any point keeps every finished
run). :meth:`Store.combine` merges them into ``DIR/runs.parquet`` (sorted by draw, then the
spec's controller order), renamed into place likewise, and only then deletes the parts it
holds, so a crash in between leaves duplicates that :meth:`Store.rows` drops, never a gap.
"""

from __future__ import annotations

import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

RUNS, PARTS = "runs.parquet", "runs.parts"


def schema(factors: list[tuple[str, bool]], metrics: list[str]) -> pa.Schema:
    """runs.parquet's columns: ``factors`` are (spec name, drawn as integer)."""
    return pa.schema(
        [("run_id", pa.string()), ("draw", pa.int64()), ("controller", pa.string()),
         ("status", pa.string()), ("error", pa.string())]
        + [(name, pa.int64() if integer else pa.float64()) for name, integer in factors]
        + [(m, pa.float64()) for m in metrics] + [("worker", pa.string())])


class Store:
    """The results folder of one campaign."""

    def __init__(self, out: str | Path, columns: pa.Schema, controllers: list[str]) -> None:
        self.out = Path(out)
        self.parts = self.out / PARTS
        self.schema = columns
        self.controllers = list(controllers)

    def has_results(self) -> bool:
        return (self.out / RUNS).is_file() or (self.parts.is_dir()
                                               and any(self.parts.glob("*.parquet")))

    def append(self, row: dict) -> Path:
        """Write one finished run as its own part file (atomically)."""
        self.parts.mkdir(parents=True, exist_ok=True)
        path = self.parts / f"{row['run_id']}.parquet"
        tmp = path.with_suffix(".tmp")
        pq.write_table(pa.Table.from_pylist([row], schema=self.schema), tmp)
        os.replace(tmp, path)
        return path

    def _tables(self) -> tuple[list[pa.Table], list[Path]]:
        tables = []
        parts = sorted(self.parts.glob("*.parquet")) if self.parts.is_dir() else []
        if (self.out / RUNS).is_file():
            tables.append(pq.read_table(self.out / RUNS, schema=self.schema))
        tables += [pq.read_table(p, schema=self.schema) for p in parts]
        return tables, parts

    def rows(self) -> pa.Table:
        """Every finished run once (first copy kept), sorted by draw and controller."""
        tables, _ = self._tables()
        table = (pa.concat_tables(tables) if tables else self.schema.empty_table())
        seen, keep = set(), []
        for i, rid in enumerate(table.column("run_id").to_pylist()):
            if rid not in seen:
                seen.add(rid)
                keep.append(i)
        table = table.take(pa.array(keep, pa.int64()))
        order = {c: i for i, c in enumerate(self.controllers)}
        keys = sorted(range(table.num_rows), key=lambda i: (
            table.column("draw")[i].as_py(),
            order.get(table.column("controller")[i].as_py(), len(order))))
        return table.take(pa.array(keys, pa.int64()))

    def done(self) -> set[str]:
        """run_ids already on disk."""
        tables, _ = self._tables()
        return {rid for t in tables for rid in t.column("run_id").to_pylist()}

    def combine(self) -> pa.Table:
        """Merge the parts into runs.parquet (atomically); returns the table."""
        _, parts = self._tables()
        table = self.rows()
        parts = [p for p in parts if p.exists()]
        tmp = self.out / (RUNS + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.out / RUNS)
        if self.parts.is_dir():
            for p in parts + sorted(self.parts.glob("*.tmp")):  # .tmp: cut off by a kill
                p.unlink()
            if not any(self.parts.iterdir()):
                self.parts.rmdir()
        return table

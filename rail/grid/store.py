"""The grid's results on disk: one JSON file per cell, keyed by its resolved configuration, meant for git.

`results/paper/<kind>/<env>/<method>/<key>.json` holds the cell's whole configuration, its result and the CPU
that computed it (its build: another CPU rebuilds the data sets with other floats, so other episodes), and no
wall time; the same cell gives the same bytes on one machine.
Measured task costs, which do depend on the machine, go to `costs.jsonl` beside them, one line per task.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any

from rail.grid.spec import Cell, DataSpec
from rail.io import atomic_path


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


class ResultStore:
    def __init__(self, root: Path) -> None:
        self.root = root

    def path(self, cell: Cell) -> Path:
        return self.root / cell.kind / cell.data.env_id / (cell.method or "_") / f"{cell.key}.json"

    def has(self, cell: Cell) -> bool:
        return self.path(cell).exists()

    def load(self, cell: Cell) -> dict[str, Any] | None:
        path = self.path(cell)
        return json.loads(path.read_text())["result"] if path.exists() else None

    def cpu(self, cell: Cell) -> str | None:
        """The CPU that computed a stored cell; None where it was not recorded."""
        path = self.path(cell)
        return json.loads(path.read_text()).get("cpu") if path.exists() else None

    def save(self, cell: Cell, result: dict[str, Any], cpu: str) -> Path:
        path = self.path(cell)
        with atomic_path(path) as tmp:
            tmp.write_text(
                json.dumps({"config": cell.config(), "cpu": cpu, "result": result}, indent=1) + "\n"
            )
        return path

    def data_path(self, spec: DataSpec) -> Path:
        return self.root / "data" / spec.env_id / f"{spec.key}.json"

    def save_data(self, spec: DataSpec, summary: dict[str, Any], cpu: str) -> None:
        """What a data set turned out to be (tiers' sizes and returns, GMM sizes), for the report. A node that
        rebuilds it from the same configuration on another CPU gets other floats, so other episodes: the first
        build's summary stays (the cells computed before rest on it) and each other one is added under
        `rebuilds`, with the CPU it came from."""
        path = self.data_path(spec)
        if not path.exists():
            record = {"config": spec.config(), "summary": summary}
        else:
            record = json.loads(path.read_text())
            if summary in [record["summary"], *(r["summary"] for r in record.get("rebuilds", []))]:
                return
            record.setdefault("rebuilds", []).append({"cpu": cpu, "summary": summary})
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(record, indent=1) + "\n")

    def load_data(self, spec: DataSpec) -> dict[str, Any] | None:
        """The first build's summary (see `save_data`), or None."""
        record = self.data_record(spec)
        return record["summary"] if record else None

    def data_record(self, spec: DataSpec) -> dict[str, Any] | None:
        path = self.data_path(spec)
        return json.loads(path.read_text()) if path.exists() else None

    @property
    def costs_path(self) -> Path:
        return self.root / "costs.jsonl"

    def record_cost(
        self, task: Any, seconds: float, executor: str, timing: dict[str, Any], node: str, cpu: str
    ) -> None:
        """One line per finished task: what it was, its wall time (and parts of it), where it ran."""
        self.root.mkdir(parents=True, exist_ok=True)
        row = {
            "task": task.name,
            "env_id": task.env_id,
            "method": task.method,
            "variant": task.cell.variant if task.cell else "",
            "seeds": task.seeds,
            "seeds_list": list(task.cell.seeds) if task.cell else [],
            "seconds": round(seconds, 1),
            **timing,
            "executor": executor,
            "node": node,
            "cpu": cpu,
        }
        with self.costs_path.open("a") as fh:
            fh.write(json.dumps(row) + "\n")

    def costs(self) -> list[dict[str, Any]]:
        if not self.costs_path.exists():
            return []
        return [json.loads(line) for line in self.costs_path.read_text().splitlines() if line.strip()]

"""``nrp batch``: convert a folder of demonstration traces into programs, in parallel, resumably.

::

    nrp batch examples/demos --scene lab -o out/ --workers 2            # programs
    nrp batch examples/demos --scene lab -o out/ --simulate --perturb-seeds 3   # + Table 4.1/4.2

    from nrp.api.batch import run_batch
    summary = run_batch("examples/demos", "lab", "out", workers=2)
    summary.converted, summary.skipped, [e["trace"] for e in summary.errors]

Every ``*.json`` / ``*.json.gz`` at the top level of the folder is one job for a
:class:`~nrp.api.workers.WorkerPool` (:func:`nrp.api.tasks.convert_trace`), or with ``--ray`` for
warm workers on a Ray cluster (:class:`~nrp.api.cluster.RayPool`), shown with a progress bar.
Output:

- ``OUT/<name>/`` per trace (``<name>`` is the file name without ``.json``/``.json.gz``):
  ``result.json`` (status ``ok`` / ``no_program`` / ``error``, the input's SHA-256, the
  message) and the program and report files. Each folder is written under a temporary
  name and renamed into place: it is complete or absent, even if the batch is killed.
- ``OUT/errors.json``: one entry ``{"trace", "status", "error"}`` per trace without a
  program -- malformed traces name the place (``states[3].supporter: unknown id``),
  traces that do not ground say why.
- ``OUT/summary.json`` and ``OUT/summary.csv``: one row per trace; the table printed at the
  end groups them by product variant. With ``--simulate`` that table is the seed's Table
  4.1/4.2 analog (plan and task success per variant, :func:`nrp.sim.evaluate.table`).

**Resumption**: a trace whose folder has a ``result.json`` for the same input bytes
(SHA-256) and the same settings is not converted again; a changed file is. Traces that
failed are kept as failed unless ``--retry-failed``. A rerun over a finished folder starts
no worker at all.

A file name that is not a plain name (``[A-Za-z0-9][A-Za-z0-9._-]*``) or that collides with
another trace's folder name is an error entry; no file outside ``OUT`` is ever written.
"""

from __future__ import annotations

import csv
import json
import re
import time
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nrp.api import tasks
from nrp.api.pipeline import write_folder
from nrp.api.cluster import open_pool
from nrp.api.workers import TaskFailed, WorkerCrashed
from nrp.formats.errors import InputError
from nrp.sim.scene import list_scenes

__all__ = ["BatchSummary", "run_batch", "summary_table", "trace_files"]

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


@dataclass
class BatchSummary:
    """What a batch did: results of every trace (in file order), and the counts."""

    results: list[dict[str, Any]] = field(default_factory=list)
    converted: int = 0          # traces converted in this run
    skipped: int = 0            # traces already finished by an earlier run
    wall: float = 0.0           # seconds

    @property
    def programs(self) -> int:
        return sum(r["status"] == "ok" for r in self.results)

    @property
    def errors(self) -> list[dict[str, Any]]:
        return [{"trace": r["trace"], "status": r["status"], "error": r["error"]}
                for r in self.results if r["status"] != "ok"]


def trace_files(folder: str | Path) -> list[Path]:
    """The trace files at the top level of ``folder``, sorted by name."""
    return sorted(p for p in Path(folder).iterdir()
                  if p.is_file() and (p.name.endswith(".json") or p.name.endswith(".json.gz")))


def _name(path: Path) -> str:
    return path.name[:-len(".json.gz")] if path.name.endswith(".json.gz") else path.name[:-len(".json")]


def _finished(folder: Path, digest: str, settings: dict[str, Any], retry_failed: bool) -> dict[str, Any] | None:
    """The earlier result in ``folder`` if it is for the same input and settings (and kept)."""
    try:
        result = json.loads((folder / tasks.RESULT_FILE).read_text("utf-8"))
    except (OSError, ValueError):
        return None
    if result.get("sha256") != digest or result.get("settings") != settings:
        return None
    if retry_failed and result.get("status") != "ok":
        return None
    return result


def run_batch(folder: str | Path, scene: str, out: str | Path, *, workers: int = 2, simulate: bool = False,
              perturb_seeds: int = 0, max_candidates: int = 4, retry_failed: bool = False,
              progress: bool = True, ray: str | None = None) -> BatchSummary:
    """Convert every trace of ``folder`` for ``scene`` into ``out`` (see the module doc).

    ``ray``: ``None`` converts in a local :class:`~nrp.api.workers.WorkerPool` of ``workers``
    processes; ``"local"`` in a Ray instance started on this machine (``workers`` CPUs), and
    an address (``host:port``, ``"auto"``) on that running Ray cluster, one warm worker per
    CPU (:class:`~nrp.api.cluster.RayPool`). Either way the traces' bytes go to the workers
    and their folders come back: only this machine reads the input and writes ``out``.
    Raises ``ValueError`` for a folder without traces or an unknown scene.
    """

    folder, out = Path(folder), Path(out)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder")
    files = trace_files(folder)
    if not files:
        raise ValueError(f"{folder}: no traces (*.json, *.json.gz) at its top level")
    if scene not in list_scenes():
        raise ValueError(f"--scene {scene}: no such scene; known: {', '.join(list_scenes())}")
    out.mkdir(parents=True, exist_ok=True)
    settings = {"scene": scene, "simulate": simulate, "perturb_seeds": perturb_seeds if simulate else 0,
                "max_candidates": max_candidates if simulate else 0}
    t0 = time.perf_counter()
    summary = BatchSummary()
    results: dict[int, dict[str, Any]] = {}
    todo: list[tuple[int, Path, Path]] = []
    seen: dict[str, str] = {}
    for i, path in enumerate(files):
        name = _name(path)
        entry = {"trace": path.name, "status": "error", "settings": settings}
        if not NAME.fullmatch(name):
            results[i] = {**entry, "error": f"{path.name}: the name is not a plain file name "
                                            "([A-Za-z0-9][A-Za-z0-9._-]*): rename it"}
        elif name in seen:
            results[i] = {**entry, "error": f"{path.name}: its result folder {name}/ is taken by {seen[name]}"}
        else:
            seen[name] = path.name
            earlier = _finished(out / name, tasks.file_digest(path), settings, retry_failed)
            if earlier is not None:
                results[i] = earlier
                summary.skipped += 1
            else:
                todo.append((i, path, out / name))
    if todo:
        with open_pool(ray, min(workers, len(todo))) as pool, _bar(len(todo), progress) as advance:
            jobs = {pool.submit(tasks.convert_trace, name=path.name, data=path.read_bytes(), source=str(path),
                                scene=scene, simulate=simulate, perturb_seeds=perturb_seeds,
                                max_candidates=max_candidates, settings=settings).future: (i, path, dest)
                    for i, path, dest in todo}
            for future in as_completed(jobs):
                i, path, dest = jobs[future]
                try:
                    done = future.result()
                except (TaskFailed, WorkerCrashed) as exc:  # the worker itself failed: no folder
                    results[i] = {"trace": path.name, "status": "error", "error": f"{path.name}: {exc}",
                                  "settings": settings}
                else:
                    write_folder(dest, done["files"], atomic=True)
                    results[i] = done["result"]
                summary.converted += 1
                advance(path.name)
    summary.results = [results[i] for i in range(len(files))]
    summary.wall = time.perf_counter() - t0
    _write_json(out / "errors.json", summary.errors)
    _write_json(out / "summary.json", summary.results)
    _write_csv(out / "summary.csv", summary.results)
    return summary


def evaluate_folder(folder: str | Path, scene: str, pool: Any, *, perturb_seeds: int = 0, max_candidates: int = 4,
                    done: dict[str, Any] | None = None, progress: Any = None) -> list[Any]:
    """``nrp eval --ray``: :func:`nrp.synth.evaluate.evaluate_demos` with one task per
    demonstration in ``pool`` (:func:`nrp.api.cluster.open_pool`), rows in file-name order.

    ``done`` (file name → row) is kept, ``progress(row)`` is called for each new row as it
    comes back (in the order they finish). A demonstration that fails does not stop the others:
    after all ran, :class:`~nrp.formats.errors.InputError` names every one that failed.
    """
    from nrp.synth.evaluate import DemoResult

    done = dict(done or {})
    paths = sorted(Path(folder).glob("*.json"))
    rows: dict[str, Any] = {p.name: done[p.name] for p in paths if p.name in done}
    jobs = {pool.submit(tasks.evaluate_trace, name=p.name, data=p.read_bytes(), scene=scene,
                        perturb_seeds=perturb_seeds, max_candidates=max_candidates).future: p
            for p in paths if p.name not in rows}
    failed: list[str] = []
    for future in as_completed(jobs):
        path = jobs[future]
        try:
            row = DemoResult(**future.result())
        except (TaskFailed, WorkerCrashed) as exc:
            failed.append(f"{path}: {exc}")
            continue
        rows[path.name] = row
        if progress is not None:
            progress(row)
    if failed:
        raise InputError(str(folder), f"{len(failed)} of {len(paths)} demonstrations failed (the others are kept): "
                         + "; ".join(failed))
    return [rows[p.name] for p in paths]


class _bar:
    """A rich progress bar over the traces (or nothing); ``advance(name)`` after each."""

    def __init__(self, total: int, show: bool):
        self.total, self.show = total, show

    def __enter__(self):
        if not self.show:
            return lambda name: None
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.progress = Progress(TextColumn("converting"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                                 TextColumn("{task.fields[last]}"))
        self.task = self.progress.add_task("traces", total=self.total, last="")
        self.progress.start()
        return lambda name: self.progress.update(self.task, advance=1, last=name)

    def __exit__(self, *exc: object) -> None:
        if self.show:
            self.progress.stop()


def _write_json(path: Path, value: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(value, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)


CSV_FIELDS = ("trace", "status", "trace_id", "candidates", "attempts", "synth_time", "time", "error")


def _write_csv(path: Path, results: list[dict[str, Any]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for r in results:
            writer.writerow({k: r.get(k) for k in CSV_FIELDS})
    tmp.replace(path)


def summary_table(summary: BatchSummary) -> str:
    """The table printed at the end: per product variant, or Table 4.1/4.2 when simulated."""
    from nrp.synth.evaluate import DemoResult, table, variant_of

    rows = [r for r in summary.results if r.get("evaluation")]
    lines = []
    if rows:
        lines.append(table([DemoResult(**r["evaluation"]) for r in rows]))
        lines.append("")
    groups: dict[str, list[dict]] = {}
    for r in summary.results:   # variants by the demo file naming (scenario_variant_NN.json)
        unread = r["status"] == "error" and r.get("candidates") is None
        groups.setdefault("(unreadable)" if unread else variant_of(r["trace"]), []).append(r)
    lines.append(f"{'variant':<14} {'traces':>6} {'programs':>8} {'no program':>10} {'errors':>6} "
                 f"{'cands (mean)':>12} {'synth s (mean)':>14}")
    for variant, rs in sorted(groups.items()):
        read = [r for r in rs if r.get("candidates") is not None]
        cands = sum(r["candidates"] for r in read) / len(read) if read else 0.0
        secs = sum(r.get("synth_time") or 0.0 for r in read) / len(read) if read else 0.0
        lines.append(f"{variant:<14} {len(rs):>6} {sum(r['status'] == 'ok' for r in rs):>8} "
                     f"{sum(r['status'] == 'no_program' for r in rs):>10} {sum(r['status'] == 'error' for r in rs):>6} "
                     f"{cands:>12.1f} {secs:>14.2f}")
    total = len(summary.results)
    lines.append(f"\n{total} traces: {summary.programs} programs, {total - summary.programs} without "
                 f"(see errors.json); {summary.converted} converted now, {summary.skipped} already done; "
                 f"{summary.wall:.1f} s")
    return "\n".join(lines)

"""Evaluation of synthesized programs in the physics: the goal a program should reach, and
the seed's Table 4.1/4.2 analog over a folder of demonstrations.

::

    from nrp.synth.evaluate import goal_for, evaluate_demos
    goal = goal_for(program, scene)     # {"relation": "hangs_on", "object": salve_iri, "target": bar_iri}
    rows = evaluate_demos(kb, "examples/demos", scene)
    print(table(rows))

**Goal inference** (:func:`goal_for`) adds nothing to the program: it takes the *last*
subprogram whose task type leaves the product somewhere (:data:`GOAL_TASKS`: hanging,
putting into, placing, putting down, stacking, releasing), and the scene objects named in
that subprogram's provenance (its ``kb_facts`` lines ``"<demo object> -> <scene object>
(<types>)"``). The product is the object with a free joint in the MJCF; the target is the
other non-robot object. The relation follows from the *target* in the scene, not from the
task type: a thing with an ``nrp:Tip`` feature (a peg, a mounting bar) gives ``hangs_on``, a
container (a site ``<body>_interior`` or a type whose name contains ``Basket``/``Container``)
gives ``in``, anything else ``on``. So ``Transporting, Releasing`` over a basket is judged as
"in the basket" like ``PuttingInto``. A program without such a subprogram has no goal
(``None``): its executions count as failed tasks. So do those of a program whose goal
already holds in the reset scene (reported as ``goal holds before the run``): there the
check would say nothing about the program. (:mod:`nrp.synth.goal` has the rules; the
physics verification of :mod:`nrp.synth.synthesis` uses them too.)

**Evaluation** (:func:`evaluate_demo`): each demonstration is synthesized with
``all_programs=True`` (one program per candidate task sequence that grounds, the candidates
capped at ``max_candidates``); every program runs once per perturbation seed
once in the nominal world and once per perturbation seed ``0 .. perturb_seeds-1``. "Plan succ."
is grounded candidates / candidates considered, "task succ." executions whose goal holds /
executions. If none of the first ``max_candidates`` candidates grounds (unhanging in the lab,
where nothing hangs: the ExtractHoleFromPeg candidates come first), the demo is synthesized
once more without the cap and without ``all_programs``: its first grounded program is
executed, and "considered" is the candidates tried up to it. The scene is reset (and unperturbed) before each synthesis, since grounding reads
the current physics state.
"""
from __future__ import annotations

import csv
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from nrp.sim.render import save_view
from nrp.sim.skills.execute import run_program
from nrp.sim.skills.goals import check_goal
from nrp.sim.skills.perturb import unperturb
from nrp.synth.abstraction import abstract
from nrp.synth.goal import GOAL_TASKS, goal_for
from nrp.synth.neem import read_demonstration
from nrp.synth.synthesis import synthesize

__all__ = ["GOAL_TASKS", "Checkpoint", "DemoResult", "evaluate_demo", "evaluate_demos", "goal_for", "parse_goal", "plot", "render",
           "summarize", "table", "variant_of", "write_csv"]


def parse_goal(text: str, scene) -> dict[str, str]:
    """``"hangs_on:HealingSalve_0:ShelfMountingBar_0"`` -> a goal with the scene's IRIs."""
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"goal {text!r}: expected RELATION:OBJECT:TARGET, e.g. hangs_on:HealingSalve_0:ShelfMountingBar_0")
    relation, obj, target = parts
    for name in (obj, target):
        if scene.iri(name) not in scene.individuals:
            raise ValueError(f"goal {text!r}: {name!r} is not an individual of scene {scene.name!r}")
    return {"relation": relation, "object": scene.iri(obj), "target": scene.iri(target)}


def variant_of(path: str | Path) -> str:
    """The product variant of a demonstration file: the second ``_`` field of its name."""
    parts = Path(path).stem.split("_")
    return parts[1] if len(parts) > 1 else parts[0]


@dataclass
class DemoResult:
    """One demonstration's row of the evaluation."""

    demo: str
    variant: str
    scenario: str
    candidates: int             # candidate task sequences of the abstraction (uncapped)
    considered: int             # candidates synthesis tried (capped at max_candidates)
    grounded: int               # candidates that grounded to a program
    executions: int
    task_successes: int
    skill_successes: int        # executions whose every skill succeeded
    synth_time: float
    exec_time: float
    failures: list[str] = field(default_factory=list)   # "program k seed s: reason" (first few)

    @property
    def plan_success(self) -> float:
        return self.grounded / self.considered if self.considered else 0.0

    @property
    def task_success(self) -> float:
        return self.task_successes / self.executions if self.executions else 0.0


def evaluate_demo(kb, path: str | Path, scene, *, perturb_seeds: int = 0, max_candidates: int = 4,
                  max_failures: int = 5) -> DemoResult:
    """Synthesize all programs of one demonstration and execute them (module docs)."""
    path = Path(path)
    trace = read_demonstration(kb, path)
    unperturb(scene)
    scene.reset()
    t0 = time.perf_counter()
    result = synthesize(kb, trace, scene, all_programs=True, max_candidates=max_candidates)
    trace_id = result.report.trace_id
    total = len(abstract(kb, trace_id).candidates) if result.report.candidates >= max_candidates \
        else result.report.candidates
    considered, grounded = result.report.candidates, result.report.grounded_candidates
    if not result.programs and total > considered:
        # none of the first max_candidates grounds: the first program over all candidates
        unperturb(scene)
        scene.reset()
        result = synthesize(kb, trace, scene)
        tried = [a.candidate for a in result.report.attempts]
        considered, grounded = (max(tried) if tried else total), result.report.grounded_candidates
    t1 = time.perf_counter()
    seeds: list[int | None] = [None] + list(range(perturb_seeds))
    executions = successes = skills_ok = 0
    failures: list[str] = []
    for k, program in enumerate(result.programs):
        goal = goal_for(program, scene)
        unperturb(scene)
        scene.reset()
        vacuous = goal is not None and bool(check_goal(scene, goal))
        for seed in seeds:
            executions += 1
            if goal is None or vacuous:
                if len(failures) < max_failures:
                    failures.append(f"program {k} seed {seed}: " + ("no goal inferred" if goal is None else
                                                                    "goal holds before the run"))
                continue
            report = run_program(program, scene, perturb_seed=seed, goal=goal, record=False)
            skills_ok += report.success
            successes += bool(report.task_success)
            if not report.task_success and len(failures) < max_failures:
                why = f"{report.failed}: {report.skill_results[-1].reason}" if report.failed else report.goal.reason
                failures.append(f"program {k} seed {seed}: {why}")
    unperturb(scene)
    scene.reset()
    return DemoResult(path.name, variant_of(path), path.stem.split("_")[0], total, considered, grounded, executions, successes, skills_ok, t1 - t0,
                      time.perf_counter() - t1, failures)


def evaluate_demos(kb, folder: str | Path, scene, *, perturb_seeds: int = 0, max_candidates: int = 4,
                   progress=None, done: Mapping[str, DemoResult] | None = None) -> list[DemoResult]:
    """:func:`evaluate_demo` for every ``*.json`` at the top level of ``folder`` (sorted).

    ``done`` maps demo file names to rows evaluated before (:class:`Checkpoint`), which are
    kept instead of evaluated again; ``progress(row)`` is called for each new row as it is done::

        rows = evaluate_demos(kb, "examples/demos", scene, done=checkpoint.load(), progress=checkpoint.add)
    """
    rows = []
    for path in sorted(Path(folder).glob("*.json")):
        if done and path.name in done:
            rows.append(done[path.name])
            continue
        row = evaluate_demo(kb, path, scene, perturb_seeds=perturb_seeds, max_candidates=max_candidates)
        rows.append(row)
        if progress:
            progress(row)
    return rows


class Checkpoint:
    """The rows of one :func:`evaluate_demos` run, saved after each demonstration in a JSON file
    (``OUT/eval.partial.json``), so that an interrupted evaluation resumes where it stopped.

    A row is reused only for a demonstration file of the same name and content (sha256) under
    the same ``settings`` (the folder, scene, seeds, candidates); others are evaluated again::

        checkpoint = Checkpoint(Path("eval_out/eval.partial.json"), folder, settings)
        rows = evaluate_demos(kb, folder, scene, done=checkpoint.load(), progress=checkpoint.add)
        checkpoint.clear()
    """

    def __init__(self, path: str | Path, folder: str | Path, settings: Mapping[str, Any]) -> None:
        import json

        self.path, self.folder = Path(path), Path(folder)
        self.settings = json.loads(json.dumps(dict(settings)))
        self._rows: dict[str, dict[str, Any]] = {}

    def _digest(self, name: str) -> str:
        import hashlib

        return hashlib.sha256((self.folder / name).read_bytes()).hexdigest()

    def load(self) -> dict[str, DemoResult]:
        """The rows saved by an earlier run with these settings whose demonstrations are unchanged."""
        import json

        if not self.path.exists():
            return {}
        saved = json.loads(self.path.read_text(encoding="utf-8"))
        if saved.get("settings") != self.settings:
            return {}
        self._rows = {name: entry for name, entry in saved.get("rows", {}).items()
                      if (self.folder / name).is_file() and entry.get("sha256") == self._digest(name)}
        return {name: DemoResult(**entry["row"]) for name, entry in self._rows.items()}

    def add(self, row: DemoResult) -> None:
        """Save one more row (the file is replaced atomically)."""
        import json

        self._rows[row.demo] = {"sha256": self._digest(row.demo), "row": asdict(row)}
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps({"settings": self.settings, "rows": self._rows}, indent=1) + "\n", encoding="utf-8")
        tmp.replace(self.path)

    def count(self) -> int:
        """How many rows are saved."""
        return len(self._rows)

    def clear(self) -> None:
        """Delete the file (once the evaluation's results are written)."""
        self.path.unlink(missing_ok=True)


def summarize(rows: Iterable[DemoResult]) -> list[dict[str, Any]]:
    """Per product variant: # demos, # candidates (mean), plan succ., task succ."""
    groups: dict[str, list[DemoResult]] = {}
    for r in rows:
        groups.setdefault(r.variant, []).append(r)
    out = []
    for variant, rs in sorted(groups.items()):
        considered = sum(r.considered for r in rs)
        executions = sum(r.executions for r in rs)
        out.append({"variant": variant, "demos": len(rs), "candidates": sum(r.candidates for r in rs) / len(rs),
                    "grounded": sum(r.grounded for r in rs), "considered": considered,
                    "plan_success": sum(r.grounded for r in rs) / considered if considered else 0.0,
                    "task_successes": sum(r.task_successes for r in rs), "executions": executions,
                    "task_success": sum(r.task_successes for r in rs) / executions if executions else 0.0})
    return out


def table(rows: Iterable[DemoResult]) -> str:
    """The per-variant table as text."""
    lines = [f"{'variant':<14} {'# demos':>7} {'# cands (mean)':>15} {'plan succ.':>16} {'task succ.':>16}"]
    for s in summarize(rows):
        lines.append(f"{s['variant']:<14} {s['demos']:>7} {s['candidates']:>15.1f} "
                     f"{s['grounded']:>4}/{s['considered']:<4} {s['plan_success']:>5.0%} "
                     f"{s['task_successes']:>4}/{s['executions']:<4} {s['task_success']:>5.0%}")
    return "\n".join(lines)


CSV_FIELDS = ("demo", "variant", "scenario", "candidates", "considered", "grounded", "plan_success", "executions",
              "task_successes", "task_success", "skill_successes", "synth_time", "exec_time", "failures")


def write_csv(rows: Iterable[DemoResult], path: str | Path) -> None:
    """One row per demonstration."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        for r in rows:
            d: Mapping[str, Any] = asdict(r)
            w.writerow({**{k: d[k] for k in CSV_FIELDS if k in d}, "plan_success": round(r.plan_success, 4),
                        "task_success": round(r.task_success, 4), "synth_time": round(r.synth_time, 2),
                        "exec_time": round(r.exec_time, 2), "failures": " | ".join(r.failures)})


def plot(rows: Iterable[DemoResult], path: str | Path, title: str = "") -> None:
    """A bar plot of plan and task success per product variant (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    summary = summarize(rows)
    x = np.arange(len(summary))
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(x - 0.2, [s["plan_success"] * 100 for s in summary], 0.4, label="plan succ.")
    ax.bar(x + 0.2, [s["task_success"] * 100 for s in summary], 0.4, label="task succ. (simulation)")
    ax.set_xticks(x, [f"{s['variant']}\n({s['demos']} demos)" for s in summary])
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 125)                                 # room above the bars for the legend
    ax.set_yticks(range(0, 101, 20))
    ax.legend(loc="upper center", ncol=2, frameon=False)
    ax.set_title(title or "synthesized programs per product variant")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def render(scene, path: str | Path, focus: str | None = None, width: int = 480, height: int = 360) -> None:
    """Write an image of the scene's current state: the workcell overview beside a close-up that
    follows ``focus`` (the product: a body or an individual's local name or IRI; the gripper
    if ``None``), with :func:`nrp.sim.render.save_view`.

    MuJoCo picks its GL backend when it is first imported: set ``MUJOCO_GL`` (``osmesa`` or
    ``egl``) before that (``nrp run --render`` does)."""
    save_view(scene, path, focus, width=width, height=height)

"""Demonstration to program, the same way for the command line, the HTTP service and batch conversion.

:func:`make_program` runs synthesis (:func:`nrp.synth.synthesis.synthesize`) with the
options a user chose (:class:`SynthesisOptions`) and, with ``plan="dgpmp2"``, plans every
``move_to_point`` of the program with DGPMP2-ND (:mod:`nrp.shadow.planned_motion`), pulled
toward the demonstrated hand paths by ``demo_weight``. :func:`write_outcome` writes what
came out to a folder, as every caller does::

    from nrp.api.pipeline import SynthesisOptions, make_program, write_outcome
    from nrp.sim.scene import load_scene
    from nrp.synth.neem import read_demonstration

    trace = read_demonstration(kb, "examples/demos/hang_healingsalve_00.json")
    outcome = make_program(kb, trace, load_scene(kb, "lab"), SynthesisOptions(plan="dgpmp2"))
    write_outcome(outcome, "out/")        # program.json, program.txt, report.json, report.txt
    outcome.program, outcome.reason       # the first program (or None) and, if None, why

:func:`write_outcome` with ``atomic=True`` builds the folder beside its place and renames it
in (``nrp batch``: a folder is complete or absent).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from nrp.formats.errors import InputError
from nrp.formats.program import Program
from nrp.formats.program_text import to_text
from nrp.formats.trace import Trace
from nrp.kb.bridge import KnowledgeBase
from nrp.sim.scene import Scene
from nrp.synth.neem import default_tolerances
from nrp.synth.synthesis import SynthesisReport, synthesize

__all__ = ["Outcome", "SynthesisOptions", "make_program", "outcome_files", "replace_folder", "write_folder",
           "write_outcome"]

PLANS = ("straight", "dgpmp2")


@dataclass(frozen=True)
class SynthesisOptions:
    """How to synthesize: what the CLI's options, a service request's fields and a batch's
    settings say.

    Args:
        all_programs: one program per candidate task sequence that grounds, not just the first.
        max_candidates: candidate task sequences to try at most.
        plan: ``"straight"`` (motions as grounding checked them) or ``"dgpmp2"`` (every
            ``move_to_point`` planned around the obstacles, the path written into the program).
        demo_weight: with ``dgpmp2``, how strongly the plans follow the demonstrated hand paths
            (0: not at all).
        verify: emit a program only once it succeeds in the scene's physics (each task run as
            it is grounded, the next grounded on the physics' state; :mod:`nrp.synth.synthesis`).
        verify_seeds: the verified program must also succeed perturbed by seeds ``0 .. N-1``.
        tolerances: ``(name, seconds)`` pairs overriding the knowledge base's timing tolerances
            (:class:`nrp.formats.timeline.Tolerances` fields) for the demonstration's NEEM.
    """

    all_programs: bool = False
    max_candidates: int = 200
    plan: Literal["straight", "dgpmp2"] = "straight"
    demo_weight: float = 0.0
    verify: bool = True
    verify_seeds: int = 0
    tolerances: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.plan not in PLANS:
            raise InputError("plan", f"unknown plan {self.plan!r} (expected one of {', '.join(PLANS)})")
        if self.max_candidates < 1:
            raise InputError("max_candidates", f"{self.max_candidates}: at least 1")
        if self.demo_weight < 0:
            raise InputError("demo_weight", f"{self.demo_weight}: not negative")
        if self.verify_seeds < 0:
            raise InputError("verify_seeds", f"{self.verify_seeds}: not negative")

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class Outcome:
    """What :func:`make_program` made: the programs (first = best), the synthesis report, and the
    motion plans when the program's motions were planned."""

    programs: list[Program]
    report: SynthesisReport
    options: SynthesisOptions
    plans: list[Any] = field(default_factory=list)

    @property
    def program(self) -> Program | None:
        return self.programs[0] if self.programs else None

    @property
    def reason(self) -> str:
        """Why there is no program ("" when there is one)."""
        return "" if self.programs else self.report.no_program_reason()


def make_program(kb: KnowledgeBase, trace: Trace, scene: Scene, options: SynthesisOptions = SynthesisOptions()
                 ) -> Outcome:
    """Synthesize ``trace``'s program for ``scene`` with ``options`` (see the module docstring)."""
    tolerances = default_tolerances(kb, **dict(options.tolerances)) if options.tolerances else None
    result = synthesize(kb, trace, scene, all_programs=options.all_programs, max_candidates=options.max_candidates,
                        verify=options.verify, verify_seeds=tuple(range(options.verify_seeds)), tolerances=tolerances)
    outcome = Outcome(list(result.programs), result.report, options)
    if options.plan == "dgpmp2" and outcome.programs:
        from nrp.shadow.planned_motion import hand_paths, plan_program
        from nrp.shadow.planner import PlannerConfig

        config, demos = PlannerConfig(restarts=2), None
        if options.demo_weight > 0:      # pull the motions toward the demonstrated hand paths
            config = dataclasses.replace(config, sigma_demo=config.sigma_demo / options.demo_weight ** 0.5)
            demos = hand_paths(outcome.programs[0], trace)
        planned, outcome.plans = plan_program(outcome.programs[0], scene, config, demos=demos, fit=True)
        outcome.programs[0] = planned
    return outcome


def outcome_files(outcome: Outcome | None) -> dict[str, str]:
    """The files of an outcome by name: ``report.json``, ``report.txt`` and each program as
    ``program.json``/``.txt`` (``program_2.json``, ... for the others); none without one."""
    if outcome is None:
        return {}
    files = {"report.json": json.dumps(outcome.report.to_json(), indent=2) + "\n",
             "report.txt": outcome.report.text() + "\n"}
    for i, program in enumerate(outcome.programs):
        stem = "program" if i == 0 else f"program_{i + 1}"
        files[f"{stem}.json"] = program.to_json_text()
        files[f"{stem}.txt"] = to_text(program)
    return files


def write_outcome(outcome: Outcome | None, folder: str | Path, *, atomic: bool = False,
                  extra: dict[str, str] | None = None) -> Path:
    """Write :func:`outcome_files` and ``extra`` (more file names and their text) into ``folder``
    (:func:`write_folder`)."""
    return write_folder(folder, {**outcome_files(outcome), **(extra or {})}, atomic=atomic)


def write_folder(folder: str | Path, files: dict[str, str], *, atomic: bool = False) -> Path:
    """Write ``files`` (name -> text) into ``folder``, created if missing. With ``atomic`` the
    folder is built beside its place and renamed in: it is complete or absent, and an
    existing one is replaced only once the new one is complete."""
    folder = Path(folder)
    target = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent)) if atomic else folder
    target.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (target / name).write_text(text, encoding="utf-8")
    if atomic:
        replace_folder(target, folder)
    return folder


def replace_folder(new: Path, old: Path) -> None:
    """Put the finished folder ``new`` in the place of ``old`` (renames; an existing ``old`` goes)."""
    previous = None
    if old.exists():
        previous = old.with_name(f".{old.name}.{os.getpid()}.old")
        os.replace(old, previous)
    os.replace(new, old)
    if previous is not None:
        shutil.rmtree(previous, ignore_errors=True)

"""The ``nrp`` command line.

Usage::

    nrp query "subclass_of(shop:'HealingSalve', C)"      # a table of answers
    nrp query --json "instance_of(X, shop:'Product')"   # the products of every scene (--scene lab: one)
    nrp console                                          # SWI-Prolog toplevel with the KB and the scenes
    nrp kb check                                         # HermiT consistency check
    nrp kb import-soma ~/soma                            # use the real SOMA + DUL
    nrp record --scenario hang --seed 7 -o demo.json     # a MuJoCo demonstration
    nrp neem export demo.json -o neem.ttl                # a trace's NEEM as Turtle / JSON-LD
    nrp neem ingest examples/demos/*.json                # check traces, build NEEMs
    nrp abstract demo.json [--json] [--max N]            # candidate task sequences + explanations
    nrp synth demo.json --scene lab -o out/              # a program for the lab workcell
    nrp run program.json --scene lab [--perturb 3] [--render out.png]   # execute it in MuJoCo (--scene blade: the
                                                         # assistant's cell, --perturb its seed)
    nrp eval examples/demos --scene lab -o out/          # synthesize + execute every demo: table, CSV, plot
    nrp batch examples/demos --scene lab -o out/ --workers 2   # convert every trace, resumable
    nrp serve [--port 8000] [--data DIR] [--token T]     # the HTTP API (docs at /docs)
    nrp assist [-o out/] [--script answers.txt] [--save state.json] [--resume state.json]   # the dialogue assistant
    nrp shadow collect -n 500 -o out/spiral.npz          # executions in the MuJoCo peg cell (sampled parameters)
    nrp shadow train out/spiral.npz -o out/models        # a shadow skill per skill of the data
    nrp shadow train out/spiral.npz -o out/models --adapter _program   # then the program-level adapter
    nrp shadow eval out/models out/held_out.npz --plot out/eval.png
    nrp optimize program.json --objective fail+cycle -o optimized.json --models out/models   # SPI
    nrp optimize program.json --trajectories --scene lab -o optimized.json   # SPI-DP over planned motions

Each subcommand is a small function ``cmd_<name>(args) -> int`` (the exit
code); errors that users can fix print one line to stderr and exit 2. Output
files must go into existing folders (checked before a command runs, see
:func:`check_outputs`); output folders are created.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shlex
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from nrp.api.machine import free_cores, retain_freed_memory, torch_threads
from nrp.formats.errors import InputError, NrpError
from nrp.formats.namespaces import curie
from nrp.kb.bridge import ONTOLOGY_DIR, PROLOG_DIR, KnowledgeBase, PrologError, config_path, soma_dir_setting


class UsageError(InputError):
    """A mistake the user can fix; printed as one line, exit status 2."""

    def __init__(self, message: str):
        super().__init__("", message)


class Interrupted(Exception):
    """Ctrl-C in a long run: the message (one line) says what was kept and how to resume; exit 130."""


def resume_command(args: argparse.Namespace) -> str:
    """The command line that ran ``args`` (rerunning it resumes an interrupted run)::

        resume_command(args)        # "nrp shadow collect -n 1000 -o out/spiral.npz"
    """

    return shlex.join(["nrp", *args.argv])


# ---------------------------------------------------------------- query / console
def _scene_options(parser: argparse.ArgumentParser) -> None:
    """``--scene NAME`` (repeatable) and ``--no-scenes``: which scene maps a KB command loads."""
    parser.add_argument("--scene", action="append", metavar="NAME",
                        help="load this scene's map (a name in sim/scenes/ or a path to its .xml/.ttl) into graph "
                             "scene/<name>; repeatable (default: every scene)")
    parser.add_argument("--no-scenes", action="store_true", help="load no scene map")


def load_scenes(kb, args: argparse.Namespace) -> list:
    """Load the scene maps :func:`_scene_options` selected into ``kb`` (each checked against its
    MJCF and the KB, see :func:`nrp.sim.scene.load_scene`) and return the scenes::

        with KnowledgeBase() as kb:
            load_scenes(kb, args)           # every scene of sim/scenes/ unless --scene / --no-scenes
    """
    from nrp.sim.scene import SceneError, list_scenes, load_scene

    if args.no_scenes and args.scene:
        raise UsageError("--scene and --no-scenes: give one or the other")
    scenes = []
    for name in [] if args.no_scenes else (args.scene or list_scenes()):
        try:
            scenes.append(load_scene(kb, name))
        except SceneError as exc:
            raise UsageError(str(exc)) from None
    return scenes


def cmd_query(args: argparse.Namespace) -> int:

    with KnowledgeBase(timeout=args.timeout) as kb:
        load_scenes(kb, args)
        try:
            answers, truncated = kb.query_page(args.goal, max_answers=args.max)
        except PrologError as exc:
            if args.json:
                print(json.dumps({"error": {"type": exc.type, "message": exc.message}}))
            else:
                print(f"error: {exc.message}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps({"answers": answers, "truncated": truncated}, indent=2))
        return 0 if answers else 1
    print_answers(answers, truncated, full_iris=args.full_iris)
    return 0 if answers else 1


def print_answers(answers: list[dict], truncated: bool, *, full_iris: bool = False) -> None:
    """Print answers as a table (rich), ``true.``/``false.`` for goals without variables."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if not answers:
        console.print("false.")
        return
    columns = list(answers[0])
    if not columns:
        console.print("true.")
        return

    def show(value: object) -> str:
        if isinstance(value, str):
            return value if full_iris else curie(value)
        if value is None:
            return "_"
        return json.dumps(value)

    table = Table(*columns)
    for answer in answers:
        table.add_row(*(show(answer[c]) for c in columns))
    console.print(table)
    more = " (more exist: raise --max)" if truncated else ""
    console.print(f"{len(answers)} answer{'s' if len(answers) != 1 else ''}{more}")


def cmd_console(args: argparse.Namespace) -> int:
    """``nrp console``: SWI-Prolog's toplevel on ``console.pl``, given the checked scene maps as
    ``scene/<name>=<file.ttl>`` arguments (console.pl loads them)."""

    swipl = shutil.which("swipl")
    if swipl is None:
        raise UsageError("swipl is not on PATH: run scripts/install.sh")
    with KnowledgeBase() as kb:
        scenes = load_scenes(kb, args)
    argv = [swipl, "-q", str(PROLOG_DIR / "console.pl"), *(f"{s.graph}={s.ttl_path.resolve()}" for s in scenes)]
    soma = args.soma_dir or soma_dir_setting()
    env = dict(os.environ)
    if soma:
        env["NRP_SOMA_DIR"] = str(Path(soma).resolve())
    os.execvpe(swipl, argv, env)
    return 0  # not reached


# ------------------------------------------------------------------------- kb
def cmd_kb_check(args: argparse.Namespace) -> int:
    from nrp.kb.consistency import check_consistency

    report = check_consistency(soma_dir=args.soma_dir)
    print(report.summary())
    return 0 if report.ok else 1


def cmd_kb_import_soma(args: argparse.Namespace) -> int:

    folder = Path(args.dir).expanduser().resolve()
    missing = [n for n in ("SOMA.owl", "DUL.owl") if not (folder / n).is_file()]
    if missing:
        raise UsageError(f"{folder}: missing {', '.join(missing)} (download them first, see README)")
    with KnowledgeBase(soma_dir=folder) as kb:
        graphs = kb.graphs()
        n_classes = kb.query_one("aggregate_all(count, is_class(_), N)")["N"]
    config = config_path()
    config.parent.mkdir(parents=True, exist_ok=True)
    settings = json.loads(config.read_text()) if config.exists() else {}
    settings["soma_dir"] = str(folder)
    config.write_text(json.dumps(settings, indent=2) + "\n")
    print(f"loaded {graphs.get('ontology/soma', 0)} SOMA and {graphs.get('ontology/dul', 0)} DUL triples, "
          f"{n_classes} classes; nrp now uses them (setting saved in {config})")
    return 0


def cmd_kb_use_upper(args: argparse.Namespace) -> int:
    config = config_path()
    if config.exists():
        settings = json.loads(config.read_text())
        settings.pop("soma_dir", None)
        config.write_text(json.dumps(settings, indent=2) + "\n")
    print(f"nrp now uses its bundled upper module ({ONTOLOGY_DIR / 'upper.ttl'})")
    return 0


# ----------------------------------------------------------------------- neem
def cmd_neem_export(args: argparse.Namespace) -> int:
    from nrp.formats.trace import TraceError
    from nrp.formats.trace_reader import read_trace
    from nrp.synth import neem

    with KnowledgeBase() as kb:
        try:
            trace = read_trace(args.trace, known_class=neem.known_class_checker(kb))
        except TraceError as exc:
            raise UsageError(str(exc)) from None
    try:
        out = neem.export(trace, args.output)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote the NEEM of {trace.id!r} to {out}")
    return 0


def cmd_neem_ingest(args: argparse.Namespace) -> int:
    from nrp.synth import neem

    with KnowledgeBase() as kb:
        graphs, errors = neem.ingest_batch(kb, args.traces)
        for exc in errors:
            print(f"rejected: {exc}", file=sys.stderr)
        for graph in graphs:
            print(f"{graph}: {kb.graphs()[graph]} triples")
        if args.save:
            kb.save(args.save)
            print(f"saved the knowledge base to {args.save}")
    return 0 if not errors else 1


# ------------------------------------------------------------------- abstract
TOLERANCE_NAMES = ("contact_gap", "support_gap", "containment_gap", "grasp_gap", "lag")


def _tolerance_overrides(items: Sequence[str] | None) -> dict[str, float]:
    """``["lag=0.2", "grasp_gap=0"]`` -> ``{"lag": 0.2, "grasp_gap": 0.0}`` (``--tolerance``)."""
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or name not in TOLERANCE_NAMES:
            raise UsageError(f"--tolerance {item}: expected NAME=SECONDS, NAME one of {', '.join(TOLERANCE_NAMES)}")
        try:
            out[name] = float(value)
        except ValueError:
            raise UsageError(f"--tolerance {item}: {value!r} is not a number of seconds") from None
        if not (out[name] >= 0 and out[name] != float("inf")):
            raise UsageError(f"--tolerance {item}: a tolerance is a finite number of seconds, not negative")
    return out


def cmd_abstract(args: argparse.Namespace) -> int:
    from nrp.formats.trace import TraceError
    from nrp.synth import neem
    from nrp.synth.abstraction import abstract

    with KnowledgeBase() as kb:
        tolerances = neem.default_tolerances(kb, **_tolerance_overrides(args.tolerance))
        try:
            graph = neem.ingest(kb, args.trace, tolerances)
        except TraceError as exc:
            raise UsageError(str(exc)) from None
        result = abstract(kb, graph.split("/", 1)[1], max_candidates=args.max)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        print(result.explain())
    return 1 if result.failure else 0


# ---------------------------------------------------------------------- synth
def cmd_synth(args: argparse.Namespace) -> int:
    from nrp.api.pipeline import SynthesisOptions, make_program, write_outcome
    from nrp.sim.scene import load_scene
    from nrp.synth.neem import read_demonstration

    out = Path(args.output)
    options = SynthesisOptions(all_programs=args.all, plan=args.plan, demo_weight=args.demo_weight,
                               max_candidates=args.max_candidates, verify=not args.no_verify,
                               verify_seeds=args.verify_seeds,
                               tolerances=tuple(sorted(_tolerance_overrides(args.tolerance).items())))
    with KnowledgeBase() as kb:
        scene = load_scene(kb, args.scene)
        outcome = make_program(kb, read_demonstration(kb, args.trace), scene, options)
    write_outcome(outcome, out)
    report = outcome.report
    if outcome.program is None:
        print(f"no program: {outcome.reason} (see {out / 'report.txt'})", file=sys.stderr)
        return 1
    subs = ", ".join(sp.name for sp in outcome.program.subprograms)
    print(f"wrote {out / 'program.json'} and program.txt ({subs}); {len(report.attempts)} attempts, "
          f"{report.timings['total']:.2f} s; report in {out / 'report.txt'}")
    for plan in outcome.plans:
        state = "planned" if plan.feasible else "NOT planned (straight-line fallback)"
        print(f"  {plan.path}: {state}, {plan.iterations} iterations, clearance {plan.clearance * 1000:.1f} mm; "
              f"executed: {plan.reason}")
    return 0


# ------------------------------------------------------------------- run / eval
def cmd_run(args: argparse.Namespace) -> int:
    from nrp.formats.program import Program
    from nrp.formats.values import ProgramError
    if args.render:
        os.environ.setdefault("MUJOCO_GL", "osmesa")   # before mujoco is imported
    from nrp.sim.scene import SceneError, load_scene
    from nrp.sim.skills.execute import run_program
    from nrp.synth.evaluate import goal_for, parse_goal, render

    try:
        program = Program.load(args.program)
    except (OSError, ValueError, ProgramError) as exc:
        raise UsageError(f"{args.program}: {exc}") from None
    if args.scene == "blade":                     # the assistant's surface-treatment cell, built in code
        from nrp.sim.cells.blade import BladeCell
        from nrp.synth.assist.program import run_treatment

        result = run_treatment(program, BladeCell(args.perturb or 0))
        print(json.dumps(result))
        return 0 if result["success"] else 1
    with KnowledgeBase() as kb:
        try:
            scene = load_scene(kb, args.scene)
        except SceneError as exc:
            raise UsageError(str(exc)) from None
        try:
            goal = parse_goal(args.goal, scene) if args.goal else goal_for(program, scene)
            report = run_program(program, scene, perturb_seed=args.perturb, goal=goal, record=False)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if goal is None:
        print("no goal given or inferred from the program: task success is not checked")
    else:
        short = lambda iri: iri.rsplit("#", 1)[-1]  # noqa: E731
        print(f"goal: {short(goal['object'])} {goal['relation']} {short(goal['target'])}")
    print(report.summary())
    if args.render:
        render(scene, args.render, focus=goal["object"] if goal else None)   # the product in the close-up
        print(f"wrote {args.render} (workcell | close-up)")
    return 0 if report.success and report.task_success is not False else 1


def cmd_eval(args: argparse.Namespace) -> int:
    """``nrp eval``: each demonstration's row is saved as it is done in ``OUT/eval.partial.json``
    (:class:`nrp.sim.evaluate.Checkpoint`); after Ctrl-C the same command resumes from there."""

    from nrp.api.batch import evaluate_folder
    from nrp.api.cluster import open_pool
    from nrp.sim.scene import SceneError, load_scene
    from nrp.synth.evaluate import Checkpoint, evaluate_demos, plot, table, write_csv

    folder = Path(args.folder)
    if not folder.is_dir() or not any(folder.glob("*.json")):
        raise UsageError(f"{folder}: no demonstrations (*.json) at its top level")
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = Checkpoint(out / "eval.partial.json", folder, {
        "folder": str(folder.resolve()), "scene": args.scene, "perturb_seeds": args.perturb_seeds,
        "max_candidates": args.max_candidates})
    done = checkpoint.load()
    total = len(list(folder.glob("*.json")))
    if done:
        print(f"resuming: {len(done)} of {total} demos done in {checkpoint.path}", flush=True)
    t0 = time.perf_counter()

    def progress(row) -> None:
        checkpoint.add(row)
        print(f"{row.demo:<32} cands {row.candidates:>3} (tried {row.considered}), grounded {row.grounded}, "
              f"task {row.task_successes}/{row.executions}  [{row.synth_time:.1f} s + {row.exec_time:.1f} s]",
              flush=True)

    try:
        with KnowledgeBase() as kb:
            try:
                scene = load_scene(kb, args.scene)
            except SceneError as exc:
                raise UsageError(str(exc)) from None
            if args.ray is None:
                rows = evaluate_demos(kb, folder, scene, perturb_seeds=args.perturb_seeds,
                                      max_candidates=args.max_candidates, progress=progress, done=done)
        if args.ray is not None:                    # one task per demonstration on warm Ray workers
            with open_pool(args.ray, _workers(args)) as pool:
                rows = evaluate_folder(folder, args.scene, pool, perturb_seeds=args.perturb_seeds,
                                       max_candidates=args.max_candidates, done=done, progress=progress)
    except KeyboardInterrupt:
        kept = checkpoint.count()
        raise Interrupted(f"interrupted: kept the results of {kept} of {total} demos in {checkpoint.path}; "
                          f"resume with: {resume_command(args)}" if kept else
                          f"interrupted before the first demo was done; rerun: {resume_command(args)}") from None
    wall = time.perf_counter() - t0
    write_csv(rows, out / "eval.csv")
    plot(rows, out / "eval.png", title=f"{folder.name} in scene {args.scene}")
    checkpoint.clear()
    print()
    print(table(rows))
    print(f"\n{len(rows)} demos in {wall:.0f} s; wrote {out / 'eval.csv'} and {out / 'eval.png'}")
    return 0


def _write(path: Path, text: str) -> None:
    """Write a file atomically (a reader never sees half of it)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


# --------------------------------------------------------------------- record
def cmd_record(args: argparse.Namespace) -> int:
    from nrp.sim.demo.record import RecordingError, main_record

    if args.realistic is None and args.scenario is None:
        raise UsageError("record: give --scenario (or --realistic SEED)")
    if args.realistic is not None and (args.interrupt or args.glitch):
        raise UsageError("record: --realistic draws its own disturbances; no --interrupt or --glitch with it")
    try:
        if args.realistic is not None:
            from nrp.sim.demo.realistic import main_realistic
            trace = main_realistic(args.realistic, args.output, args.scenario)
        else:
            trace = main_record(args.scenario, args.seed, args.output, interrupt=args.interrupt, glitch=args.glitch)
    except RecordingError as exc:
        print(f"nrp: the demonstration failed in the physics: {exc}", file=sys.stderr)
        return 1
    kinds = ", ".join(f"{s['type']}" for s in trace["states"] if s["type"] != "contact")
    print(f"wrote {args.output}: {trace['id']}, {len(trace['states'])} states ({kinds}, and contacts)")
    return 0


# ------------------------------------------------------------- shadow / optimize
def _progress_bar(description: str, total: int):
    """A rich progress bar (a context manager) and its ``advance(done, info)`` callback."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TextColumn("{task.fields[info]}"), transient=False)
    task = bar.add_task(description, total=total, info="")

    def advance(done: int, info: str = "") -> None:
        bar.update(task, completed=done, info=info)

    return bar, advance


def _pair(text: str, what: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{what}: expected two numbers 'X,Y' (metres), got {text!r}") from None
    return a, b


def _boxes(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    boxes = {}
    for item in items:
        path, _, bounds = item.partition("=")
        try:
            lo, hi = (float(v) for v in bounds.split(":"))
        except ValueError:
            raise UsageError(f"--box {item!r}: expected PATH=LO:HI, e.g. peg/search.vel=0.005:0.05") from None
        boxes[path] = (lo, hi)
    return boxes


def _resumed(checkpoint, n: int) -> dict:
    """The executions a :class:`nrp.shadow.collect.Checkpoint` kept of ``n`` (said when any)."""
    try:
        done = checkpoint.load()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if done:
        print(f"resuming: {len(done)} of {n} executions done in {checkpoint.folder}")
    return done


def cmd_shadow_collect(args: argparse.Namespace) -> int:
    """``nrp shadow collect``: executions are saved as they finish in ``OUTPUT.partial/``
    (:class:`nrp.shadow.collect.Checkpoint`); after Ctrl-C the same command resumes from there.
    With ``--scene`` the program runs in that scene (:func:`_collect_in_scene`), else in the peg cell."""
    from nrp.formats.program import Program
    from nrp.formats.values import ProgramError
    from nrp.shadow.collect import (SEARCH_PARAMS, Checkpoint, HoleDistribution, collect, peg_search_program,
                                    save_executions)

    if args.program_file and args.program:
        raise UsageError("give the program once: as PROGRAM or as --program")
    args.program = args.program_file or args.program
    if args.scene:
        return _collect_in_scene(args)
    scene_only = [flag for flag, value in (("--perturb", args.perturb), ("--held-out", args.held_out),
                                           ("--freeze", args.freeze), ("--ray", args.ray)) if value]
    if scene_only:
        raise UsageError(f"{', '.join(scene_only)} need --scene: the peg cell's variation is --hole-mean/--hole-sigma")
    try:
        program = Program.load(args.program) if args.program else peg_search_program()
    except (OSError, ProgramError) as exc:
        raise UsageError(f"{args.program}: {exc}") from None
    holes = HoleDistribution(_pair(args.hole_mean, "--hole-mean"), _pair(args.hole_sigma, "--hole-sigma"))
    vary, box = list(args.vary or SEARCH_PARAMS), _boxes(args.box)
    out = Path(args.output)
    checkpoint = Checkpoint(out.with_name(out.name + ".partial"), {
        "program": program.to_json(), "n": args.n, "seed": args.seed, "vary": vary, "box": box,
        "hole_mean": list(holes.mean), "hole_sigma": list(holes.sigma)}, program)
    done = _resumed(checkpoint, args.n)
    bar, advance = _progress_bar("executions", args.n)
    try:
        with bar:
            runs = collect(program, args.n, vary=vary, box=box, holes=holes, seed=args.seed, workers=args.workers,
                           done=done, finished=checkpoint.add, progress=lambda done, n: advance(done))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        kept = checkpoint.count()
        raise Interrupted(f"interrupted: kept {kept} of {args.n} executions in {checkpoint.folder}; "
                          f"resume with: {resume_command(args)}" if kept else
                          f"interrupted before the first execution finished; rerun: {resume_command(args)}") from None
    out = save_executions(out, runs, program=program.to_json(), cell="peg", seed=args.seed,
                          hole_mean=list(holes.mean), hole_sigma=list(holes.sigma), box=box)
    checkpoint.clear()
    ok = sum(r.success for r in runs)
    print(f"wrote {out}: {len(runs)} executions of {program.name} ({ok} succeeded), "
          f"{sum(len(r.results) for r in runs)} skill trajectories")
    return 0


def _collect_in_scene(args: argparse.Namespace) -> int:
    """``nrp shadow collect PROGRAM --scene SCENE``: executions of a (synthesized) program in its
    scene under ``--perturb``, saved as they finish; ``--held-out N`` makes N more, on worlds of
    their own, in ``<output>.held_out.npz``."""
    from nrp.formats.program import Program
    from nrp.formats.values import ProgramError
    from nrp.shadow.collect import Checkpoint
    from nrp.shadow.scene_runs import (SceneRunner, collect_in_scene, default_vary, load_scene_executions,
                                       save_scene_executions, vary_paths)
    from nrp.sim.skills.perturb import Variation

    if not args.program:
        raise UsageError("--scene runs a program in that scene: give it (nrp shadow collect out/program.json "
                         "--scene lab)")
    try:
        program = Program.load(args.program)
    except (OSError, ProgramError) as exc:
        raise UsageError(f"{args.program}: {exc}") from None
    if program.scene and program.scene != Path(args.scene).stem:
        raise UsageError(f"{args.program} is a program for scene {program.scene!r}, not {args.scene!r}")
    if args.n < 1 or args.held_out < 0 or args.workers < 1:
        raise UsageError("-n and --workers must be at least 1, --held-out at least 0")
    variation = Variation.parse(args.perturb) if args.perturb else Variation()
    vary = vary_paths(program, args.vary) if args.vary else default_vary(program, args.freeze)
    if args.vary and args.freeze:
        raise UsageError("--freeze narrows the default of --vary: give one of them")
    if not vary:
        raise UsageError(f"{args.program}: no numeric parameter to vary")
    box = _boxes(args.box)
    out = Path(args.output)
    held = out.with_name(out.stem + ".held_out.npz")
    sets = [(out, args.n, 0)] + ([(held, args.held_out, 1)] if args.held_out else [])
    meta = dict(vary=vary, seed=args.seed, box={k: list(v) for k, v in box.items()})
    with KnowledgeBase() as kb, contextlib.ExitStack() as stack:
        with SceneRunner(args.scene, workers=args.workers, kb=kb, pool=_ray_pool(args, stack)) as runner:
            try:
                runner.scene()
            except InputError as exc:
                raise UsageError(str(exc)) from None
            for path, n, stream in sets:
                checkpoint = Checkpoint(path.with_name(path.name + ".partial"), {
                    "program": program.to_json(), "scene": args.scene, "n": n, "seed": args.seed, "stream": stream,
                    "vary": vary, "box": box, "variation": variation.to_json()}, program,
                    save=lambda p, runs: save_scene_executions(p, runs, program), load=load_scene_executions)
                done = _resumed(checkpoint, n)
                bar, advance = _progress_bar("executions" if stream == 0 else "held-out executions", n)
                try:
                    with bar:
                        runs = collect_in_scene(runner, program, n, vary=vary, variation=variation, seed=args.seed,
                                                box=box, stream=stream, done=done, finished=checkpoint.add,
                                                progress=lambda d, total: advance(d))
                except KeyboardInterrupt:
                    kept = checkpoint.count()
                    raise Interrupted(f"interrupted: kept {kept} of {n} executions in {checkpoint.folder}; resume "
                                      f"with: {resume_command(args)}") from None
                save_scene_executions(path, runs, program, args.scene, variation, **meta)
                checkpoint.clear()
                ok = sum(r.success for r in runs)
                print(f"wrote {path}: {n} executions of {program.name} in {args.scene} ({ok} reached the goal), "
                      f"{len(vary)} parameters varied, worlds {variation.to_json()}")
    return 0


def cmd_shadow_train(args: argparse.Namespace) -> int:

    import numpy as np

    from nrp.formats.trajectories import load_trajectories
    from nrp.shadow.datasets import SkillDataset, data_hash
    from nrp.shadow.train import TrainConfig, evaluate, train_skill

    try:
        batch = load_trajectories(args.data)
    except (OSError, ValueError, KeyError) as exc:
        raise UsageError(f"{args.data}: {exc}") from None
    names = args.skill or list(dict.fromkeys(batch.skill_names))
    out = Path(args.output)
    in_scene = "perturb_seed" in batch.meta
    stride = args.adapter_stride if args.adapter_stride is not None else (5 if in_scene else 10)
    if stride < 1:
        raise UsageError(f"--adapter-stride must be >= 1, got {stride}")
    defaults = (32, 2, 60) if in_scene else (128, 4, 100)
    hidden, layers, epochs = (given if given is not None else default
                              for given, default in zip((args.hidden, args.layers, args.epochs), defaults))
    config = TrainConfig(hidden=hidden, layers=layers, stride=stride, epochs=epochs, lr=args.lr, seed=args.seed)
    if in_scene and args.adapter is None:
        return _train_in_scene(args, batch, config)
    if args.adapter is not None:
        return _train_adapter(args, batch, config)
    if args.program:
        raise UsageError("--program is for --adapter: shadow skills are trained per skill of the data")
    args.stride = 5 if args.stride is None else args.stride
    args.max_steps = 300 if args.max_steps is None else args.max_steps
    for name in names:
        rows = [i for i, n in enumerate(batch.skill_names) if name in (n, batch.skill_types[i])]
        if not rows:
            raise UsageError(f"{args.data}: no executions of skill {name!r} (skills: {', '.join(sorted(set(batch.skill_names)))})")
        steps = args.steps or min(args.max_steps, math.ceil(float(np.percentile(batch.lengths[rows], 99)) / args.stride) + 2)
        try:
            data = SkillDataset.from_batch(batch, name, steps, args.stride, data_hash(batch))
        except ValueError as exc:
            raise UsageError(f"{args.data}: {exc}") from None
        train, test = data.split(0.2 if args.held_out is None else args.held_out, seed=args.seed)
        bar, advance = _progress_bar(f"{name} ({data.skill_type})", config.epochs)
        with bar:
            skill, losses = train_skill(train, config, lambda e, n, loss: advance(e, f"loss {loss:.4f}"))
        report = evaluate(skill, test) if len(test) else {}
        path = skill.save(out / f"{data.skill_type}.pt", skill_name=name, evaluation=report, source=str(args.data))
        shown = ", ".join(f"{k} {v:.4g}" for k, v in report.items() if k != "executions")
        print(f"wrote {path}: {len(train)} executions, {steps} steps of {data.dt:g} s; "
              f"held out {len(test)}: {shown or '-'}")
    return 0


def _train_in_scene(args: argparse.Namespace, batch, config) -> int:
    """``nrp shadow train RUNS.npz`` of executions in a scene: the shadow of the program they
    executed (:func:`nrp.shadow.close_loop.train_models`): its program adapter, and shadow skills
    of the ``--skill`` keys (``varied``: the skills the data varied)."""
    from nrp.shadow.close_loop import train_models

    if args.program or args.steps or args.stride or args.max_steps:
        raise UsageError("executions in a scene train the shadow of the program they executed: --program, --steps, "
                         "--stride and --max-steps are for peg-cell data")
    t0 = time.perf_counter()
    try:
        report = train_models(args.data, None, args.output, skills=args.skill, config=config,
                              held_out=args.held_out or 0.0,
                              seed=args.seed, log=print)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    shown = lambda ev: ", ".join(f"{k} {v:.4g}" for k, v in ev.items() if k != "executions") or "-"  # noqa: E731
    for key, ev in report.skills.items():
        print(f"  {key}: held out: {shown(ev)}")
    print(f"wrote {', '.join(report.files)} into {args.output} ({report.executions} executions, "
          f"{time.perf_counter() - t0:.0f} s); program adapter held out: {shown(report.adapter)}")
    return 0


def _train_adapter(args: argparse.Namespace, batch, config) -> int:
    """``nrp shadow train --adapter SCOPE``: the adapter of SCOPE of the shadow program built
    from the ``-o`` folder (its skill checkpoints, else priors alone; the other adapters in it)."""
    from dataclasses import asdict

    from nrp.formats.program import Program
    from nrp.formats.values import ProgramError
    from nrp.shadow.datasets import ProgramDataset, data_hash
    from nrp.shadow.program import ShadowProgram
    from nrp.shadow.train import evaluate_adapter, train_adapter

    skill_only = [flag for flag, value in (("--skill", args.skill), ("--steps", args.steps), ("--stride", args.stride),
                                           ("--max-steps", args.max_steps)) if value is not None]
    if skill_only:
        raise UsageError(f"--adapter trains on the steps of the shadow skills in {args.output}: "
                         f"{', '.join(skill_only)} only apply to training skills")
    if args.program:
        try:
            program = Program.load(args.program)
        except (OSError, ProgramError) as exc:
            raise UsageError(f"{args.program}: {exc}") from None
    elif "program" in batch.meta:
        try:
            program = Program.from_json(batch.meta["program"], source=f"{args.data} (meta 'program')")
        except ProgramError as exc:
            raise UsageError(str(exc)) from None
    else:
        raise UsageError(f"{args.data} does not record its program: give it with --program PROGRAM.json")
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    try:
        shadow = ShadowProgram.build(program, out, skip_adapters=[args.adapter])
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.adapter not in shadow.scopes():
        raise UsageError(f"--adapter {args.adapter}: not a scope of {program.name!r} "
                         f"(scopes: {', '.join(shadow.scopes())})")
    try:
        data = ProgramDataset.from_batch(batch, shadow, data_hash(batch))
    except ValueError as exc:
        raise UsageError(f"{args.data}: {exc}") from None
    train, test = data.split(0.2 if args.held_out is None else args.held_out, seed=args.seed)
    if len(train) < 2:
        raise UsageError(f"{args.data}: {len(train)} executions to train the {args.adapter} adapter on, need 2")
    bar, advance = _progress_bar(f"{args.adapter} adapter of {program.name}", config.epochs)
    with bar:
        adaptation, losses = train_adapter(shadow, train, args.adapter, config,
                                           lambda e, n, loss: advance(e, f"loss {loss:.4f}"))
    shadow.set_adapter(args.adapter, adaptation)
    report = evaluate_adapter(shadow, test, args.adapter) if len(test) else {}
    path = shadow.save_adapter(out, args.adapter, data_hash=data.source, executions=len(train),
                               train=asdict(config), final_loss=losses[-1] if losses else None,
                               evaluation=report, source=str(args.data))
    trained = sum(shadow.skill(k).adaptation is not None for k in shadow.keys)
    span = shadow.span(args.adapter)
    shown = ", ".join(f"{k} {v:.4g}" for k, v in report.items() if k != "executions")
    print(f"wrote {path}: {len(train)} executions, {span.stop - span.start} steps over {len(shadow.keys)} shadow "
          f"skills ({trained} trained); held out {len(test)}: {shown or '-'}")
    return 0


def cmd_shadow_eval(args: argparse.Namespace) -> int:
    from nrp.shadow.datasets import SkillDataset
    from nrp.shadow.plots import plot_trajectories
    from nrp.shadow.skills import ShadowSkill
    from nrp.shadow.train import evaluate, precompute_priors

    models = Path(args.models)
    if models.name.endswith(".adapter.pt"):
        raise UsageError(f"{models}: an adapter checkpoint; give its models folder ({models.parent})")
    found = sorted(models.glob("*.pt")) if models.is_dir() else [models]
    paths = [p for p in found if not p.name.endswith(".adapter.pt")]
    adapters = [p for p in found if p.name.endswith(".adapter.pt")]
    if not (paths or adapters) or not all(p.is_file() for p in paths):
        raise UsageError(f"{models}: no shadow-skill checkpoints (*.pt)")
    report = {}
    for path in paths:
        try:
            skill = ShadowSkill.load(path)
            data = SkillDataset.load(args.data, skill.meta.get("skill_name", skill.skill_type), skill.steps,
                                     int(skill.meta.get("stride", 5)))
            metrics = evaluate(skill, data)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        report[path.name] = metrics
        if not args.json:
            print(f"{path.name}: " + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()))
        if args.plot:
            import torch

            k = min(8, len(data))
            with torch.no_grad():
                prior = precompute_priors(skill, data.x[:k], data.start[:k])
                predicted = skill(data.x[:k], data.start[:k])
            plot_path = Path(args.plot)
            if len(paths) > 1:
                plot_path = plot_path.with_name(f"{plot_path.stem}_{path.stem}{plot_path.suffix}")
            titles = [f"{'ok' if s else 'failed'}, predicted {float(p[:, 1].mean()):.2f}"
                      for s, p in zip(data.success[:k], predicted)]
            plot_trajectories(plot_path, data.trajectories[:k].numpy(), predicted.numpy(), prior.numpy(), titles,
                              dt=data.dt)
            if not args.json:
                print(f"wrote {plot_path}")
    if adapters:
        report.update(_eval_adapters(models, args))
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


def _eval_adapters(models: Path, args: argparse.Namespace) -> dict[str, dict[str, float]]:
    """``nrp shadow eval``: the adapters ``*.adapter.pt`` of ``models`` on the whole executions of
    ``args.data``, if it records its program (``nrp shadow collect`` does)."""
    from nrp.formats.program import Program
    from nrp.formats.trajectories import load_trajectories
    from nrp.shadow.datasets import ProgramDataset, data_hash
    from nrp.shadow.program import ShadowProgram
    from nrp.shadow.train import evaluate_adapter

    batch = load_trajectories(args.data)
    if "program" not in batch.meta:
        print(f"nrp: {args.data} does not record its program: the adapters in {models} are not evaluated",
              file=sys.stderr)
        return {}
    try:
        shadow = ShadowProgram.build(Program.from_json(batch.meta["program"]), models)
        data = ProgramDataset.from_batch(batch, shadow, data_hash(batch))
        report = {shadow.adapter_path(models, scope).name: evaluate_adapter(shadow, data, scope)
                  for scope in shadow.adapters}
    except ValueError as exc:
        raise UsageError(f"{args.data}: {exc}") from None
    if not args.json:
        for name, metrics in report.items():
            print(f"{name}: " + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()))
    return report


def cmd_optimize(args: argparse.Namespace) -> int:
    from nrp.formats.program import Program
    from nrp.formats.program_text import to_text
    from nrp.formats.values import ProgramError
    from nrp.shadow.objectives import parse_objective
    from nrp.shadow.plots import plot_optimization
    from nrp.shadow.spi import optimize

    try:
        program = Program.load(args.program)
    except (OSError, ProgramError) as exc:
        raise UsageError(f"{args.program}: {exc}") from None
    if args.models and not Path(args.models).is_dir():
        raise UsageError(f"--models {args.models}: not a folder of shadow-skill checkpoints")
    if args.trajectories:
        if args.ray:
            raise UsageError("--ray: SPI-DP plans in this process (it executes nothing in parallel)")
        return _optimize_trajectories(program, args)
    if args.scene or program.scene:
        return _optimize_in_scene(program, args)
    scene_only = [f for f, v in (("--refine", args.refine), ("--data", args.data), ("--perturb", args.perturb),
                                 ("--ray", args.ray)) if v]
    if scene_only:
        raise UsageError(f"{', '.join(scene_only)}: for a program of a scene (--scene)")
    try:
        parse_objective(args.objective)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    bar, advance = _progress_bar("SPI", args.iterations)
    try:
        with bar:
            result = optimize(program, args.objective, models=args.models, iterations=args.iterations,
                              starts=args.starts, freeze=args.freeze, lr=args.lr, seed=args.seed,
                              progress=lambda i, n, best: advance(i, f"objective {best:.5g}"))
    except (ValueError, ProgramError) as exc:
        raise UsageError(str(exc)) from None
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    result.program.save(out)
    _write(out.with_suffix(".txt"), to_text(result.program))
    if args.plot:
        plot_optimization(result, args.plot)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
        return 0
    print(result.diff or "no parameter changed")
    parts = ", ".join(f"{k} {a:.4g} -> {b:.4g}" for k, (a, b) in result.parts.items())
    print(f"objective {args.objective}: {result.initial:.5g} -> {result.final:.5g} ({parts}); "
          f"wrote {out} and {out.with_suffix('.txt')}" + (f" and {args.plot}" if args.plot else ""))
    return 0


def _print_verification(checked) -> None:
    b, a = checked.before, checked.after
    print(f"executed in the scene on the same {len(checked.seeds)} seeded worlds (before -> after):")
    path = (f"path {b['path_length']:.3f} -> {a['path_length']:.3f} m, "
            if math.isfinite(b["path_length"]) and math.isfinite(a["path_length"]) else "")
    print(f"  task success {b['task_success']:.0%} -> {a['task_success']:.0%}, cycle time {b['cycle_time']:.2f} -> "
          f"{a['cycle_time']:.2f} s, {path}{checked.objective} {b['objective']:.4g} -> {a['objective']:.4g}")


def _optimize_in_scene(program, args: argparse.Namespace) -> int:
    """``nrp optimize`` of a program of a scene: SPI over its shadow (``--models``), refined in
    ``--refine`` rounds of executions, verified by ``--verify`` seeded executions in the scene
    before it is written (refused, exit 1, if it does worse than the input)."""
    from nrp.formats.program_text import to_text
    from nrp.shadow.close_loop import optimize_in_scene
    from nrp.shadow.objectives import parse_objective
    from nrp.shadow.program import default_models_dir
    from nrp.shadow.scene_runs import SceneRunner
    from nrp.sim.skills.perturb import Variation

    scene = args.scene or program.scene
    if args.scene and program.scene and Path(args.scene).stem != program.scene:
        raise UsageError(f"{args.program} is a program for scene {program.scene!r}, not {args.scene!r}")
    try:
        parse_objective(args.objective)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.refine < 0 or args.verify < 0 or args.per_round < 1 or args.workers < 1:
        raise UsageError("--refine and --verify must be at least 0, --per-round and --workers at least 1")
    if not 0 <= args.trust <= 1:
        raise UsageError(f"--trust {args.trust}: a fraction between 0 and 1")
    models = Path(args.models) if args.models else default_models_dir()
    variation = Variation.parse(args.perturb) if args.perturb else None
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    with KnowledgeBase() as kb, contextlib.ExitStack() as stack:
        with SceneRunner(scene, workers=args.workers, kb=kb, pool=_ray_pool(args, stack)) as runner:
            try:
                runner.scene()
            except InputError as exc:
                raise UsageError(str(exc)) from None
            try:
                outcome = optimize_in_scene(program, runner, models, objective=args.objective, data=args.data,
                                            rounds=args.refine, per_round=args.per_round, verify_runs=args.verify,
                                            trust=args.trust or None, seed=args.seed, variation=variation,
                                            freeze=args.freeze,
                                            spi=dict(iterations=args.iterations, starts=args.starts, lr=args.lr),
                                            log=log)
            except InputError as exc:
                raise UsageError(str(exc)) from None
    result = outcome.spi
    print(result.diff or "no parameter changed")
    print(f"objective {args.objective} predicted by the shadow: {result.initial:.5g} -> {result.final:.5g}"
          + (f" after {len(outcome.rounds)} refinement rounds ({outcome.executions} executions)" if outcome.rounds
             else ""))
    if outcome.verification is not None:
        _print_verification(outcome.verification)
        if not outcome.accepted:
            raise NrpError("optimize", f"{outcome.reason}; nothing written")
    else:
        print("not verified (--verify 0)")
    out = Path(args.output)
    result.program.save(out)
    _write(out.with_suffix(".txt"), to_text(result.program))
    if args.plot:
        from nrp.shadow.plots import plot_optimization

        plot_optimization(result, args.plot)
    if args.json:
        print(json.dumps({**outcome.to_json(), "program": result.program.to_json()}, indent=2))
    print(f"{outcome.reason}; wrote {out} and {out.with_suffix('.txt')}" + (f" and {args.plot}" if args.plot else ""))
    return 0


def _optimize_trajectories(program, args: argparse.Namespace) -> int:
    """``nrp optimize --trajectories``: SPI-DP over the program's planned motions in a scene."""
    from nrp.formats.program import diff
    from nrp.formats.program_text import to_text
    from nrp.shadow.spi_dp import optimize_trajectories
    from nrp.sim.scene import SceneError, load_scene

    if args.scene and program.scene and Path(args.scene).stem != program.scene:
        raise UsageError(f"{args.program} is a program for scene {program.scene!r}, not {args.scene!r}")
    args.scene = args.scene or program.scene
    if not args.scene:
        raise UsageError("--trajectories needs --scene: the motions are planned in that workcell")
    with KnowledgeBase() as kb:
        try:
            scene = load_scene(kb, args.scene)
        except SceneError as exc:
            raise UsageError(str(exc)) from None
        optimised, results, plans = optimize_trajectories(program, scene, iterations=args.dp_iterations)
        print("\n".join(diff(program, optimised)) or "no parameter changed")
        for plan in plans:
            state = "planned" if plan.feasible else "NOT planned"
            print(f"  {plan.path}: {state}, {plan.iterations} iterations, clearance {plan.clearance * 1000:.1f} mm; "
                  f"executed: {plan.reason}")
        checked = None
        if args.verify:
            from nrp.shadow.close_loop import verify
            from nrp.shadow.scene_runs import SceneRunner
            from nrp.sim.skills.perturb import Variation

            variation = Variation.parse(args.perturb) if args.perturb else Variation()
            with SceneRunner(scene.name, loaded=scene) as runner:
                checked = verify(runner, program, optimised, runs=args.verify, seed=args.seed, variation=variation,
                                 objective=args.objective)
    if checked is not None:
        _print_verification(checked)
        if not checked.accepted:
            raise NrpError("optimize", f"{checked.reason}; nothing written")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    optimised.save(out)
    _write(out.with_suffix(".txt"), to_text(optimised))
    print(f"SPI-DP over {len(results)} planned motions; wrote {out} and {out.with_suffix('.txt')}")
    return 0


# -------------------------------------------------------------- batch / serve
def cmd_lifelong(args: argparse.Namespace) -> int:
    """``nrp lifelong``: lifelong SPI in the peg cell (:mod:`nrp.shadow.lifelong`): ``source``
    collects a source dataset over a family of environments, ``pretrain`` trains on it, ``start``
    makes a loop folder, ``run`` executes the loop in the simulator under a drifting hole,
    ``record`` adds one execution made elsewhere (JSON, e.g. from a robot), ``status`` prints the
    current parameters. The loop's state is its folder: every command continues where the last stopped."""
    import numpy as np

    from nrp.shadow import lifelong as L

    action = args.lifelong_command
    if action == "source":
        from nrp.shadow.collect import collect, save_executions, worker_pool

        if args.envs < 1 or args.per_env < 1:
            raise UsageError("--envs and --per-env must be >= 1")
        program, rng, family = L.lifelong_program(), np.random.default_rng(args.seed), L.EnvironmentFamily()
        runs = []
        with worker_pool(args.workers) if args.workers > 1 else contextlib.nullcontext() as pool:
            for e in range(args.envs):
                runs += collect(program, args.per_env, values=L.sample_box(L.BOX, rng, args.per_env),
                                holes=family.sample(rng), seed=args.seed * 100_003 + e, workers=args.workers, pool=pool)
                print(f"environment {e + 1}/{args.envs}: {len(runs)} executions", file=sys.stderr)
        save_executions(args.output, runs, program=program.to_json())
        print(f"{args.output}: {len(runs)} executions, task success rate "
              f"{np.mean([L.task_success(r) for r in runs]):.3f}")
        return 0
    if action == "pretrain":
        from nrp.shadow.train import TrainConfig

        info = L.pretrain(args.source, L.lifelong_program(), args.output,
                          TrainConfig(hidden=64, layers=2, stride=5, epochs=args.epochs, lr=args.lr))
        print(json.dumps(info, indent=1))
        return 0
    if action == "start":
        try:
            settings = L.LoopSettings.from_json(json.loads(args.settings) if args.settings else {})
        except json.JSONDecodeError as exc:
            raise UsageError(f"--settings: not JSON ({exc})") from None
        loop = L.LifelongLoop.create(args.folder, L.lifelong_program(), args.models, settings)
        print(json.dumps(loop.status(), indent=1))
        return 0
    loop = L.LifelongLoop.open(args.folder)
    if action == "run":
        from nrp.shadow.collect import Execution, execute
        from nrp.sim.cells.peg import PegCell

        cell = PegCell()
        first = loop.executions
        _, holes = L.DriftProcess().sample(first + args.n, seed=args.drift_seed)

        def run(program, k):
            results = execute(cell, program, holes[k])
            return Execution({}, holes[k], results, complete=len(results) == len(list(program.skills())))

        def say(msg: str) -> None:
            print(msg, file=sys.stderr)

        records = L.run_loop(loop, run, args.n, say)
        fails = [not r.success for r in records]
        print(f"executions {first}..{loop.executions - 1}: failure rate {np.mean(fails):.3f}, mean cycle time "
              f"{np.mean([r.duration for r in records]):.2f} s, {sum(bool(r.refit) for r in records)} refits")
        print(json.dumps({"values": loop.state["values"]}))
        return 0
    if action == "record":
        try:
            data = json.loads(Path(args.execution).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise UsageError(f"{args.execution}: {exc}") from None
        rec = loop.record(L.execution_from_json(data, loop.program, args.execution))
        print(json.dumps({"index": rec.index, "refit": rec.refit, "next_values": loop.status()["next_values"]},
                         indent=1))
        return 0
    print(json.dumps(loop.status(), indent=1))
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from nrp.api.batch import run_batch, summary_table

    workers = _workers(args)
    try:
        summary = run_batch(args.folder, args.scene, args.output, workers=workers, simulate=args.simulate,
                            perturb_seeds=args.perturb_seeds, max_candidates=args.max_candidates,
                            retry_failed=args.retry_failed, ray=args.ray)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    for error in summary.errors:
        print(f"{error['status']}: {error['error']}", file=sys.stderr)
    print(summary_table(summary))
    print(f"wrote {Path(args.output) / 'summary.csv'} and {Path(args.output) / 'errors.json'}")
    return 0 if not summary.errors else 1


def cmd_serve(args: argparse.Namespace) -> int:
    from nrp.api.server import default_data_dir, serve

    if args.workers < 1:
        raise UsageError(f"--workers {args.workers}: at least 1")
    if args.query_threads < 1 or args.query_backlog < 0:
        raise UsageError("--query-threads must be at least 1 and --query-backlog at least 0")
    serve(args.host, args.port, data_dir=args.data or default_data_dir(), workers=args.workers,
          token=args.token, max_body=args.max_body, access_log=args.access_log, header_timeout=args.header_timeout,
          query_threads=args.query_threads, query_backlog=args.query_backlog, warm_up=args.warm_up)
    return 0


# ----------------------------------------------------------------------- main
def _answers(args: argparse.Namespace):
    """The user's answers: the script's lines, else standard input (the terminal: with a prompt)."""
    if args.script:
        try:
            lines = Path(args.script).read_text("utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"{args.script}: {exc}") from None
        for line in lines:
            if line.strip().startswith("#"):
                continue
            print(f"> {line}")
            yield line
        return
    if sys.stdin.isatty():
        try:
            import readline  # noqa: F401  (line editing and history for input())
        except ImportError:
            pass
        while True:
            try:
                yield input("> ")
            except EOFError:
                print()
                return
    for line in sys.stdin:
        print(f"> {line.rstrip()}")
        yield line.rstrip("\n")


def cmd_assist(args: argparse.Namespace) -> int:
    from nrp.formats.program import Program
    from nrp.synth.assist import Assistant
    from nrp.synth.assist.speech import speech_to_text, text_to_speech

    say = text_to_speech() if args.speak else None
    listen = speech_to_text() if args.listen else None
    resumed = None
    if args.resume:
        try:
            resumed = json.loads(Path(args.resume).read_text("utf-8"))
        except (OSError, ValueError) as exc:
            raise UsageError(f"{args.resume}: {exc}") from None

    def show(lines: list[str], question) -> None:
        for line in lines:
            print(f"assistant: {line}")
            if say:
                say(line)
        if question is not None:
            print(f"assistant: {question.text()}")
            if say:
                say(question.prompt)

    with KnowledgeBase() as kb:
        assistant = Assistant(kb, seed=args.seed, defects=args.defects)
        if resumed is not None:
            try:
                session = assistant.restore(resumed)
            except (KeyError, TypeError, ValueError, PrologError) as exc:
                raise UsageError(f"{args.resume}: not a saved assistant session ({exc})") from None
            show([], session.pending)
        else:
            session, reply = assistant.start()
            show(reply.messages, reply.question)
        answers = iter(listen, None) if listen else _answers(args)
        while session.pending is not None:
            text = next(answers, None)
            if text is None:
                break
            reply = assistant.answer(session, text)
            show(reply.messages, reply.question)
        state = session.to_json()
        if args.save:
            _write(Path(args.save), json.dumps(state, indent=1) + "\n")
            print(f"wrote {args.save}")
        if args.output and session.program is not None:
            out = Path(args.output)
            out.mkdir(parents=True, exist_ok=True)
            Program.from_json(session.program["program"]).save(out / "program.json")
            _write(out / "program.txt", session.program["text"])
            _write(out / "session.json", json.dumps(state, indent=1) + "\n")
            print(f"wrote {out / 'program.json'}, {out / 'program.txt'}, {out / 'session.json'}")
    if session.state == "asking":
        print("nrp: the answers ended before the task was done" + ("" if args.save else " (--save keeps the session)"),
              file=sys.stderr)
        return 1
    return 0 if session.state == "done" else 1


def _output_file(parser: argparse.ArgumentParser, *flags: str, **kwargs) -> None:
    """Add an option naming a file the command writes; :func:`check_outputs` makes sure its
    folder exists before the command runs (nrp writes files, it never creates their folders)::

        _output_file(p, "-o", "--output", required=True, help="demo.json")
    """
    action = parser.add_argument(*flags, **kwargs)
    parser.set_defaults(output_files=[*(parser.get_default("output_files") or []), (action.dest, flags[0])])


def _output_folder(parser: argparse.ArgumentParser, *flags: str, **kwargs) -> None:
    """Add an option naming a folder the command creates (with its parents) and writes into;
    :func:`check_outputs` refuses a path that is a file::

        _output_folder(p, "-o", "--output", required=True, help="folder for program.json")
    """
    action = parser.add_argument(*flags, **kwargs)
    parser.set_defaults(output_folders=[*(parser.get_default("output_folders") or []), (action.dest, flags[0])])


def check_outputs(args: argparse.Namespace) -> None:
    """Raise :class:`UsageError` naming the place if an output file's folder is missing (or is a
    file) or an output folder is a file, before any work is done::

        check_outputs(build_parser().parse_args(["record", "--scenario", "hang", "-o", "no/such/demo.json"]))
        # UsageError: -o no/such/demo.json: the folder no/such does not exist
    """
    for dest, flag in getattr(args, "output_files", None) or []:
        value = getattr(args, dest, None)
        if value is None:
            continue
        folder = Path(value).parent
        if not folder.exists():
            raise UsageError(f"{flag} {value}: the folder {folder} does not exist")
        if not folder.is_dir():
            raise UsageError(f"{flag} {value}: {folder} is not a folder")
        if Path(value).is_dir():
            raise UsageError(f"{flag} {value}: is a folder, expected a file name")
    for dest, flag in getattr(args, "output_folders", None) or []:
        value = getattr(args, dest, None)
        if value is not None and Path(value).exists() and not Path(value).is_dir():
            raise UsageError(f"{flag} {value}: is a file, expected a folder")


def _workers(args: argparse.Namespace) -> int:
    """``--workers``, by default the cores free now (:func:`nrp.api.machine.free_cores`)."""
    if args.workers is None:
        return free_cores()
    if args.workers < 1:
        raise UsageError(f"--workers {args.workers}: at least 1")
    return args.workers


def _ray_options(p: argparse.ArgumentParser, task: str, local: str = "") -> None:
    """``--workers`` and ``--ray [ADDRESS]`` of a command that runs one task per ``task``."""
    p.add_argument("--workers", type=int, default=None,
                   help=f"{local or 'Ray workers of a local instance'} (default: the cores free now, "
                        "cores minus the load average)")
    _ray_option(p, f"one Ray task per {task}")


def _ray_option(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help=f"{what} on warm workers: a local Ray instance (no ADDRESS: --workers CPUs) or the running "
                        "cluster at ADDRESS (host:port or 'auto'), one worker per CPU; needs pip install -e '.[ray]'")


def _ray_pool(args: argparse.Namespace, stack: contextlib.ExitStack) -> Any:
    """The Ray pool of ``--ray`` (closed with ``stack``), or ``None`` without it."""
    if args.ray is None:
        return None
    from nrp.api.cluster import open_pool

    return stack.enter_context(open_pool(args.ray, _workers(args)))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nrp", description="Knowledge-driven robot program synthesis.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("query", help="answer one Prolog goal against the knowledge base")
    p.add_argument("goal", help="a Prolog goal, e.g. \"subclass_of(shop:'HealingSalve', C)\"")
    p.add_argument("--json", action="store_true", help="print the answers as JSON")
    p.add_argument("--max", type=int, default=100, help="at most this many answers (default 100)")
    p.add_argument("--timeout", type=float, default=10.0, help="time limit in seconds (default 10)")
    p.add_argument("--full-iris", action="store_true", help="print full IRIs instead of CURIEs")
    _scene_options(p)
    p.set_defaults(func=cmd_query)

    p = sub.add_parser("console", help="open the SWI-Prolog toplevel with the knowledge base loaded")
    p.add_argument("--soma-dir", help="load the real SOMA.owl and DUL.owl from this folder")
    _scene_options(p)
    p.set_defaults(func=cmd_console)

    kb = sub.add_parser("kb", help="knowledge-base maintenance").add_subparsers(dest="kb_command",
                                                                                required=True, metavar="ACTION")
    p = kb.add_parser("check", help="check the ontologies' consistency with HermiT (owlready2)")
    p.add_argument("--soma-dir", help="check against the real SOMA.owl and DUL.owl in this folder")
    p.set_defaults(func=cmd_kb_check)
    p = kb.add_parser("import-soma", help="use the real SOMA.owl and DUL.owl from DIR instead of the upper module")
    p.add_argument("dir")
    p.set_defaults(func=cmd_kb_import_soma)
    p = kb.add_parser("use-upper", help="go back to the bundled upper module")
    p.set_defaults(func=cmd_kb_use_upper)

    p = sub.add_parser("abstract", help="the candidate task sequences of a demonstration, with explanations")
    p.add_argument("trace", help="an nrp-trace/1 file")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--max", type=int, default=10, help="at most this many candidates (default 10)")
    p.add_argument("--tolerance", action="append", metavar="NAME=SECONDS",
                   help="timing tolerance of the NEEM (repeatable; contact_gap, support_gap, containment_gap, "
                        "grasp_gap, lag; defaults: nrp:DefaultTimingTolerances in kb/ontologies/nrp.ttl)")
    p.set_defaults(func=cmd_abstract)

    p = sub.add_parser("synth", help="synthesize a robot program for a scene from a demonstration")
    p.add_argument("trace", help="an nrp-trace/1 file")
    p.add_argument("--scene", required=True, help="a scene name (lab, supermarket) or a path to its .xml/.ttl")
    _output_folder(p, "-o", "--output", required=True, help="folder for program.json, program.txt and the report")
    p.add_argument("--all", action="store_true", help="ground every candidate task sequence, not just the first")
    p.add_argument("--plan", choices=["straight", "dgpmp2"], default="straight",
                   help="dgpmp2: plan the move_to_point motions with DGPMP2-ND (in the physics) and write their "
                        "paths into the program (default: straight, the skill plans at run time)")
    p.add_argument("--demo-weight", type=float, default=0.0, metavar="W",
                   help="with --plan dgpmp2: pull each planned motion toward the demonstrated hand path, bent "
                        "onto the motion's start and goal (the demonstration factor, sigma 0.1 m / sqrt(W); default 0: off)")
    p.add_argument("--max-candidates", type=int, default=200, metavar="N",
                   help="candidate task sequences to try at most (default 200)")
    p.add_argument("--no-verify", action="store_true",
                   help="emit the first program that grounds kinematically, without running it in the physics "
                        "(default: a program is emitted only once it succeeds in the scene's physics)")
    p.add_argument("--verify-seeds", type=int, default=0, metavar="N",
                   help="the verified program must also succeed perturbed by seeds 0..N-1 (default 0)")
    p.add_argument("--tolerance", action="append", metavar="NAME=SECONDS",
                   help="timing tolerance of the NEEM (repeatable; contact_gap, support_gap, containment_gap, "
                        "grasp_gap, lag; defaults: nrp:DefaultTimingTolerances in kb/ontologies/nrp.ttl)")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("run", help="execute a program (JSON) in a scene's MuJoCo physics")
    p.add_argument("program", help="a program.json (nrp-program/1)")
    p.add_argument("--scene", required=True, help="a scene name (lab, supermarket) or a path to its .xml/.ttl; blade: "
                                                  "the assistant's surface-treatment cell")
    p.add_argument("--perturb", type=int, metavar="SEED", help="perturb the bars and products with this seed "
                                                              "(blade: the cell's seed)")
    _output_file(p, "--render", metavar="PNG", help="write an image of the final state (offscreen, OSMesa)")
    p.add_argument("--goal", metavar="REL:OBJ:TARGET",
                   help="e.g. hangs_on:HealingSalve_0:ShelfMountingBar_0 (default: inferred from the program)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("eval", help="synthesize and execute every demonstration of a folder: table, CSV, plot")
    p.add_argument("folder", help="a folder of nrp-trace/1 files (its top level only)")
    p.add_argument("--scene", required=True, help="a scene name (lab, supermarket) or a path to its .xml/.ttl")
    _output_folder(p, "-o", "--output", default="eval_out", help="folder for eval.csv and eval.png (default eval_out)")
    p.add_argument("--perturb-seeds", type=int, default=0,
                   help="each program runs unperturbed and once per seed 0..N-1 (default 0: unperturbed only)")
    p.add_argument("--max-candidates", type=int, default=4,
                   help="candidate task sequences synthesis grounds per demo (default 4)")
    _ray_options(p, "demonstration")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("record", help="record a scripted demonstration in the MuJoCo supermarket")
    p.add_argument("--scenario", choices=["hang", "unhang", "place"],
                   help="required unless --realistic (then drawn from its seed unless given)")
    p.add_argument("--realistic", type=int, metavar="SEED",
                   help="a recording as a VR rig or motion capture would make it: lags, flicker, jitter, pauses, "
                        "either hand, regrasps, several tasks, drawn from SEED (sim/demo/realistic.py)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--interrupt", action="store_true", help="the first support is interrupted and resumed")
    p.add_argument("--glitch", action="store_true", help="the product slips, touches the floor, is picked up again")
    _output_file(p, "-o", "--output", required=True, help="demo.json or demo.json.gz (its folder must exist)")
    p.set_defaults(func=cmd_record)

    neem = sub.add_parser("neem", help="demonstrations as NEEMs").add_subparsers(dest="neem_command",
                                                                               required=True, metavar="ACTION")
    p = neem.add_parser("export", help="write the NEEM of a trace as Turtle (.ttl) or JSON-LD (.jsonld)")
    p.add_argument("trace", help="an nrp-trace/1 file (.json or .json.gz)")
    _output_file(p, "-o", "--output", required=True, help="neem.ttl or neem.jsonld")
    p.set_defaults(func=cmd_neem_export)
    p = neem.add_parser("ingest", help="check traces and build their NEEMs; bad ones are reported, not fatal")
    p.add_argument("traces", nargs="+", help="nrp-trace/1 files")
    _output_file(p, "--save", help="save a snapshot of the resulting knowledge base to this file")
    p.set_defaults(func=cmd_neem_ingest)

    shadow = sub.add_parser("shadow", help="shadow skills: collect executions, train, evaluate").add_subparsers(
        dest="shadow_command", required=True, metavar="ACTION")
    p = shadow.add_parser("collect", help="execute a program in its scene (--scene) or in the MuJoCo peg cell, "
                                          "with sampled parameters")
    p.add_argument("program_file", nargs="?", metavar="PROGRAM",
                   help="an nrp-program/1 file, e.g. what nrp synth wrote (default: the peg cell's touch-and-spiral-"
                        "search program)")
    p.add_argument("-n", type=int, default=200, help="executions (default 200)")
    p.add_argument("--program", help=argparse.SUPPRESS)
    p.add_argument("--scene", help="run the program in this scene (lab, supermarket) instead of the peg cell")
    p.add_argument("--perturb", metavar="SPEC",
                   help="with --scene: the worlds' variation, a JSON file or KEY=VALUE,... of bar_tip (disc radius, "
                        "m), product (m), bar_shift (X:Y:Z, m) (default bar_tip=0.01,product=0.01)")
    p.add_argument("--held-out", type=int, default=0, metavar="N",
                   help="with --scene: N more executions on worlds of their own, in OUTPUT.held_out.npz")
    p.add_argument("--freeze", nargs="+", default=[], metavar="PATH",
                   help="with --scene: parameters, skills or subprograms not varied (by default all are)")
    p.add_argument("--vary", nargs="+", metavar="PATH",
                   help="parameters (or skills sub/skill, subprograms) sampled uniformly over their domains "
                        "(default: in a scene every numeric parameter not frozen; in the peg cell the spiral's "
                        "shape and speed)")
    p.add_argument("--box", nargs="+", default=[], metavar="PATH=LO:HI", help="sample PATH in [LO, HI] instead")
    p.add_argument("--hole-mean", default="0.004,0.003", help="mean hole offset X,Y in m (default 0.004,0.003)")
    p.add_argument("--hole-sigma", default="0.00025,0.00025",
                   help="hole offset scatter X,Y in m (default 0.00025,0.00025)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="processes executing in parallel (default 1)")
    _ray_option(p, "with --scene: one Ray task per execution")
    _output_file(p, "-o", "--output", required=True, help="the trajectories file (.npz)")
    p.set_defaults(func=cmd_shadow_collect)
    p = shadow.add_parser("train", help="train a shadow skill per skill of a trajectories file, or (--adapter) "
                                        "a program-level adapter")
    p.add_argument("data", help="an nrp-trajectories/1 file (nrp shadow collect)")
    _output_folder(p, "-o", "--output", required=True,
                   help="folder for the checkpoints <skill_type>.pt (with --adapter: <PROGRAM>.<SCOPE>.adapter.pt; its "
                        "skill checkpoints make the shadow program)")
    p.add_argument("--adapter", metavar="SCOPE",
                   help="train the adapter of SCOPE, _program (the whole program) or a subprogram name, over the "
                        "shadow program of the -o folder's skills, instead of shadow skills")
    p.add_argument("--program", metavar="PROGRAM.json",
                   help="with --adapter: the program the data executed (default: the one nrp shadow collect "
                        "recorded in the data)")
    p.add_argument("--skill", nargs="+", help="skill names or types to train (default: every skill in the data; for "
                                              "executions in a scene, subprogram/skill keys or 'varied', default none: "
                                              "the program adapter alone)")
    p.add_argument("--steps", type=int, help="trajectory length L (default: the 99th percentile of the data)")
    p.add_argument("--max-steps", type=int, help="upper limit of the default L (default 300)")
    p.add_argument("--stride", type=int, help="recorded 50 Hz rows per step (default 5: 10 Hz)")
    p.add_argument("--hidden", type=int, help="GRU hidden size (default 128; for executions in a scene 32)")
    p.add_argument("--layers", type=int, help="stacked GRUs (default 4; in a scene 2)")
    p.add_argument("--adapter-stride", type=int,
                   help="steps per GRU step: the GRUs run on means of this many steps (default 10, in a scene 5; "
                        "1: every step)")
    p.add_argument("--epochs", type=int, help="training epochs (default 100, in a scene 60)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--held-out", type=float, default=None,
                   help="share of executions kept for evaluation (default 0.2; for executions in a scene 0: "
                        "nrp shadow collect --held-out makes a held-out file)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_shadow_train)
    p = shadow.add_parser("eval", help="accuracy of shadow skills and program-level adapters on executions "
                                       "(trajectory MSE, success accuracy)")
    p.add_argument("models", help="a checkpoint (.pt) or a folder of them (its *.adapter.pt are evaluated on whole "
                                  "executions if the data records its program)")
    p.add_argument("data", help="an nrp-trajectories/1 file")
    _output_file(p, "--plot", metavar="PNG", help="plot prior / predicted / executed paths of the first executions")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_shadow_eval)

    p = sub.add_parser("optimize", help="optimise a program's parameters by Shadow Program Inversion")
    p.add_argument("program", help="an nrp-program/1 file")
    p.add_argument("--objective", default="fail+cycle",
                   help="weighted sum of fail, cycle, path, wrench, contact, e.g. 'fail+0.02*cycle' (default fail+cycle)")
    _output_file(p, "-o", "--output", required=True, help="the optimised program (.json; a .txt is written beside it)")
    p.add_argument("--models", help="folder of shadow-skill checkpoints (default $NRP_SHADOW_MODELS or "
                                    "~/.cache/nrp/shadow if it exists)")
    p.add_argument("--iterations", type=int, default=200)
    p.add_argument("--starts", type=int, default=16, help="starting points optimised in one batch (default 16)")
    p.add_argument("--freeze", nargs="+", default=[], metavar="PATH", help="parameters, skills or subprograms kept fixed")
    p.add_argument("--lr", type=float, default=0.01, help="Adam step in domain-scaled units (default 0.01)")
    p.add_argument("--seed", type=int, default=0)
    _output_file(p, "--plot", metavar="PNG", help="plot the objective per iteration and the prior / predicted paths")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--trajectories", action="store_true",
                   help="SPI-DP: optimise the goals of the planned motions (move_to_point) together with their "
                        "collision-free paths (DGPMP2-ND) in --scene, instead of shadow-skill SPI")
    p.add_argument("--scene", help="the workcell the program runs in (default: the program's own scene); with "
                                   "--trajectories the motions are planned there")
    p.add_argument("--refine", type=int, default=0, metavar="ROUNDS",
                   help="SPI, refined: ROUNDS trust-region steps, each executed next to the program it starts from "
                        "on the same worlds and kept only if no worse, then retrain (default 0)")
    p.add_argument("--per-round", type=int, default=30,
                   help="executions per refinement round, half the step's, half the incumbent's (default 30)")
    p.add_argument("--trust", type=float, default=0.25,
                   help="with a scene: SPI moves each input at most this fraction of its trained box from the "
                        "incumbent (default 0.25; 0: anywhere in the box)")
    p.add_argument("--data", help="the executions the models were trained on, for --refine (default: as the models "
                                  "folder's shadow.json records)")
    p.add_argument("--verify", type=int, default=10, metavar="RUNS",
                   help="seeded executions in the scene of the input and of the optimised program before it is "
                        "written; it is refused if it does worse (default 10; 0: write unverified)")
    p.add_argument("--perturb", metavar="SPEC", help="the worlds of the verification and refinement (default: those "
                                                     "the models were trained on; see nrp shadow collect)")
    p.add_argument("--workers", type=int, default=1, help="processes executing in parallel (default 1)")
    _ray_option(p, "with a scene: one Ray task per execution (collection, refinement, verification)")
    p.add_argument("--dp-iterations", type=int, default=10, help="with --trajectories: outer Adam iterations (default 10)")
    p.set_defaults(func=cmd_optimize)

    life = sub.add_parser("lifelong", help="lifelong SPI: pretrain, then keep a program optimal while its cell drifts "
                          "(peg cell)").add_subparsers(dest="lifelong_command", required=True, metavar="ACTION")
    p = life.add_parser("source", help="the source dataset: executions over a family of hole distributions "
                        "(40 x 16: about 5 min on 2 workers)")
    _output_file(p, "-o", "--output", required=True, help="source.npz")
    p.add_argument("--envs", type=int, default=40, help="environments drawn from the family")
    p.add_argument("--per-env", type=int, default=16, help="executions per environment, parameters drawn over the box")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p = life.add_parser("pretrain", help="pretrain the program adapter on a source dataset (about 1 min per 100 "
                        "executions at 40 epochs)")
    p.add_argument("source", help="a file of nrp lifelong source")
    _output_folder(p, "-o", "--output", required=True, help="models folder")
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--lr", type=float, default=2e-3, help="pretraining learning rate (finetuning has its own, lower)")
    p = life.add_parser("start", help="a new loop folder from pretrained models")
    p.add_argument("folder")
    p.add_argument("--models", required=True, help="folder of nrp lifelong pretrain")
    p.add_argument("--settings", help='JSON of shadow.lifelong.LoopSettings, e.g. \'{"buffer": 64, "refit_every": 5}\'')
    p = life.add_parser("run", help="N more executions of the loop in the peg cell, the hole drifting with jumps "
                        "(about 1.5 s per execution, plus 5-8 s per refit)")
    p.add_argument("folder")
    p.add_argument("-n", type=int, default=10)
    p.add_argument("--drift-seed", type=int, default=0, help="seed of the hole's drift sequence")
    p = life.add_parser("record", help="add one execution made elsewhere (JSON: values, skills with trajectories)")
    p.add_argument("folder")
    p.add_argument("execution", help="execution.json")
    p = life.add_parser("status", help="the loop's current parameters, buffer and last refit (JSON)")
    p.add_argument("folder")
    for p in life.choices.values():
        p.set_defaults(func=cmd_lifelong)

    p = sub.add_parser("batch", help="convert every trace of a folder into a program (parallel, resumable)")
    p.add_argument("folder", help="a folder of nrp-trace/1 files (*.json, *.json.gz)")
    p.add_argument("--scene", required=True, help="scene name (see sim/scenes/)")
    _output_folder(p, "-o", "--output", required=True, help="result folder: one subfolder per trace, errors.json")
    p.add_argument("--simulate", action="store_true", help="also execute the programs in MuJoCo (Table 4.1/4.2)")
    p.add_argument("--perturb-seeds", type=int, default=0, help="with --simulate: perturbed runs per program")
    p.add_argument("--max-candidates", type=int, default=4,
                   help="with --simulate: candidate task sequences evaluated per trace (default 4)")
    p.add_argument("--retry-failed", action="store_true", help="convert failed traces again")
    _ray_options(p, "trace", local="worker processes")
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("assist", help="the interactive assistant: a sanding or polishing program made in a dialogue, "
                                      "planned from a scan, simulated and executed in the blade cell")
    p.add_argument("--seed", type=int, default=0, help="the cell's seed: where its defects are (default 0)")
    p.add_argument("--defects", type=int, default=6, help="defects on the blade section (default 6)")
    p.add_argument("--script", metavar="FILE", help="answers one per line (# comments), instead of the terminal")
    _output_file(p, "--save", metavar="STATE.json", help="save the session when the answers end (resume it later)")
    p.add_argument("--resume", metavar="STATE.json", help="go on with a session saved by --save")
    _output_folder(p, "-o", "--output", help="folder for program.json, program.txt and session.json")
    p.add_argument("--speak", action="store_true", help="speak the questions (optional plug-in: pyttsx3)")
    p.add_argument("--listen", action="store_true", help="hear the answers (optional plug-in: SpeechRecognition)")
    p.set_defaults(func=cmd_assist)

    p = sub.add_parser("serve", help="run the HTTP API (FastAPI under uvicorn; OpenAPI docs at /docs)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument("--data", help="folder of the SQLite store (default $NRP_DATA_DIR or ~/.local/share/nrp)")
    p.add_argument("--workers", type=int, default=2, help="worker processes for synthesis and jobs (default 2)")
    p.add_argument("--token", default=os.environ.get("NRP_API_TOKEN") or None,
                   help="require 'Authorization: Bearer TOKEN' (default $NRP_API_TOKEN; none: open)")
    p.add_argument("--max-body", type=int, default=16 * 1024 * 1024, help="request body limit in bytes (16 MiB)")
    p.add_argument("--access-log", action="store_true", help="log every request")
    p.add_argument("--header-timeout", type=float, default=10.0,
                   help="seconds a connection may take to send a request head (default 10)")
    p.add_argument("--query-threads", type=int, default=16, help="queries answered at once (default 16)")
    p.add_argument("--query-backlog", type=int, default=64,
                   help="queries waiting beyond those; then 429 (default 64)")
    p.add_argument("--no-warm-up", dest="warm_up", action="store_false",
                   help="start workers without synthesizing once first (their first task is then slower)")
    p.set_defaults(func=cmd_serve)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    os.environ.setdefault("OMP_NUM_THREADS", str(torch_threads()))   # torch (imported later) uses the free cores
    retain_freed_memory()                                             # tensors reuse freed memory (no page faults)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        check_outputs(args)
        return func(args)
    except InputError as exc:           # a usage mistake, a bad trace, program or scene
        print(f"nrp: {exc}", file=sys.stderr)
        return 2
    except NrpError as exc:             # something nrp could not do, said in one line
        print(f"nrp: {exc}", file=sys.stderr)
        return 1
    except Interrupted as exc:
        print(f"nrp: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("nrp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""The ``nrp`` command line.

Usage::

    nrp query "subclass_of(shop:'HealingSalve', C)"      # a table of answers
    nrp query --json "instance_of(X, shop:'Product')"
    nrp console                                          # SWI-Prolog toplevel with the KB
    nrp kb check                                         # HermiT consistency check
    nrp kb import-soma ~/soma                            # use the real SOMA + DUL
    nrp record --scenario hang --seed 7 -o demo.json     # a MuJoCo demonstration
    nrp neem export demo.json -o neem.ttl                # a trace's NEEM as Turtle / JSON-LD
    nrp neem ingest examples/demos/*.json                # check traces, build NEEMs
    nrp abstract demo.json [--json] [--max N]            # candidate task sequences + explanations
    nrp synth demo.json --scene lab -o out/              # a program for the lab workcell
    nrp run program.json --scene lab [--perturb 3] [--render out.png]   # execute it in MuJoCo
    nrp eval examples/demos --scene lab -o out/          # synthesize + execute every demo: table, CSV, plot

Each subcommand is a small function ``cmd_<name>(args) -> int`` (the exit
code); errors that users can fix print one line to stderr and exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Callable, Sequence

from kb.bridge import ONTOLOGY_DIR, PROLOG_DIR, PrologError, config_path, curie, soma_dir_setting


class UsageError(Exception):
    """A mistake the user can fix; printed as one line, exit status 2."""


# ---------------------------------------------------------------- query / console
def cmd_query(args: argparse.Namespace) -> int:
    from kb.bridge import KnowledgeBase

    with KnowledgeBase(timeout=args.timeout) as kb:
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
    swipl = shutil.which("swipl")
    if swipl is None:
        raise UsageError("swipl is not on PATH: run scripts/install.sh")
    argv = [swipl, "-q", str(PROLOG_DIR / "console.pl")]
    soma = args.soma_dir or soma_dir_setting()
    env = dict(os.environ)
    if soma:
        env["NRP_SOMA_DIR"] = str(Path(soma).resolve())
    os.execvpe(swipl, argv, env)
    return 0  # not reached


# ------------------------------------------------------------------------- kb
def cmd_kb_check(args: argparse.Namespace) -> int:
    from kb.consistency import check_consistency

    report = check_consistency(soma_dir=args.soma_dir)
    print(report.summary())
    return 0 if report.ok else 1


def cmd_kb_import_soma(args: argparse.Namespace) -> int:
    from kb.bridge import KnowledgeBase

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
    from kb.bridge import KnowledgeBase
    from synth import neem
    from synth.trace import TraceError, read_trace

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
    from kb.bridge import KnowledgeBase
    from synth import neem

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
def cmd_abstract(args: argparse.Namespace) -> int:
    from kb.bridge import KnowledgeBase
    from synth import neem
    from synth.abstraction import abstract
    from synth.trace import TraceError

    with KnowledgeBase() as kb:
        try:
            graph = neem.ingest(kb, args.trace)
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
    from kb.bridge import KnowledgeBase
    from sim.scene import SceneError
    from synth.program import to_text
    from synth.synthesis import synthesize
    from synth.trace import TraceError

    out = Path(args.output)
    with KnowledgeBase() as kb:
        try:
            result = synthesize(kb, args.trace, args.scene, all_programs=args.all)
        except (TraceError, SceneError) as exc:
            raise UsageError(str(exc)) from None
    out.mkdir(parents=True, exist_ok=True)
    report = result.report
    _write(out / "report.json", json.dumps(report.to_json(), indent=2) + "\n")
    _write(out / "report.txt", report.text() + "\n")
    for i, program in enumerate(result.programs):
        stem = "program" if i == 0 else f"program_{i + 1}"
        program.save(out / f"{stem}.json")
        _write(out / f"{stem}.txt", to_text(program))
    if result.program is None:
        print(f"no program: {report.failure or (report.attempts[-1].reason if report.attempts else 'no candidates')}"
              f" (see {out / 'report.txt'})", file=sys.stderr)
        return 1
    subs = ", ".join(sp.name for sp in result.program.subprograms)
    print(f"wrote {out / 'program.json'} and program.txt ({subs}); {len(report.attempts)} attempts, "
          f"{report.timings['total']:.2f} s; report in {out / 'report.txt'}")
    return 0


# ------------------------------------------------------------------- run / eval
def cmd_run(args: argparse.Namespace) -> int:
    if args.render:
        os.environ.setdefault("MUJOCO_GL", "osmesa")   # before mujoco is imported
    from kb.bridge import KnowledgeBase
    from sim.evaluate import goal_for, parse_goal, render
    from sim.execute import run_program
    from sim.scene import SceneError, load_scene
    from synth.program import Program, ProgramError

    try:
        program = Program.load(args.program)
    except (OSError, ValueError, ProgramError) as exc:
        raise UsageError(f"{args.program}: {exc}") from None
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
        render(scene, args.render)
        print(f"wrote {args.render}")
    return 0 if report.success and report.task_success is not False else 1


def cmd_eval(args: argparse.Namespace) -> int:
    import time

    from kb.bridge import KnowledgeBase
    from sim.evaluate import evaluate_demos, plot, table, write_csv
    from sim.scene import SceneError, load_scene

    folder = Path(args.folder)
    if not folder.is_dir() or not any(folder.glob("*.json")):
        raise UsageError(f"{folder}: no demonstrations (*.json) at its top level")
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def progress(row) -> None:
        print(f"{row.demo:<32} cands {row.candidates:>3} (tried {row.considered}), grounded {row.grounded}, "
              f"task {row.task_successes}/{row.executions}  [{row.synth_time:.1f} s + {row.exec_time:.1f} s]",
              flush=True)

    with KnowledgeBase() as kb:
        try:
            scene = load_scene(kb, args.scene)
        except SceneError as exc:
            raise UsageError(str(exc)) from None
        rows = evaluate_demos(kb, folder, scene, perturb_seeds=args.perturb_seeds,
                              max_candidates=args.max_candidates, progress=progress)
    wall = time.perf_counter() - t0
    write_csv(rows, out / "eval.csv")
    plot(rows, out / "eval.png", title=f"{folder.name} in scene {args.scene}")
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
    from sim.record import RecordingError, main_record

    try:
        trace = main_record(args.scenario, args.seed, args.output, interrupt=args.interrupt, glitch=args.glitch)
    except RecordingError as exc:
        print(f"nrp: the demonstration failed in the physics: {exc}", file=sys.stderr)
        return 1
    kinds = ", ".join(f"{s['type']}" for s in trace["states"] if s["type"] != "contact")
    print(f"wrote {args.output}: {trace['id']}, {len(trace['states'])} states ({kinds}, and contacts)")
    return 0


# ----------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nrp", description="Knowledge-driven robot program synthesis.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("query", help="answer one Prolog goal against the knowledge base")
    p.add_argument("goal", help="a Prolog goal, e.g. \"subclass_of(shop:'HealingSalve', C)\"")
    p.add_argument("--json", action="store_true", help="print the answers as JSON")
    p.add_argument("--max", type=int, default=100, help="at most this many answers (default 100)")
    p.add_argument("--timeout", type=float, default=10.0, help="time limit in seconds (default 10)")
    p.add_argument("--full-iris", action="store_true", help="print full IRIs instead of CURIEs")
    p.set_defaults(func=cmd_query)

    p = sub.add_parser("console", help="open the SWI-Prolog toplevel with the knowledge base loaded")
    p.add_argument("--soma-dir", help="load the real SOMA.owl and DUL.owl from this folder")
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
    p.set_defaults(func=cmd_abstract)

    p = sub.add_parser("synth", help="synthesize a robot program for a scene from a demonstration")
    p.add_argument("trace", help="an nrp-trace/1 file")
    p.add_argument("--scene", required=True, help="a scene name (lab, supermarket) or a path to its .xml/.ttl")
    p.add_argument("-o", "--output", required=True, help="folder for program.json, program.txt and the report")
    p.add_argument("--all", action="store_true", help="ground every candidate task sequence, not just the first")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("run", help="execute a program (JSON) in a scene's MuJoCo physics")
    p.add_argument("program", help="a program.json (nrp-program/1)")
    p.add_argument("--scene", required=True, help="a scene name (lab, supermarket) or a path to its .xml/.ttl")
    p.add_argument("--perturb", type=int, metavar="SEED", help="perturb the bars and products with this seed")
    p.add_argument("--render", metavar="PNG", help="write an image of the final state (offscreen, OSMesa)")
    p.add_argument("--goal", metavar="REL:OBJ:TARGET",
                   help="e.g. hangs_on:HealingSalve_0:ShelfMountingBar_0 (default: inferred from the program)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("eval", help="synthesize and execute every demonstration of a folder: table, CSV, plot")
    p.add_argument("folder", help="a folder of nrp-trace/1 files (its top level only)")
    p.add_argument("--scene", required=True, help="a scene name (lab, supermarket) or a path to its .xml/.ttl")
    p.add_argument("-o", "--output", default="eval_out", help="folder for eval.csv and eval.png (default eval_out)")
    p.add_argument("--perturb-seeds", type=int, default=0,
                   help="each program runs unperturbed and once per seed 0..N-1 (default 0: unperturbed only)")
    p.add_argument("--max-candidates", type=int, default=4,
                   help="candidate task sequences synthesis grounds per demo (default 4)")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("record", help="record a scripted demonstration in the MuJoCo supermarket")
    p.add_argument("--scenario", required=True, choices=["hang", "unhang", "place"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--interrupt", action="store_true", help="the first support is interrupted and resumed")
    p.add_argument("--glitch", action="store_true", help="the product slips, touches the floor, is picked up again")
    p.add_argument("-o", "--output", required=True, help="demo.json or demo.json.gz")
    p.set_defaults(func=cmd_record)

    neem = sub.add_parser("neem", help="demonstrations as NEEMs").add_subparsers(dest="neem_command",
                                                                               required=True, metavar="ACTION")
    p = neem.add_parser("export", help="write the NEEM of a trace as Turtle (.ttl) or JSON-LD (.jsonld)")
    p.add_argument("trace", help="an nrp-trace/1 file (.json or .json.gz)")
    p.add_argument("-o", "--output", required=True, help="neem.ttl or neem.jsonld")
    p.set_defaults(func=cmd_neem_export)
    p = neem.add_parser("ingest", help="check traces and build their NEEMs; bad ones are reported, not fatal")
    p.add_argument("traces", nargs="+", help="nrp-trace/1 files")
    p.add_argument("--save", help="save a snapshot of the resulting knowledge base to this file")
    p.set_defaults(func=cmd_neem_ingest)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except UsageError as exc:
        print(f"nrp: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

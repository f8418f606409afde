"""Demonstration + scene -> source program: task abstraction, grounding, backtracking.

:func:`synthesize` puts the demonstration's NEEM in the knowledge base, asks for its
candidate task sequences (most specific first), and grounds each in the scene:

1. object designators for the demonstrated objects (with what the tasks need of them) are
   resolved in the scene by the knowledge base, relaxing types when needed;
2. each task's action designator yields alternative motion sequences, validated in the
   kinematic :class:`~nrp.synth.world.World` (IK, joint limits, collision-free paths, gripper
   opening);

an unreachable or colliding motion makes the search try the task's next grounding, then
the previous task's next one, then the next object assignment, then the next candidate
sequence. It stops at the first fully grounded program unless ``all_programs``; the report
says what was tried and why each rejected attempt was rejected.

**Verification in the physics** (``verify=True``, what every entry point does unless told
``--no-verify``): each task's grounded motions are run in the scene's MuJoCo physics right
after they are grounded, from where the previous tasks left the physics, and the next task is
grounded on what the physics then says (the product where it really lies, the robot where it
really stopped), never on poses the kinematic world predicted open-loop. A skill that fails
there is one more reason to try the task's next grounding (reported as ``in the physics:
...``); at the end the program's goal (:func:`nrp.synth.goal.goal_for`) must hold after the
physics settles, and the whole program must succeed again from the reset scene perturbed by
each of ``verify_seeds`` (:func:`nrp.sim.skills.perturb.perturb`). A goal that already holds
at reset is noted (``goal holds before the run``): the check then says nothing. The scene is
reset afterwards.

Usage::

    from nrp.sim.scene import load_scene
    from nrp.synth.neem import read_demonstration
    from nrp.synth.synthesis import synthesize
    trace = read_demonstration(kb, "examples/demos/hang_healingsalve_00.json")
    result = synthesize(kb, trace, load_scene(kb, "lab"))
    result.program            # nrp.formats.program.Program, or None
    print(result.report.text())
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from nrp.formats.namespaces import curie, expand
from nrp.formats.program import Program, Provenance, Subprogram
from nrp.formats.trace import Trace
from nrp.kb import queries
from nrp.kb.bridge import KnowledgeBase
from nrp.sim.control import Controller
from nrp.sim.scene import Scene
from nrp.sim.skills.execute import Checkpoint, checkpoint, restore, run_program, run_skills
from nrp.sim.skills.goals import check_goal
from nrp.sim.skills.perturb import unperturb
from nrp.synth import neem
from nrp.synth.abstraction import TaskCandidate, abstract
from nrp.synth.actions import GROUNDINGS, OBJECT_REQUIREMENTS, ROLE_REQUIREMENTS, TASK_REQUIREMENTS, Context
from nrp.synth.designators import Knowledge, ObjectDesignator, ObjectGrounding, resolve_objects
from nrp.synth.goal import goal_for
from nrp.synth.world import World


@dataclass
class Attempt:
    """One candidate task sequence grounded with one object assignment, and what came of it."""

    candidate: int
    tasks: list[str]
    assignment: dict[str, str]
    relaxations: list[str]
    ok: bool
    reason: str = ""


@dataclass
class SynthesisReport:
    """What synthesis tried: the attempts in order, the number of candidates, stage timings (s)."""

    trace_id: str
    scene: str
    candidates: int = 0
    attempts: list[Attempt] = field(default_factory=list)
    failure: str | None = None
    timings: dict[str, float] = field(default_factory=dict)
    #: with verification: task runs in the physics, and runs answered from earlier ones
    physics_runs: tuple[int, int] = (0, 0)
    #: with verification: searches of a run of tasks answered by the same run failing before
    #: from the same physics state (for another candidate or object assignment)
    pruned: int = 0

    @property
    def grounded_candidates(self) -> int:
        """How many candidate sequences grounded to a program (the seed's "Plan succ.")."""
        return len({a.candidate for a in self.attempts if a.ok})

    def no_program_reason(self) -> str:
        """Why no program came out: the abstraction's failure, else the last attempt's reason."""
        if self.failure:
            return self.failure
        if self.attempts:
            return self.attempts[-1].reason or "no grounding"
        return "no candidate task sequences"

    def to_json(self) -> dict:
        return asdict(self) | {"grounded_candidates": self.grounded_candidates}

    def text(self) -> str:
        lines = [f"synthesis of {self.trace_id} in scene {self.scene}: {self.candidates} candidate task "
                 f"sequences, {self.grounded_candidates} grounded"]
        if self.failure:
            lines.append(f"  {self.failure}")
        for a in self.attempts:
            status = "ok" if a.ok else "rejected"
            lines.append(f"  candidate {a.candidate}: {status}: {', '.join(a.tasks)}")
            lines.append(f"      objects: {', '.join(f'{k} -> {v}' for k, v in a.assignment.items())}")
            lines.extend(f"      relaxed: {r}" for r in a.relaxations)
            if a.reason:
                lines.append(f"      why: {a.reason}")
        lines.append("  time: " + ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in self.timings.items()))
        if any(self.physics_runs):
            lines.append(f"  physics: {self.physics_runs[0]} task runs, {self.physics_runs[1]} more answered by them, "
                         f"{self.pruned} searches cut short by a run of tasks that failed from the same state")
        return "\n".join(lines)


@dataclass
class SynthesisResult:
    programs: list[Program]
    report: SynthesisReport

    @property
    def program(self) -> Program | None:
        """The first grounded program, if any."""
        return self.programs[0] if self.programs else None


#: how long (s, simulated) grounding waits at most for moving objects to come to rest, in steps of
REST_MAX, REST_STEP = 1.5, 0.05
#: below these speeds (m/s, rad/s) a free object is at rest
REST_SPEED, REST_SPIN = 0.005, 0.05


def _moving(ctl: Controller) -> bool:
    """Whether a free object of the scene (a product) moves faster than :data:`REST_SPEED`."""
    m, d = ctl.model, ctl.data
    for j in np.flatnonzero(m.jnt_type == 0):          # mjJNT_FREE
        v = d.qvel[m.jnt_dofadr[j]:m.jnt_dofadr[j] + 6]
        if np.linalg.norm(v[:3]) > REST_SPEED or np.linalg.norm(v[3:]) > REST_SPIN:
            return True
    return False


class _Physics:
    """The scene's physics during verification: one controller, checkpoints to go back to."""

    def __init__(self, scene: Scene, seeds: tuple[int, ...], max_task_states: int = 3):
        self.scene, self.seeds = scene, tuple(seeds)
        unperturb(scene)
        scene.reset()
        self.ctl = Controller(scene, record=False)
        self.start = checkpoint(self.ctl)
        self.time = 0.0          # wall time spent in the physics (s)
        self.runs = self.reused = 0
        # (checkpoint, skills) -> outcome: the physics is deterministic, so the same skills from
        # the same state end the same way; candidates sharing their first tasks run them once.
        # The checkpoints are kept alive by the key's owner list, so their ids stay unique.
        self._done: dict[tuple, tuple[Checkpoint | None, str]] = {}
        self._keep: list[Checkpoint] = [self.start]
        # id(checkpoint) -> the checkpoint where what moves there has come to rest (grounding reads it)
        self._rest: dict[int, Checkpoint] = {}
        # (id(checkpoint), task key, next task key) -> the task's alternatives grounded there, and
        # why the others were dropped: the same task from the same state grounds the same way,
        # whatever the candidate or the objects of the tasks after the next one
        self.alternatives: dict[tuple, tuple[_Lazy, list[str]]] = {}
        # id(checkpoint) -> [(keys of the tasks from there, why they failed)]: a run of tasks that
        # failed from a state (every alternative of its tasks, in the physics or the kinematics)
        # fails again for every candidate and object assignment that shares the state and the run
        self.failed: dict[int, list[tuple[tuple, list[str]]]] = {}
        self.pruned = 0          # subtrees answered by ``failed``
        # (task key, next task key) -> the states it failed from (ids) and why; from
        # ``max_task_states`` of them it is given up (``cut``): not tried from any other state
        self.max_task_states = max_task_states
        self.task_failures: dict[tuple, tuple[set[int], list[str]]] = {}
        self.cut: dict[tuple, str] = {}
        self.pulled = 0          # alternatives asked of the grounding rules

    def run(self, cp: Checkpoint, task: TaskCandidate, motions) -> tuple[Checkpoint | None, str]:
        """Run one task's motions from ``cp``; the checkpoint after them, or None and why."""
        prov = Provenance(expand(task.type), (task.action,), (), ())
        skills = [m.to_skill(prov) for m in motions]
        key = (id(cp), json.dumps([sk.to_json() for sk in skills], sort_keys=True))
        if key in self._done:
            self.reused += 1
            return self._done[key]
        t = time.perf_counter()
        restore(self.ctl, cp)
        ok, results = run_skills(self.ctl, skills)
        self.runs += 1
        self.time += time.perf_counter() - t
        if not ok:
            last = results[-1]
            out = None, f"{task.type} ({task.action}): in the physics: {last.skill} failed: {last.reason}"
        else:
            out = checkpoint(self.ctl), ""
            self._keep.append(out[0])
        self._done[key] = out
        return out

    def at_rest(self, cp: Checkpoint) -> None:
        """Put the physics where grounding reads it after ``cp``: ``cp`` itself, or if an object
        still moves there (a product let go falls and slides into the basket), the state it
        comes to rest in with the robot holding still (at most :data:`REST_MAX` s later).

        The motions then run from ``cp`` itself, as the program will: the next task's approach
        takes longer than the fall, so it meets the product where it came to rest, not where
        it was let go (grasping where it was let go closes on nothing)."""
        rest = self._rest.get(id(cp))
        if rest is None:
            t = time.perf_counter()
            restore(self.ctl, cp)
            waited = 0.0
            while _moving(self.ctl) and waited < REST_MAX:
                self.ctl.hold(REST_STEP)
                waited += REST_STEP
            rest = checkpoint(self.ctl) if waited else cp
            self._rest[id(cp)] = rest
            self._keep.append(rest)
            self.time += time.perf_counter() - t
        restore(self.ctl, rest)

    def grounding(self, scene, knowledge, task, assignment, nxt, world, cp, key) -> tuple[_Lazy, list[str]]:
        """``task``'s alternatives grounded from ``cp`` at rest (lazily, once per state, task and
        next task: ``key``), and the reasons of the ones dropped so far."""
        memo_key = (id(cp), key)
        if memo_key not in self.alternatives:
            rule = GROUNDINGS.get(task.type)
            ctx = Context(scene, knowledge, task, assignment, nxt, [])
            if rule is None:
                ctx.reasons.append(f"{task.type}: no action designator for this task type")
                source = iter(())
            else:
                self.at_rest(cp)
                source = rule(ctx, self.sync(world))
            # every further alternative is grounded on the state at rest, whatever ran since
            def before():
                self.pulled += 1
                self.at_rest(cp)
            self.alternatives[memo_key] = (_Lazy(source, before=before), ctx.reasons)
        return self.alternatives[memo_key]

    def sync(self, world: World) -> World:
        """The kinematic world as the physics has it now: joints, and the held object's grip."""
        w = World(self.scene, self.ctl.q(), world.held, None, world.path_steps)
        if world.held is not None:
            w.held_in_tcp = np.linalg.inv(w.tcp_matrix()) @ self.scene.frame_matrix(world.held)
        return w

    def finish(self, cp: Checkpoint, program: Program) -> tuple[str, str]:
        """``(why not, note)``: why ``program`` (whose skills ran up to ``cp``) is not verified
        ("" if it is), and what the goal check said."""
        t = time.perf_counter()
        try:
            goal = goal_for(program, self.scene)
            if goal is None:
                return "no goal to check in the physics: the program leaves no object anywhere", ""
            restore(self.ctl, self.start)
            before = check_goal(self.scene, goal)
            restore(self.ctl, cp)
            self.ctl.hold(0.5)
            after = check_goal(self.scene, goal)
            if not after:
                return f"in the physics the goal does not hold at the end: {after.reason}", ""
            for seed in self.seeds:
                report = run_program(program, self.scene, perturb_seed=seed, goal=goal, record=False)
                unperturb(self.scene)
                if not report.task_success:
                    what = report.failed or (report.goal.reason if report.goal else "")
                    return f"in the physics perturbed by seed {seed}: {what}", ""
            return "", ("goal holds before the run: " if before else "") + after.reason
        finally:
            self.time += time.perf_counter() - t

    def close(self) -> None:
        unperturb(self.scene)
        self.scene.reset()


def synthesize(kb: KnowledgeBase, trace: Trace, scene: Scene, *,
               all_programs: bool = False, max_candidates: int = 200, max_assignments: int = 64,
               verify: bool = False, verify_seeds: tuple[int, ...] = (), tolerances=None,
               max_task_states: int = 3) -> SynthesisResult:
    """Synthesize a program for ``scene`` from the demonstration ``trace`` (see the module doc).

    ``trace`` is a read trace (:func:`nrp.synth.neem.read_demonstration` checks one against the
    knowledge base), ``scene`` a loaded one (:func:`nrp.sim.scene.load_scene`). ``verify``: run
    every grounded task in the physics (module docs), the finished program also perturbed by
    each of ``verify_seeds``. ``tolerances``: the NEEM's timing tolerances
    (:class:`nrp.formats.timeline.Tolerances`; default: the knowledge base's).
    ``max_task_states``: with verification, a task (with its objects and the next task) that
    failed from that many different physics states the earlier tasks left (every alternative of
    it, in the kinematics or the physics) is given up: every candidate and object assignment
    that needs it is rejected at once, with its reasons (a cutoff per task).
    """
    t0 = t1 = time.perf_counter()
    neem.ingest(kb, trace, tolerances)
    t2 = time.perf_counter()
    abstraction = abstract(kb, trace.id, max_candidates=max_candidates)
    t3 = time.perf_counter()
    report = SynthesisReport(trace.id, scene.name, candidates=len(abstraction.candidates),
                             failure=None if abstraction.failure is None else str(abstraction.failure))
    knowledge = Knowledge(kb)
    programs: list[Program] = []
    memo: dict = {}
    physics = _Physics(scene, verify_seeds, max_task_states) if verify else None
    try:
        # most specific first across candidates too: first only the least relaxed objects, then any
        for relax in (False, True):
            for index, candidate in enumerate(abstraction.candidates, start=1):
                if all_programs and any(a.ok and a.candidate == index for a in report.attempts):
                    continue
                for program in _ground_candidate(kb, scene, knowledge, trace, index, candidate, report,
                                                 max_assignments, memo, relax, physics):
                    programs.append(program)
                    break
                if programs and not all_programs:
                    break
            if programs and not all_programs:
                break
    finally:
        if physics is not None:
            physics.close()
    t4 = time.perf_counter()
    physics_time = physics.time if physics is not None else 0.0
    report.timings = {"neem": t2 - t1, "abstraction": t3 - t2, "grounding": t4 - t3 - physics_time}
    if physics is not None:
        report.timings["physics"] = physics_time
        report.physics_runs = (physics.runs, physics.reused)
        report.pruned = physics.pruned
    report.timings["total"] = t4 - t0
    return SynthesisResult(programs, report)


def _ground_candidate(kb, scene, knowledge, trace, index, candidate, report, max_assignments, memo, relax,
                      physics=None):
    """Programs from one candidate, one per object assignment that grounds. Without ``relax``
    only the least relaxed objects of each designator are tried; with it, only the others."""
    designators = _object_designators(kb, trace, candidate)
    types = [t.type for t in candidate]
    tried = fresh = 0
    least: dict[str, int] = {}
    for assignment in resolve_objects(kb, scene, designators):
        tried += 1
        if fresh >= max_assignments or tried > 50 * max_assignments:
            break
        if not least:
            least = {k: g.relaxation.steps for k, g in assignment.items()}  # the first is the least relaxed
        if relax != any(g.relaxation.steps > least[k] for k, g in assignment.items()):
            continue
        if any(len({assignment[p.filler].iri for p in t.parameters}) < len(t.parameters) for t in candidate):
            continue  # one object playing two roles of one task (a product supporting itself)
        known = _progress(memo, physics)
        reasons: list[str] = []
        if physics is None:
            motions = _ground_tasks(scene, knowledge, candidate, assignment, 0, World(scene), reasons, memo)
        else:
            restore(physics.ctl, physics.start)
            def finish(cp, grounded):
                return physics.finish(cp, _program(trace, scene, candidate, assignment, grounded))
            motions = _ground_verified(scene, knowledge, candidate, assignment, 0, World(scene), reasons,
                                       physics, physics.start, finish)
        names = {k: curie(g.iri).rsplit("#", 1)[-1] for k, g in assignment.items()}
        relaxed = [f"{k}: {g.relaxation}" for k, g in assignment.items() if g.relaxation.steps]
        if motions is None:
            if _progress(memo, physics) == known:
                continue  # failed on groundings already tried: the same objects in the failing tasks
            fresh += 1
            report.attempts.append(Attempt(index, types, names, relaxed, False,
                                           reasons[-1] if reasons else "no grounding"))
            continue
        program = _program(trace, scene, candidate, assignment, motions)
        note = "verified in the physics: " + motions.verification if physics is not None else ""
        report.attempts.append(Attempt(index, types, names, relaxed, True, note))
        yield program
    if tried == 0 and not relax:
        report.attempts.append(Attempt(index, types, {}, [], False,
                                       "no scene objects for the demonstrated ones: "
                                       + "; ".join(f"{d.key} ({curie(d.demo_type)}, needs {', '.join(d.requirements)})"
                                                   for d in designators)))


def _progress(memo: dict, physics: _Physics | None):
    """What grounding has computed so far: an attempt that leaves it unchanged failed on answers
    known from earlier attempts (kinematic groundings in ``memo``; with verification, physics runs,
    grounded task states and alternatives asked of the rules)."""
    if physics is None:
        return len(memo)
    return physics.runs, len(physics.alternatives), physics.pulled


def _object_designators(kb: KnowledgeBase, trace: Trace, candidate: list[TaskCandidate]) -> list[ObjectDesignator]:
    """One designator per demonstrated object the tasks use, with everything they need of it."""
    needs: dict[str, list[str]] = {}
    for task in candidate:
        for p in task.parameters:
            reqs = needs.setdefault(p.filler, [])
            extra = ROLE_REQUIREMENTS.get(p.role, OBJECT_REQUIREMENTS) + TASK_REQUIREMENTS.get((task.type, p.role), ())
            reqs.extend(r for r in extra if r not in reqs)
    out = []
    for filler, reqs in needs.items():
        iri = neem.individual(trace.id, filler)
        demo_type = queries.asserted_type(kb, iri)
        out.append(ObjectDesignator(filler, iri, demo_type, tuple(reqs)))
    # the most constrained last: Prolog varies the last designator fastest, and the objects
    # with the most requirements (the product) are the likeliest cause of a failure
    return sorted(out, key=lambda d: len(d.requirements))


def _ground_tasks(scene, knowledge, candidate, assignment, i, world, reasons, memo):
    """Motions for tasks i.. (depth first, backtracking over each task's groundings), or None.

    ``memo`` maps a grounded prefix (task types, actions and objects so far) to its
    alternatives, so candidates and assignments that share a prefix do not ground it
    twice; a prefix that failed stays failed.
    """
    if i == len(candidate):
        return []
    task = candidate[i]
    nxt = candidate[i + 1] if i + 1 < len(candidate) else None
    key = tuple(_task_key(t, assignment) for t in candidate[:i + 1]) + (_task_key(nxt, assignment),)
    if key not in memo:
        rule = GROUNDINGS.get(task.type)
        ctx = Context(scene, knowledge, task, assignment, nxt, [])
        if rule is None:
            ctx.reasons.append(f"{task.type}: no action designator for this task type")
        memo[key] = (_Lazy(rule(ctx, world) if rule else iter(())), ctx.reasons)
    alternatives, why = memo[key]
    for after, motions in alternatives:
        rest = _ground_tasks(scene, knowledge, candidate, assignment, i + 1, after, reasons, memo)
        if rest is not None:
            return [(task, motions)] + rest
    reasons.extend(r for r in why if r not in reasons)
    return None


class _GivenUp(Exception):
    """A task of the candidate was given up (:attr:`_Physics.cut`): the candidate with these
    objects cannot be verified, whatever its other tasks do (the message says why)."""


class _Grounded(list):
    """The grounded ``(task, motions)`` pairs of a verified program and what verification said."""

    verification = ""


def _ground_verified(scene, knowledge, candidate, assignment, i, world, reasons, physics, cp, finish, prefix=()):
    """As :func:`_ground_tasks`, each task's motions run in the physics from ``cp`` (the state
    the previous tasks left) and the next task grounded on the physics' state once what moves
    has come to rest (:meth:`_Physics.at_rest`); at the end ``finish(cp, grounded)`` must accept
    the program (goal and perturbations, :meth:`_Physics.finish`). ``prefix``: the tasks
    grounded so far with their motions.

    What the physics said is not asked twice: a task's alternatives from one state are grounded
    once (``physics.alternatives``), the same motions from the same state run once
    (:meth:`_Physics.run`), and a run of tasks that failed from a state is not searched again
    for another candidate or object assignment that shares it (``physics.failed``): the search
    backs up to the task before that run at once, with the reasons it failed the first time.
    """
    # a task given up anywhere below ends the search of this candidate with these objects
    keys = [_task_key(t, assignment) for t in candidate] + [None]
    for k in zip(keys, keys[1:]):
        if k in physics.cut:
            physics.pruned += 1
            reasons.append(physics.cut[k])
            return None
    try:
        return _verify_from(scene, knowledge, candidate, assignment, i, world, reasons, physics, cp, finish,
                            prefix)[0]
    except _GivenUp as exc:
        reasons.append(str(exc))
        return None


def _verify_from(scene, knowledge, candidate, assignment, i, world, reasons, physics, cp, finish, prefix):
    """``(grounded or None, deepest)``: :func:`_ground_verified` and the index of the deepest
    task the search asked for groundings (``len(candidate)``: it reached the goal check)."""
    if i == len(candidate):
        grounded = _Grounded(prefix)
        why, note = finish(cp, grounded)
        if why:
            reasons.append(why)
            return None, i
        grounded.verification = note
        return grounded, i
    # a subtree's outcome depends on the state, its tasks and objects, and the task after the
    # deepest one it grounded (a rule reads the next task: where to carry the product to)
    keys = tuple(_task_key(t, assignment) for t in candidate[i:]) + (None,)
    for span, why in physics.failed.get(id(cp), ()):
        if keys[:len(span)] == span:
            physics.pruned += 1
            reasons.extend(r for r in why if r not in reasons)
            return None, i + len(span) - 2
    task = candidate[i]
    nxt = candidate[i + 1] if i + 1 < len(candidate) else None
    if keys[:2] in physics.cut:
        raise _GivenUp(physics.cut[keys[:2]])
    mine: list[str] = []           # why this subtree failed, kept for the ones that share it
    alternatives, dropped = physics.grounding(scene, knowledge, task, assignment, nxt, world, cp, keys[:2])
    deepest = i
    for after, motions in alternatives:
        cp_after, why = physics.run(cp, task, motions)
        if cp_after is None:
            if why not in mine:
                mine.append(why)
            continue
        done, d = _verify_from(scene, knowledge, candidate, assignment, i + 1, after, mine, physics, cp_after,
                               finish, (*prefix, (task, motions)))
        deepest = max(deepest, d)
        if done is not None:
            return done, deepest
    mine.extend(r for r in dropped if r not in mine)
    if not mine:
        mine.append(f"{task.type} ({task.action}): no grounding")
    if deepest < len(candidate):   # the goal check reads the whole program: not shared
        physics.failed.setdefault(id(cp), []).append((keys[:deepest - i + 2], mine))
    if deepest == i:               # the task itself failed from this state: count it
        states, why = physics.task_failures.setdefault(keys[:2], (set(), []))
        states.add(id(cp))
        why[:] = mine
        if len(states) >= physics.max_task_states:
            physics.cut[keys[:2]] = (f"{task.type} ({task.action}): given up after failing from {len(states)} "
                                     f"states the earlier tasks left: {mine[-1]}")
    reasons.extend(r for r in mine if r not in reasons)
    return None, deepest


class _Lazy:
    """A re-iterable view of a generator: items are computed once, when first asked for."""

    def __init__(self, items, before=None):
        self._items, self._done = [], []
        self._source = iter(items)
        self._before = before          # called before each item is computed (sets up what it reads)

    def __iter__(self):
        i = 0
        while True:
            if i < len(self._items):
                yield self._items[i]
            elif self._source is None:
                return
            else:
                try:
                    if self._before is not None:
                        self._before()
                    self._items.append(next(self._source))
                except StopIteration:
                    self._source = None
                    return
                yield self._items[i]
            i += 1


def _task_key(task, assignment):
    if task is None:
        return None
    return (task.type, task.action, task.actions,
            tuple((p.role, assignment[p.filler].iri) for p in task.parameters if p.filler in assignment))


def _identifier(text: str) -> str:
    name = re.sub(r"\W+", "_", text).strip("_") or "program"
    return name if not name[0].isdigit() else "p_" + name


def _program(trace: Trace, scene: Scene, candidate, assignment: dict[str, ObjectGrounding], grounded) -> Program:
    subprograms = []
    used: dict[str, int] = {}
    for task, motions in grounded:
        if not motions:
            continue
        base = re.sub(r"(?<!^)(?=[A-Z])", "_", _identifier(task.type.split(":", 1)[1])).lower()
        used[base] = used.get(base, 0) + 1
        name = base if used[base] == 1 else f"{base}_{used[base]}"
        states = sorted({s for step in task.proof for s in step.trace_states})
        facts = tuple(f"{p.filler} -> {curie(assignment[p.filler].iri).rsplit('#', 1)[-1]} "
                      f"({assignment[p.filler].relaxation})" for p in task.parameters if p.filler in assignment)
        prov = Provenance(expand(task.type), (task.action,), tuple(states), facts)
        skills = []
        seen: dict[str, int] = {}
        for m in motions:
            seen[m.name] = seen.get(m.name, 0) + 1
            if seen[m.name] > 1:
                m.name = f"{m.name}_{seen[m.name]}"
            skills.append(m.to_skill(prov))
        subprograms.append(Subprogram(name, expand(task.type), task.task, tuple(skills), prov))
    return Program(
        _identifier(f"{trace.id}_{scene.name}"),
        description=f"Synthesized from demonstration {trace.id} for scene {scene.name}: "
                    + ", ".join(t.type for t in candidate) + ".",
        scene=scene.name, robot="ur5e_2f85", subprograms=tuple(subprograms),
        provenance=Provenance(trace.task, tuple(t.action for t in candidate), (),
                              (f"candidate task sequence: {', '.join(t.type for t in candidate)}",),
                              f"synthesised from demonstration {trace.id}"))

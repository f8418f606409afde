"""Task abstraction from Python: which task sequences does a demonstration execute?

The reasoning is Prolog's (``kb/prolog/abstraction.pl``, ``tasks.pl``); this module asks
for the candidates of a NEEM already in the knowledge base and turns them into typed
values with their explanations.

Usage::

    from nrp.synth import neem
    from nrp.synth.abstraction import abstract

    neem.ingest(kb, "examples/demos/hang_healingsalve_00.json")
    result = abstract(kb, "hang_healingsalve_s0100", max_candidates=20)
    result.candidates[0]            # [TaskCandidate(type='soma:Grasping', ...), ...]
    print(result.explain())         # each task, its conditions, situations and trace states
    result.failure                  # None, or why there is no consistent interpretation
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from nrp.formats.namespaces import curie
from nrp.kb import queries
from nrp.kb.bridge import KnowledgeBase
from nrp.synth.neem import trace_local


@dataclass(frozen=True)
class Parameter:
    """A task parameter: the ``role`` (CURIE) and the demonstrated object that filled it (trace
    id), ``None`` if no condition bound it (printed as ``_``)."""

    role: str
    filler: str | None

    def __str__(self) -> str:
        return f"{self.role}={'_' if self.filler is None else self.filler}"


@dataclass(frozen=True)
class ProofStep:
    """One condition that held: ``held`` in a situation (with its trace states), ``absent`` in
    every situation of the scope (a ``none(...)`` condition), a ``fact`` about a parameter, or a
    ``measured`` TF value.

    ``condition`` is the condition as the condition language writes it (``kb/prolog/conditions.pl``:
    negations as ``none(R)`` and ``not_a(X, C)``, an unbound role as ``_``); ``negated``,
    ``relation`` and ``args`` are the same machine-readable: whether it is a negation, the
    relation (or fact) name under it, and its arguments (names, numbers, ``None`` for unbound)::

        ProofStep("absent", "none(grasped(Salve_0, _))", "initial", negated=True, relation="grasped",
                  args=("Salve_0", None))
    """

    kind: str
    condition: str
    scope: str | None = None
    situation: str | None = None
    trace_states: tuple[str, ...] = ()
    value: float | None = None
    negated: bool = False
    relation: str | None = None
    args: tuple[Any, ...] = ()

    def __str__(self) -> str:
        if self.kind == "held":
            return f"{self.scope}: {self.condition} in {self.situation} (trace states {', '.join(self.trace_states)})"
        if self.kind == "absent":
            return f"{self.scope}: {self.condition}: in no situation"
        if self.kind == "measured":
            return f"{self.condition}: measured {self.value:.3f} m"
        if self.kind == "merged":
            return f"merged {', '.join(self.trace_states)}: {self.condition}"
        return self.condition


@dataclass(frozen=True)
class TaskCandidate:
    """One task of a candidate sequence: the task individual, its type (CURIE), the action
    (trace-local name) that executes it, the action's time span, parameters and proof.

    ``actions``: every action that executes it; more than one when abstraction merged a run
    of consecutive actions into this task (its proof then begins with a ``merged`` step that
    says why)."""

    task: str
    type: str
    action: str
    start: float
    end: float
    parameters: tuple[Parameter, ...]
    proof: tuple[ProofStep, ...]
    actions: tuple[str, ...] = ()

    @property
    def merged(self) -> bool:
        """Whether several consecutive actions execute this task."""
        return len(self.actions) > 1


@dataclass(frozen=True)
class Reason:
    """Why ``task_type`` does not fit: ``condition`` failed in ``scope`` (``initial``/``runtime``/``terminal``);
    ``negated``, ``relation`` and ``args`` as in :class:`ProofStep`."""

    task_type: str
    scope: str
    condition: str
    negated: bool = False
    relation: str | None = None
    args: tuple[Any, ...] = ()

    def __str__(self) -> str:
        when = {"initial": "at the start", "runtime": "throughout", "terminal": "at the end",
                "after": "right after the end"}[self.scope]
        return f"{self.task_type}: {self.condition} does not hold {when}"


@dataclass(frozen=True)
class Failure:
    """No consistent interpretation: ``action`` (from ``start`` to ``end``) must execute a task
    (a grasp begins or ends, or a held object's relations change) and none fits."""

    action: str
    start: float
    end: float
    reasons: tuple[Reason, ...]

    def __str__(self) -> str:
        head = (f"no consistent interpretation: action {self.action} ({self.start:.2f}-{self.end:.2f} s) "
                f"changes what the hand holds but no task fits it")
        return "\n".join([head] + [f"  {r}" for r in self.reasons[:5]])


@dataclass
class Abstraction:
    """The candidates of one demonstration, most specific first, or its failure."""

    trace_id: str
    candidates: list[list[TaskCandidate]] = field(default_factory=list)
    truncated: bool = False
    failure: Failure | None = None

    def type_sequences(self) -> list[list[str]]:
        """The candidates as lists of task-type CURIEs."""
        return [[t.type for t in c] for c in self.candidates]

    def to_json(self) -> dict[str, Any]:
        return {"trace_id": self.trace_id, "truncated": self.truncated,
                "candidates": [[asdict(t) for t in c] for c in self.candidates],
                "failure": asdict(self.failure) if self.failure else None}

    def explain(self, limit: int | None = None) -> str:
        """Human-readable text: every candidate with each task's parameters and proof."""
        if self.failure:
            return str(self.failure)
        lines = []
        for i, cand in enumerate(self.candidates[:limit], start=1):
            lines.append(f"candidate {i}: " + ", ".join(t.type for t in cand))
            for t in cand:
                params = ", ".join(str(p) for p in t.parameters)
                by = " + ".join(t.actions) if t.merged else t.action
                lines.append(f"  {t.type} by {by} [{t.start:.2f}-{t.end:.2f} s] ({params})")
                lines.extend(f"      {step}" for step in t.proof)
        if self.truncated:
            lines.append("(more candidates exist)")
        return "\n".join(lines)


class _Names:
    """Shortens IRIs for display: NEEM individuals to their trace ids, ontology terms to CURIEs."""

    def __init__(self, trace_id: str):
        self.trace_id = trace_id

    def name(self, iri: Any) -> str:
        if not isinstance(iri, str):
            return self.term(iri)
        local = trace_local(self.trace_id, iri)
        return curie(iri) if local is None else local

    def term(self, value: Any) -> str:
        """Render a JSON term from the bridge (``{"functor", "args"}``) as Prolog-like text; an
        unbound variable (JSON null) is ``_``."""
        if value is None:
            return "_"
        if isinstance(value, dict):
            return f"{value['functor']}({', '.join(self.term(a) for a in value['args'])})"
        if isinstance(value, list):
            return "[" + ", ".join(self.term(v) for v in value) + "]"
        if isinstance(value, str):
            return self.name(value) if "://" in value else value
        return repr(value)

    def value(self, value: Any) -> Any:
        """A JSON term's argument as data: ``None`` if unbound, numbers as they are, names for
        IRIs, text for compound terms."""
        if value is None or isinstance(value, (int, float)):
            return value
        return self.term(value)

    def condition(self, cond: Any, negated: bool = False) -> dict[str, Any]:
        """``condition``, ``negated``, ``relation`` and ``args`` of a condition term; ``negated``
        wraps a relation that held in no situation (an ``absent`` step) in ``none(...)``.

        >>> _Names("t").condition({"functor": "grasped", "args": ["x", None]}, negated=True)
        {'condition': 'none(grasped(x, _))', 'negated': True, 'relation': 'grasped', 'args': ('x', None)}
        """
        text = self.term(cond)
        if negated:
            text = f"none({text})"
        elif isinstance(cond, dict) and cond["functor"] in ("none", "not_a"):
            negated = True
            cond = cond["args"][0] if cond["functor"] == "none" else {"functor": "is_a", "args": cond["args"]}
        if isinstance(cond, dict):
            return {"condition": text, "negated": negated, "relation": cond["functor"],
                    "args": tuple(self.value(a) for a in cond["args"])}
        return {"condition": text, "negated": negated, "relation": text, "args": ()}


def _proof_step(names: _Names, step: dict) -> ProofStep:
    kind, args = step["functor"], step["args"]
    if kind == "held":
        scope, cond, situation, states = args
        return ProofStep("held", scope=scope, situation=names.name(situation), trace_states=tuple(states),
                         **names.condition(cond))
    if kind == "absent":
        return ProofStep("absent", scope=args[0], **names.condition(args[1], negated=True))
    if kind == "measured":
        return ProofStep("measured", value=float(args[1]), **names.condition(args[0]))
    if kind == "merged":
        actions, because = args
        return ProofStep("merged", str(because), trace_states=tuple(names.name(a) for a in actions),
                         relation="merged")
    return ProofStep("fact", **names.condition(args[0]))


def abstract(kb: KnowledgeBase, trace_id: str, *, max_candidates: int = 100,
             timeout: float | None = None) -> Abstraction:
    """All candidate task sequences (at most ``max_candidates``) of the NEEM of ``trace_id``.

    The NEEM must be in the knowledge base (:func:`nrp.synth.neem.ingest`). Raises
    ``LookupError`` if it is not.
    """
    names = _Names(trace_id)
    episode = queries.episode(kb, trace_id)
    if episode is None:
        raise LookupError(f"no NEEM for trace {trace_id!r} in the knowledge base: ingest it first")
    terms, truncated = queries.abstraction_page(kb, episode, max_candidates, timeout)
    result = Abstraction(trace_id, truncated=truncated)
    tasks: dict[str, TaskCandidate] = {}
    for term in terms:
        if term["functor"] == "no_interpretation":
            action, reasons = term["args"]
            begin, end = queries.time_interval(kb, action)
            result.failure = Failure(
                names.name(action), begin, end,
                tuple(Reason(names.name(r["args"][0]), r["args"][2], **names.condition(r["args"][3])) for r in reasons))
            return result
        sequence = []
        for task in term["args"][0]:
            if task not in tasks:
                tasks[task] = _task_candidate(kb, names, task)
            sequence.append(tasks[task])
        result.candidates.append(sequence)
    return result


def _task_candidate(kb: KnowledgeBase, names: _Names, task: str) -> TaskCandidate:
    info = queries.task_info(kb, task)
    task_type, action, start, end, params, proof, actions = info
    return TaskCandidate(
        task=task, type=curie(task_type), action=names.name(action), start=start, end=end,
        parameters=tuple(Parameter(curie(p["args"][0]), names.value(p["args"][1])) for p in params),
        proof=tuple(_proof_step(names, step) for step in proof), actions=tuple(names.name(a) for a in actions))

"""The hand-written answer corpus (``tests/data/assist/answers.json``): each answer to one of the
assistant's questions with the parse expected, and how well :meth:`Assistant.understand` does on
it (used by ``tests/test_assist.py`` and ``bench/assistant.py``).

An entry: ``{"question": name, "answer": text, "expect": value, "category": ...}``; ``expect`` is
a number in the question's unit, an option as a CURIE (``blade:`` for the blade cell's map), or
null when the assistant should ask again (a refusal, garbage, an ambiguity, a value out of range).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nrp.formats.namespaces import NRP, SFT, expand, scene_namespace
from nrp.synth.assist.dialogue import Assistant, Question

__all__ = ["QUESTIONS", "Outcome", "evaluate", "load_corpus"]

#: The corpus's question names: (metatask type, slot).
QUESTIONS: dict[str, tuple[str, str]] = {
    "cutting_depth": (SFT + "Sanding", f"parameter:{SFT}CuttingDepth"),
    "force": (SFT + "Sanding", f"parameter:{NRP}ContactForce"),
    "speed": (SFT + "Sanding", f"parameter:{NRP}ToolSpeed"),
    "overlap": (SFT + "Polishing", f"parameter:{SFT}PathOverlap"),
    "task": (SFT + "Sanding", "type"),
    "material": (SFT + "Sanding", "material"),
    "workpiece": (SFT + "Sanding", "workpiece"),
    "tool": (SFT + "Sanding", "tool"),
    "finish": (SFT + "Sanding", f"parameter:{SFT}Finish"),
    "polish_finish": (SFT + "Polishing", f"parameter:{SFT}Finish"),
    "done": (SFT + "Sanding", f"parameter:{NRP}DoneFlag"),
    "adapt": (SFT + "Sanding", f"adapt:{SFT}Finish"),
}


@dataclass(frozen=True)
class Outcome:
    """One corpus entry's result: what was expected, what was understood, whether they agree."""

    question: str
    answer: str
    category: str
    expected: Any
    got: Any
    correct: bool


def load_corpus(path: str | Path) -> list[dict[str, Any]]:
    """The corpus entries of ``path``."""
    return json.loads(Path(path).read_text("utf-8"))["answers"]


def _expected(value: Any) -> Any:
    if isinstance(value, str):
        return scene_namespace("blade") + value.split(":", 1)[1] if value.startswith("blade:") else expand(value)
    return value


def evaluate(assistant: Assistant, entries: list[dict[str, Any]]) -> list[Outcome]:
    """Every entry understood by ``assistant`` against its expectation."""
    questions: dict[str, Question] = {name: assistant.question(*spec) for name, spec in QUESTIONS.items()}
    out = []
    for entry in entries:
        question = questions[entry["question"]]
        parsed = assistant.understand(question, entry["answer"])
        expected = _expected(entry["expect"])
        if not parsed.ok:
            got = None
        else:
            got = parsed.choice if question.kind == "option" else parsed.value
        if expected is None or got is None:
            correct = expected is None and got is None
        elif isinstance(expected, float | int):
            correct = math.isclose(float(got), float(expected), rel_tol=1e-5, abs_tol=1e-9)
        else:
            correct = got == expected
        out.append(Outcome(entry["question"], entry["answer"], entry["category"], expected, got, correct))
    return out

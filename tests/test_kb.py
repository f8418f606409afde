"""The Python bridge and the query layer, through the real embedded SWI-Prolog."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest

from nrp.formats.namespaces import NRP, curie, expand
from nrp.kb.bridge import KnowledgeBase, PrologError, QueryTimeout, quote_atom

SHOP = "http://w3id.org/nrp/shop#"


def test_bundled_ontologies_are_loaded(kb):
    graphs = kb.graphs()
    assert set(graphs) >= {"ontology/upper", "ontology/nrp", "ontology/shop"}
    assert all(n > 0 for n in graphs.values())


def test_subclass_of_is_transitive_and_reflexive(kb):
    supers = [a["C"] for a in kb.query("subclass_of(shop:'ShelfMountingBar', C)")]
    assert supers[0] == SHOP + "ShelfMountingBar"
    assert NRP + "Hook" in supers and NRP + "Peg" in supers
    assert "http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#PhysicalObject" in supers
    assert not kb.ask("subclass_of(shop:'Table', nrp:'Peg')")


def test_answers_are_python_values(kb):
    (answer,) = kb.query("X = \"it's\", Y = 'a b', Z = [1, 2.5, f(x)], W = _, V = soma:'Grasping'")
    assert answer == {"X": "it's", "Y": "a b", "Z": [1, 2.5, {"functor": "f", "args": ["x"]}],
                      "W": None, "V": "http://www.ease-crc.org/ont/SOMA.owl#Grasping"}


def test_project_call_unproject(clean_kb):
    kb = clean_kb
    kb.query("kb_project([instance_of(shop:'Salve_1', shop:'HealingSalve'), "
             "holds(shop:'Salve_1', nrp:hasFrameName, \"salve\")])")
    assert kb.ask("instance_of(shop:'Salve_1', shop:'Product')")
    assert kb.query_one("holds(shop:'Salve_1', soma:hasNameString, N)") == {"N": "salve"}
    kb.query("kb_unproject(instance_of(shop:'Salve_1', shop:'HealingSalve'))")
    assert not kb.ask("instance_of(shop:'Salve_1', shop:'Product')")


def test_unknown_prefix_is_a_clear_error(kb):
    with pytest.raises(PrologError) as err:
        kb.query("instance_of(X, foo:'Bar')")
    assert err.value.type == "existence_error"
    assert "rdf_prefix `foo' does not exist" in err.value.message


def test_unknown_class_is_a_clear_error(kb):
    with pytest.raises(PrologError, match="class .*shop#NoSuchProduct.* does not exist"):
        kb.query("instance_of(X, shop:'NoSuchProduct')")


def test_syntax_error_names_the_problem(kb):
    with pytest.raises(PrologError) as err:
        kb.query("instance_of(X,")
    assert err.value.type == "syntax_error"


def test_time_limit(kb):
    with pytest.raises(QueryTimeout):
        kb.query("repeat, fail", timeout=0.3)
    assert kb.ask("true")  # the engine is still usable


def test_max_answers_and_truncation(kb):
    answers, truncated = kb.query_page("between(1, 10, X)", max_answers=3)
    assert [a["X"] for a in answers] == [1, 2, 3] and truncated
    answers, truncated = kb.query_page("between(1, 3, X)", max_answers=3)
    assert len(answers) == 3 and not truncated


def test_queries_from_many_threads(kb):
    results, errors = [], []

    def worker(i: int) -> None:
        try:
            for _ in range(20):
                results.append(kb.query(f"X is {i} * 2")[0]["X"] == i * 2)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(results) == 160 and all(results)


def test_threads_query_on_their_own_engines_and_leave_none_behind():
    """Each thread answers on a Prolog engine of its own, attached at its first query and
    destroyed when the thread ends; the process then exits cleanly (no engines left over)."""
    script = (
        "import gc, threading\n"
        "from nrp.kb.bridge import KnowledgeBase\n"
        "kb = KnowledgeBase(load_ontologies=False)\n"
        "count = lambda: kb.query_one('aggregate_all(count, thread_property(_, status(_)), N)')['N']\n"
        "before = count()\n"
        "seen = []\n"
        "def ask():\n"
        "    seen.append(count())\n"
        "threads = [threading.Thread(target=ask) for _ in range(4)]\n"
        "[t.start() for t in threads]; [t.join() for t in threads]\n"
        "gc.collect()\n"
        "print(before, max(seen) > before, count())\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    before, grew, after = proc.stdout.split()
    assert grew == "True" and after == before           # the threads had engines, and they are gone
    assert "Failed to stop" not in proc.stderr and not proc.stderr.strip(), proc.stderr


def test_malformed_turtle_names_file_and_line_and_changes_nothing(clean_kb, tmp_path: Path):
    kb = clean_kb
    good = tmp_path / "good.ttl"
    good.write_text("@prefix ex: <http://example.org/> .\nex:a ex:p ex:b .\n")
    bad = tmp_path / "bad.ttl"
    bad.write_text("@prefix ex: <http://example.org/> .\nex:a ex:p ex:b .\nex:c ex:p\n ex:d ex:e .\n")
    before = kb.graphs()
    with pytest.raises(PrologError) as err:
        kb.load_all([(good, "test/good"), (bad, "test/bad")])
    assert err.value.type == "syntax_error"
    assert f"{bad}:4:" in err.value.message
    assert kb.graphs() == before


def test_load_unload_and_snapshot(clean_kb, tmp_path: Path):
    kb = clean_kb
    f = tmp_path / "x.ttl"
    f.write_text("@prefix shop: <http://w3id.org/nrp/shop#> .\nshop:T0 a shop:Table .\n")
    kb.load(f, graph="scene/test")
    assert kb.graphs()["scene/test"] == 1
    assert kb.ask("instance_of(shop:'T0', soma:'DesignedFurniture')")
    snap = tmp_path / "kb.snapshot"
    kb.save(snap)
    kb.unload("scene/test")
    assert "scene/test" not in kb.graphs()
    assert not kb.ask("instance_of(shop:'T0', shop:'Table')")
    kb.restore(snap)
    assert kb.graphs()["scene/test"] == 1
    assert kb.ask("instance_of(shop:'T0', shop:'Table')")


def test_only_one_open_knowledge_base(kb):
    with pytest.raises(RuntimeError, match="already open"):
        KnowledgeBase()


def test_curie_helpers():
    assert curie(SHOP + "Table") == "shop:Table"
    assert expand("shop:Table") == SHOP + "Table"
    assert curie("http://example.org/x") == "http://example.org/x"
    with pytest.raises(ValueError, match="unknown prefix"):
        expand("foo:Bar")


# Every character quote_atom must escape, and the awkward ones it must leave alone.
CONTROL = "".join(map(chr, [*range(0x20), 0x7F, *range(0x80, 0xA0)]))
AWKWARD_ATOMS = [
    "", CONTROL, *CONTROL, "it's", "\"quoted\"", "back\\slash\\", "\\", "'", "\\'", "'\\",
    "a\x00b", "line\r\nbreak", "\\x41\\", "\\n", "0'a", "\u2028\u2029", "\ufeff\ufffe\uffff",
    "\U0001F600\U0001F9EA\U0010FFFD", "Ωmega ünïcödé 漢字", "'), halt, ('", "' . X = '",
    "x" * 100_000,
]


@pytest.mark.parametrize("text", AWKWARD_ATOMS, ids=lambda t: repr(t)[:30])
def test_quote_atom_round_trips_through_prolog(kb, text):
    """Any string (of Unicode scalar values) comes back from Prolog unchanged, as one atom."""
    quoted = quote_atom(text)
    assert not any(ch in CONTROL for ch in quoted)  # the goal text holds no control character
    answer = kb.query_one(f"X = {quoted}, atom(X), atom_length(X, N), atom_codes(X, C)")
    assert answer["X"] == text
    assert answer["N"] == len(text)
    assert answer["C"] == [ord(ch) for ch in text]


def test_quote_atom_inside_a_quoted_goal(kb):
    """The bridge quotes the whole goal once more: what a goal quotes survives both readings."""
    text = CONTROL + "'\\\"\U0001F600"
    goal = f"atom_codes({quote_atom(text)}, C)"
    assert kb.query_one(goal)["C"] == [ord(ch) for ch in text]
    twice = f"term_string(G, {quote_atom(goal)}, [variable_names(B)]), call(G), memberchk('C'=C, B)"
    assert kb.query_one(twice)["C"] == [ord(ch) for ch in text]


def test_quote_atom_refuses_a_lone_surrogate():
    with pytest.raises(ValueError, match=r"lone surrogate U\+D800 at index 1"):
        quote_atom("a\ud800b")

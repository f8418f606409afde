"""Our ontologies against the real SOMA and DUL (../shared/ontologies/soma) and HermiT."""

from __future__ import annotations

from functools import lru_cache

import pytest
import rdflib
from conftest import SOMA_DIR, require_shared
from rdflib import OWL, RDF, RDFS

from nrp.kb.bridge import ONTOLOGY_DIR, KnowledgeBase
from nrp.kb.consistency import check_consistency

SOMA = "http://www.ease-crc.org/ont/SOMA.owl#"
DUL = "http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#"


@lru_cache(maxsize=1)
def real_graph() -> rdflib.Graph:
    g = rdflib.Graph()
    g.parse(require_shared(SOMA_DIR / "SOMA.owl"), format="xml")
    g.parse(SOMA_DIR / "DUL.owl", format="xml")
    return g


def ours() -> rdflib.Graph:
    g = rdflib.Graph()
    for path in sorted(ONTOLOGY_DIR.glob("*.ttl")):
        g.parse(path, format="turtle")
    return g


def upper_terms(g: rdflib.Graph) -> set[rdflib.URIRef]:
    return {t for t in set(g.subjects()) | set(g.predicates()) | set(g.objects())
            if isinstance(t, rdflib.URIRef) and str(t).startswith((SOMA, DUL))}


def closure(g: rdflib.Graph, node, prop) -> set:
    seen, todo = set(), [node]
    while todo:
        for sup in g.objects(todo.pop(), prop):
            if isinstance(sup, rdflib.URIRef) and sup not in seen:
                seen.add(sup)
                todo.append(sup)
    return seen


def test_every_soma_and_dul_iri_is_declared_in_the_real_ontologies():
    real = real_graph()
    declared = {s for s in real.subjects(RDF.type, None)}
    terms = upper_terms(ours())
    assert len(terms) > 100
    missing = sorted(str(t) for t in terms if t not in declared)
    assert missing == []


def test_every_axiom_between_soma_and_dul_terms_is_entailed():
    real, mine = real_graph(), ours()
    checked = 0
    for prop in (RDFS.subClassOf, RDFS.subPropertyOf):
        for sub, sup in mine.subject_objects(prop):
            if sub in upper_terms(mine) and sup in upper_terms(mine):
                assert sup in closure(real, sub, prop), f"{sub} {prop} {sup} is not entailed by SOMA/DUL"
                checked += 1
    for a, b in mine.subject_objects(OWL.inverseOf):
        if a in upper_terms(mine) and b in upper_terms(mine):
            assert (a, OWL.inverseOf, b) in real or (b, OWL.inverseOf, a) in real, f"{a} inverse {b}"
            checked += 1
    assert checked > 100


def test_our_terms_live_in_our_namespaces():
    allowed = ("http://w3id.org/nrp/robot#", "http://w3id.org/nrp/shop#", "http://w3id.org/nrp/surface#", SOMA, DUL,
               str(RDF), str(RDFS), str(OWL), "http://www.w3.org/2001/XMLSchema#", "http://w3id.org/nrp/")
    for t in set(ours().subjects()):
        if isinstance(t, rdflib.BNode):  # rdf:List cells of nrp:taskParameters
            continue
        assert str(t).startswith(allowed), t


def test_knowledge_base_over_the_real_soma_and_dul(kb):
    require_shared(SOMA_DIR / "SOMA.owl")
    try:
        kb.load_ontologies(SOMA_DIR)
        graphs = kb.graphs()
        assert graphs["ontology/soma"] > 5000 and graphs["ontology/dul"] > 1000
        assert "ontology/upper" not in graphs
        assert kb.ask("subclass_of(soma:'Grasping', dul:'Task')")
        assert kb.ask("subclass_of(shop:'HealingSalve', dul:'PhysicalObject')")
        assert not kb.ask("subclass_of(soma:'Grasping', dul:'PhysicalObject')")
        tasks = {a["T"] for a in kb.query("subclass_of(T, soma:'Manipulating')")}
        assert {SOMA + "Grasping", SOMA + "PickingUp", SOMA + "Retracting"} <= tasks
        kb.query("with_graph(test, kb_project(instance_of(nrp:'Robot_0', nrp:'UR5eRobotiq')))")
        assert kb.ask("instance_of(nrp:'Robot_0', dul:'PhysicalAgent')")
        assert kb.ask("instance_of(nrp:'Robot_0', dul:'Agent')")
        assert not kb.ask("instance_of(nrp:'Robot_0', dul:'Event')")
        kinds = {a["C"] for a in kb.query("instance_of(nrp:'Robot_0', C)")}
        assert DUL + "Object" in kinds and str(OWL.NamedIndividual) not in kinds
    finally:
        kb.unload("test")
        kb.load_ontologies()
    assert "ontology/soma" not in kb.graphs()


def test_hermit_finds_our_ontologies_consistent():
    report = check_consistency()
    assert report.consistent, report.summary()
    assert report.unsatisfiable == []
    assert report.ok


def test_hermit_finds_an_inconsistency(tmp_path):
    broken = tmp_path / "broken.ttl"
    broken.write_text("""
        @prefix owl: <http://www.w3.org/2002/07/owl#> .
        @prefix dul: <http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#> .
        @prefix shop: <http://w3id.org/nrp/shop#> .
        shop:Product owl:disjointWith dul:PhysicalObject .
    """)
    report = check_consistency(extra=[broken])
    assert not report.ok
    assert "shop:HealingSalve" in report.ours_unsatisfiable

"""Consistency of the nrp ontologies, checked by HermiT through owlready2.

Usage::

    from nrp.kb.consistency import check_consistency
    report = check_consistency()            # upper + nrp + shop
    report.consistent, report.unsatisfiable  # True, []
    check_consistency(soma_dir="~/soma")    # nrp + shop over the real SOMA and DUL

owlready2 reads no Turtle, so the files are merged with rdflib and handed
over as N-Triples. HermiT needs Java (``java`` on PATH).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import rdflib

from nrp.formats.namespaces import curie
from nrp.kb.bridge import ONTOLOGY_DIR

OUR_ONTOLOGIES = ("nrp.ttl", "shop.ttl", "skills.ttl", "metatask.ttl", "surface.ttl", "surface_iterative.ttl",
                  "polishing.ttl")


@dataclass
class ConsistencyReport:
    """What HermiT found: ``consistent`` and the unsatisfiable named classes (CURIEs)."""

    consistent: bool
    unsatisfiable: list[str] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    error: str | None = None

    @property
    def ours_unsatisfiable(self) -> list[str]:
        """The unsatisfiable classes that nrp defines (``nrp:``/``shop:``/``sft:``), not SOMA's or DUL's own."""
        return [c for c in self.unsatisfiable if c.startswith(("nrp:", "shop:", "sft:"))]

    @property
    def ok(self) -> bool:
        """Consistent, and none of our classes is unsatisfiable."""
        return self.consistent and not self.ours_unsatisfiable

    def summary(self) -> str:
        lines = [f"{'consistent' if self.consistent else 'INCONSISTENT'}: {', '.join(self.files)}"]
        if self.ours_unsatisfiable:
            lines.append("unsatisfiable nrp classes: " + ", ".join(self.ours_unsatisfiable))
        others = [c for c in self.unsatisfiable if c not in self.ours_unsatisfiable]
        if others:
            lines.append("unsatisfiable classes of the imported ontologies (not ours): " + ", ".join(others))
        if self.error:
            lines.append(self.error)
        return "\n".join(lines)


def ontology_files(soma_dir: str | Path | None = None, extra: list[Path] | None = None) -> list[Path]:
    """The files that make up the knowledge base's ontologies (upper module or real SOMA/DUL first)."""
    if soma_dir is None:
        upper = [ONTOLOGY_DIR / "upper.ttl"]
    else:
        folder = Path(soma_dir).expanduser()
        upper = [folder / "DUL.owl", folder / "SOMA.owl"]
    return upper + [ONTOLOGY_DIR / name for name in OUR_ONTOLOGIES] + list(extra or [])


def check_consistency(soma_dir: str | Path | None = None, extra: list[Path] | None = None) -> ConsistencyReport:
    """Run HermiT over the ontologies (plus ``extra`` RDF files) and report."""
    import owlready2

    files = ontology_files(soma_dir, extra)
    graph = rdflib.Graph()
    for path in files:
        graph.parse(path, format="xml" if path.suffix in (".owl", ".rdf", ".xml") else "turtle")
    names = [p.name for p in files]
    with tempfile.TemporaryDirectory() as tmp:
        merged = Path(tmp) / "merged.nt"
        graph.serialize(merged, format="nt", encoding="utf-8")
        world = owlready2.World()
        onto = world.get_ontology(merged.as_uri()).load()
        try:
            with onto:
                owlready2.sync_reasoner_hermit(world, infer_property_values=False, debug=0)
        except owlready2.OwlReadyInconsistentOntologyError as exc:
            return ConsistencyReport(False, files=names, error=str(exc).strip().splitlines()[0])
        unsat = sorted(curie(c.iri) for c in world.inconsistent_classes() if c.iri != str(owlready2.Nothing.iri))
    return ConsistencyReport(True, unsat, names)

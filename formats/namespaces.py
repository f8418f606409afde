"""The IRIs nrp speaks in: SOMA and DUL with their real IRIs, ours under ``w3id.org/nrp``.

>>> curie(NRP + "InsertHoleOntoPeg")
'nrp:InsertHoleOntoPeg'
>>> expand("shop:HealingSalve")
'http://w3id.org/nrp/shop#HealingSalve'
>>> neem_namespace("hang_00"), scene_namespace("lab")
('http://w3id.org/nrp/neem/hang_00#', 'http://w3id.org/nrp/scene/lab#')
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

__all__ = ["DUL", "NEEM_NS", "NRP", "OWL", "PREFIXES", "RDF", "RDFS", "SCENE_NS", "SFT", "SHOP", "SOMA",
           "STANDARD_PREFIXES", "TEXT_PREFIXES", "XSD", "curie", "expand", "neem_namespace", "scene_namespace"]

SOMA = "http://www.ease-crc.org/ont/SOMA.owl#"
DUL = "http://www.ontologydesignpatterns.org/ont/dul/DUL.owl#"
NRP = "http://w3id.org/nrp/robot#"
SHOP = "http://w3id.org/nrp/shop#"
#: The surface-treatment application module of the assistant (``kb/ontologies/surface.ttl``).
SFT = "http://w3id.org/nrp/surface#"
RDF = "http://www.w3.org/1999/02/22-rdf-syntax-ns#"
RDFS = "http://www.w3.org/2000/01/rdf-schema#"
OWL = "http://www.w3.org/2002/07/owl#"
XSD = "http://www.w3.org/2001/XMLSchema#"
#: Where the individuals of a demonstration's NEEM live: ``NEEM_NS + <trace id> + "#"``.
NEEM_NS = "http://w3id.org/nrp/neem/"
#: Where a scene's individuals live: ``SCENE_NS + <scene name> + "#"``.
SCENE_NS = "http://w3id.org/nrp/scene/"

#: The prefixes a demonstration trace may use without declaring them (the spec's four);
#: the CURIEs of a program's text form are these and ``sft`` (:data:`TEXT_PREFIXES`).
STANDARD_PREFIXES: Mapping[str, str] = MappingProxyType({"soma": SOMA, "dul": DUL, "nrp": NRP, "shop": SHOP})
#: The CURIE prefixes of a program's text form: the standard four and the assistant's ``sft``.
TEXT_PREFIXES: Mapping[str, str] = MappingProxyType({**STANDARD_PREFIXES, "sft": SFT})
#: The prefixes registered in the knowledge base.
PREFIXES: Mapping[str, str] = MappingProxyType({**STANDARD_PREFIXES, "sft": SFT, "rdf": RDF, "rdfs": RDFS, "owl": OWL,
                                                "xsd": XSD})


def neem_namespace(trace_id: str) -> str:
    """The namespace of a NEEM's individuals."""
    return f"{NEEM_NS}{trace_id}#"


def scene_namespace(name: str) -> str:
    """The namespace of scene ``name``'s individuals."""
    return f"{SCENE_NS}{name}#"


def curie(iri: str) -> str:
    """Shorten a full IRI with :data:`PREFIXES`: ``soma:Grasping``; unknown ones unchanged."""
    for prefix, ns in PREFIXES.items():
        if iri.startswith(ns):
            return f"{prefix}:{iri[len(ns):]}"
    return iri


def expand(term: str) -> str:
    """Expand a CURIE (``shop:HealingSalve``) to its full IRI; full IRIs pass unchanged.

    Raises ``ValueError`` for an unknown prefix.
    """
    if term.startswith(("http://", "https://", "urn:")):
        return term
    prefix, sep, local = term.partition(":")
    if not sep or prefix not in PREFIXES:
        raise ValueError(f"unknown prefix in {term!r}; known: {', '.join(PREFIXES)}")
    return PREFIXES[prefix] + local

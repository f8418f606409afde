"""Shared fixtures: one knowledge base per test session (SWI-Prolog is embedded once)."""

from __future__ import annotations

from pathlib import Path

import pytest

from nrp.kb import queries
from nrp.kb.bridge import KnowledgeBase

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
SOMA_DIR = SHARED / "ontologies" / "soma"
DATA = Path(__file__).resolve().parent / "data"
#: The graphs of the bundled ontologies.
ONTOLOGY_GRAPHS = {"ontology/upper", "ontology/nrp", "ontology/shop", "ontology/skills", "ontology/metatask",
                   "ontology/surface", "ontology/surface_iterative", "ontology/polishing"}


def require_shared(path: Path) -> Path:
    """Skip the test when ``../shared`` (present in CI, absent in a user's clone) lacks ``path``."""
    if not path.exists():
        pytest.skip(f"{path} is absent: the ../shared reference material is only in the project's CI")
    return path


@pytest.fixture(scope="session", autouse=True)
def _torch_on_one_thread():
    """Torch on one intra-op thread for the whole run: on the shared 2-core CPU the small
    batched ops of kinematics, shadow skills and the planner are many times faster so."""
    from nrp.shadow.kinematics import one_thread

    with one_thread():
        yield


@pytest.fixture(scope="session")
def kb() -> KnowledgeBase:
    """The session's knowledge base with the bundled ontologies loaded."""
    base = KnowledgeBase()
    yield base
    base.close()


def _restore(kb: KnowledgeBase) -> None:
    """Back to just the bundled ontologies."""
    for graph in kb.graphs():
        if not graph.startswith("ontology/"):
            kb.unload(graph)
    queries.unload_tracks(kb)  # TF tracks of every NEEM
    if set(kb.graphs()) != ONTOLOGY_GRAPHS:
        kb.load_ontologies()


@pytest.fixture
def clean_kb(kb: KnowledgeBase) -> KnowledgeBase:
    """The session knowledge base, restored to just the bundled ontologies after the test."""
    yield kb
    _restore(kb)


@pytest.fixture(scope="module")
def module_kb(kb: KnowledgeBase) -> KnowledgeBase:
    """The session knowledge base for a module's fixtures (one process has one KB), restored to
    just the bundled ontologies after the module."""
    yield kb
    _restore(kb)

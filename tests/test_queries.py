"""kb/queries.py: each typed question answers as the predicate behind it does, and no argument,
however it is spelt, can change the goal (quoting is done once, there)."""

from __future__ import annotations

import pytest

from nrp.formats.namespaces import NRP, SHOP, SOMA
from nrp.kb import queries
from nrp.kb.bridge import PrologError
from nrp.sim.scene import load_scene

HOSTILE = ["x'), halt, ('", "a\\' , shell(ls) , '", "\nhalt.\n", "it's", "Ümläut \u2028 🦾"]


@pytest.fixture(scope="module")
def lab(kb):
    scene = load_scene(kb, "lab")
    yield scene
    scene.unload(kb)


def test_class_questions(kb):
    assert queries.is_class(kb, SHOP + "HealingSalve")
    assert not queries.is_class(kb, SHOP + "NoSuchThing")
    assert queries.is_subclass(kb, SHOP + "ShelfMountingBar", NRP + "Hook")
    assert not queries.is_subclass(kb, NRP + "Hook", SHOP + "ShelfMountingBar")
    assert queries.count_classes(kb) > 50


def test_scene_questions(kb, lab):
    bar = next(iri for iri in lab.individuals if queries.is_instance(kb, iri, NRP + "Peg"))
    tip = queries.feature(kb, bar, NRP + "Tip")
    assert tip is not None and tip.startswith(lab.namespace)
    assert queries.feature(kb, bar, NRP + "Hole") is None
    assert queries.asserted_type(kb, bar) == SHOP + "ShelfMountingBar"
    assert queries.is_designed_object(kb, bar)
    assert not queries.is_designed_object(kb, lab.robot)
    assert queries.skill_parameter(kb, NRP + "InsertHoleOntoPeg", NRP + "MoveToPoint", "no_such_parameter") is None


@pytest.mark.parametrize("text", HOSTILE)
def test_no_argument_changes_a_goal(kb, text):
    assert not queries.is_class(kb, text)
    with pytest.raises(PrologError, match="does not exist"):      # an unknown class, named as given
        queries.is_subclass(kb, text, SOMA + "PhysicalTask")
    assert not queries.is_instance(kb, text, NRP + "Peg")
    assert queries.feature(kb, text, NRP + "Tip") is None
    assert queries.value(kb, text, NRP + "hasSize") is None
    assert queries.episode(kb, text) is None
    assert queries.asserted_type(kb, text) is None
    assert queries.time_interval(kb, text) is None
    assert queries.count_classes(kb) > 50           # still there: nothing was halted or unloaded

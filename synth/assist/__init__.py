"""The interactive programming assistant (the seed's MetaWizard2, section 4.2): metatasks from
the knowledge base (``kb/ontologies/metatask.ttl``, ``surface.ttl``; ``kb/prolog/metatasks.pl``)
grounded in a dialogue with the programmer, by perception and planning in the surface-treatment
cell (:mod:`nrp.sim.cells.blade`, :mod:`nrp.sim.perception`, :mod:`nrp.sim.coverage`), and
executed as nrp programs with the user's feedback closing the loop.

- :mod:`nrp.synth.assist.dialogue`: the engine (:class:`Assistant`), its sessions and questions;
- :mod:`nrp.synth.assist.answers`: parsing free-text answers (units, number words, typos);
- :mod:`nrp.synth.assist.program`: the grounded metatask as a program, and its execution;
- :mod:`nrp.synth.assist.speech`: optional text-to-speech and speech-to-text plug-ins.
"""

from nrp.synth.assist.dialogue import Assistant, Question, Reply, Session

__all__ = ["Assistant", "Question", "Reply", "Session"]

"""nrp's ground floor: the shared formats every other part reads and writes.

Nothing here imports another part of nrp (kb, sim, synth, shadow, api all import from
here; ``tests/test_layout.py`` checks the direction):

- :mod:`nrp.formats.errors`: :class:`~nrp.formats.errors.NrpError`, the one base of the errors nrp
  reports, each with its place and message;
- :mod:`nrp.formats.namespaces`: the IRIs of SOMA, DUL and ours, CURIEs;
- :mod:`nrp.formats.json_text`: strict JSON reading (no duplicate keys, NaN, endless nesting);
- :mod:`nrp.formats.schema_messages`: JSON Schema errors as messages with their places;
- :mod:`nrp.formats.trace`, :mod:`nrp.formats.trace_reader`, :mod:`nrp.formats.trace_checks`:
  demonstrations (``nrp-trace/1``): the model, reading, the spec's checks;
- :mod:`nrp.formats.timeline`: a demonstration's actions in time (recorded and anonymous);
- :mod:`nrp.formats.values`, :mod:`nrp.formats.skill_types`, :mod:`nrp.formats.program`,
  :mod:`nrp.formats.program_text`: robot programs (``nrp-program/1``): typed values and
  units, the skill-type registry, the model and JSON, the readable text form;
- :mod:`nrp.formats.trajectories`: executed skills' trajectories on disk (``nrp-trajectories/1``).
"""

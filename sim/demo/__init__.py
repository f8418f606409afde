"""The demonstration recorder: a MuJoCo supermarket with a scripted hand that performs a task
and writes what it observed as an ``nrp-trace/1`` trace (``nrp record``).

- :mod:`nrp.sim.demo.env`: the demonstration environment (shelf, bar, basket, products, a free hand);
- :mod:`nrp.sim.demo.hand`: the scripted hand and its motion segments;
- :mod:`nrp.sim.demo.recorder`: states and tracks read off the physics, debounced;
- :mod:`nrp.sim.demo.record`: the scenarios (hang, unhang, place) and the trace writer.
"""

"""Small experiment cells built in code, for the shadow-program experiments:

- :mod:`nrp.sim.cells.peg`: the peg-in-hole cell (spiral search; SPI);
- :mod:`nrp.sim.cells.household`: the cup-into-cupboard cell (motion planning; SPI-DP);
- :mod:`nrp.sim.cells.blade`: the surface-treatment cell of the assistant (a blade section with defects).
"""

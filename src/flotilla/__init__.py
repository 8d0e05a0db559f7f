"""flotilla: distributed receding-horizon formation control of multi-vehicle systems.

The control loop every algorithm here shares::

    measure (sensors, noise) ─▶ read inbox (neighbours' assumed trajectories)
            ─▶ solve the local problem ─▶ apply the first interval ─▶ send own assumed trajectory

``flotilla.sim.Simulator`` runs that loop for any ``flotilla.control.Controller``;
``flotilla.scenario`` reads and validates run descriptions; ``flotilla.build``
turns one into a simulator.

Examples
--------
>>> from flotilla import scenario, build, metrics
>>> sc = scenario.load("wang2011-sim1-relative")
>>> result = build.simulate(sc)
>>> metrics.compute(result)["formation_error_final"] < 0.1
True
"""

__version__ = "0.1.0"

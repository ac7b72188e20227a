"""The simulated world: the drifted arm, the faults rehearsed on it, the card tasks run on it
and what the true arm did (audits, errors), and the same world in MuJoCo (physics).

Simulation only: these modules know the true drift. Nothing below the application layer
imports them (tests/test_architecture.py): the controller sees the world only through the
:class:`~safelearn.arm.Arm` protocol and the readings it returns.
"""

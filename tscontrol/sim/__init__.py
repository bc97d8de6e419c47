"""Simulation: plants (abstract, drive-avg, drive-pwm) and compiled closed loops.

Import the submodules directly (``tscontrol.sim.abstract_loop``, ``.plants``, ``.drive_loop``,
``.scenarios``).
"""

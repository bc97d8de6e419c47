"""Online algorithms as pure CasADi step Functions: SQTOC + LQR, PTC, Kalman filter, speed PI.

Import the submodules directly (``tscontrol.control.sqtoc``, ``.lqr``, ``.ptc``, ``.kalman``,
``.speed``, ``.controller``); this package imports nothing so that each builds alone.
"""

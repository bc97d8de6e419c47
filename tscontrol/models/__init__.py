"""CasADi SX models, each a factory returning named ``casadi.Function`` objects.

* :func:`~tscontrol.models.drive.drive_model`: full drive eqs. (1)-(3), alpha-beta and dq frames.
* :func:`~tscontrol.models.inverter.inverter_model`: two-level VSI eq. (5).
* :func:`~tscontrol.models.abstract.abstract_model`: abstract two-mass system eq. (11)-(20).
* :func:`~tscontrol.models.gamma.gamma_curve`: the Gamma curve of section 4.1 (eqs. (34)-(39)).
"""

from tscontrol.models.abstract import AbstractModel, abstract_model  # noqa: F401
from tscontrol.models.drive import DriveModel, drive_model  # noqa: F401
from tscontrol.models.gamma import GammaCurve, gamma_curve  # noqa: F401
from tscontrol.models.inverter import InverterModel, inverter_model  # noqa: F401

"""The control core: the paper's synergistic hybrid feedback on Lie groups. Pure numpy, no I/O, no clock.

Modules: ``so3``, ``so2``, ``se3`` (groups), ``atlas`` (charts and closed-form Jacobians), ``synergy``
(potentials and the hysteretic jump rule), ``laws`` (feedback laws and saturations), ``controller`` (the
hybrid controller), ``tracking`` (SO(3) tracking error), ``gimbal`` (eq. 41 and the corrected eq. 42).
"""

"""Aiding sources of the navigation filter, one module each.

Every source is split as in PX4 EKF2's ``*_control`` / ``*_fusion``: a *control* part that
decides from the data which epochs carry a measurement (and, for the few decisions that need
the current estimate, a small compiled check), and a *model* part, compiled with numba, that
returns the scalar innovation and its Jacobian row for the error state. The fusion maths
(gating, Kalman update, resets) lives once, in :mod:`sweepmap.navigation.filter`.

Measurements are scalar rows of a :class:`~sweepmap.navigation.aiding.rows.Rows` table: a
2-D marker fix is two rows (along and across) of one *group*; a group is gated as a whole.
"""

"""Which attitude update to make from what is available: sunlight, eclipse, neither.

The derived attitude measurement (:class:`flight.nav.attitude_measurement.AttitudeMeasurement`)
needs a second direction besides the magnetic field; in orbit that is the Sun,
so in eclipse it returns ``SUN_ECLIPSE`` and, without this module, the
filter gets no attitude update for the whole eclipse (up to ~36 min in LEO).
The attitude then follows the gyro alone: with the paper's angle random walk
(0.0175 rad/s/sqrt(Hz)) the issue-20 orbit run lost it (median 69 deg) and,
at the exit, the gate refused 117 TRIAD quaternions before the filter caught up.

:class:`AttitudeSchedule` decides per attitude epoch (``filter.eclipse_attitude``
in the filter config, :mod:`flight.nav.mekf_config`):

* builder status ``OK`` (sunlight): the TRIAD quaternion with its covariance
  (:meth:`flight.nav.mekf.Mekf.update_quaternion`);
* ``SUN_ECLIPSE`` and ``eclipse_attitude = "magnetometer"``: the magnetometer
  direction alone against the field model at the same position and time
  (:meth:`flight.nav.mekf.Mekf.update_vector`, 2 rows, Shuster and Oh 1981's
  direction-measurement model), with the builder's magnetometer sigma,
  ``sqrt(mag_sigma_nt^2 + mag_model_sigma_nt^2) / |B_model|`` per tangent axis:
  the field-model error as measurement noise. The rotation about the field is
  unobservable from one direction at a time; it becomes observable as the field
  direction turns along the orbit (about twice per orbit in inertial space), and
  the gyro carries it in between;
* any other status: no update.

It also tracks the eclipse state from the builder's statuses: ``SUN_ECLIPSE``
enters it, a status that got past the illumination test (``OK``,
``SUN_SENSOR``, ``DEGENERATE``, ``INCONSISTENT``) leaves it; the statuses decided
before the Sun is looked at (magnetometer, time, position, model, no sun data)
change nothing. :meth:`AttitudeSchedule.step` returns the transition so the
application can emit its events. Nothing is allocated per call.
"""

from __future__ import annotations

import math

import numpy as np

from flight.nav.attitude_measurement import AttitudeMeasurement, MeasStatus

__all__ = ["AttitudeSchedule", "Transition", "Action"]


class Transition:
    """Eclipse transitions returned by :meth:`AttitudeSchedule.step`."""

    NONE = 0
    ENTRY = 1
    EXIT = 2


class Action:
    """The update chosen for an attitude epoch."""

    NONE = 0
    QUATERNION = 1
    MAGNETOMETER = 2


_OK = int(MeasStatus.OK)
_ECLIPSE = int(MeasStatus.SUN_ECLIPSE)
_SUNLIT = frozenset(int(s) for s in (MeasStatus.OK, MeasStatus.SUN_SENSOR,
                                     MeasStatus.DEGENERATE, MeasStatus.INCONSISTENT))


class AttitudeSchedule:
    """Per-epoch choice of the attitude update and the eclipse state (module docstring).

    ``eclipse_attitude``: ``"none"`` or ``"magnetometer"`` (``filter.eclipse_attitude``).
    Attributes: ``in_eclipse`` (bool, False until the first eclipse status),
    ``entries``, ``exits``, ``vector_updates`` and ``vector_rejected`` (counts),
    ``entry_t_s`` (time of the last entry, s, or NaN).
    """

    def __init__(self, eclipse_attitude: str = "none") -> None:
        if eclipse_attitude not in ("none", "magnetometer"):
            raise ValueError(f"eclipse_attitude must be 'none' or 'magnetometer', "
                             f"got {eclipse_attitude!r}")
        self.use_magnetometer = eclipse_attitude == "magnetometer"
        self.in_eclipse = False
        self.entries = 0
        self.exits = 0
        self.vector_updates = 0
        self.vector_rejected = 0
        self.entry_t_s = math.nan
        self.b_ref_gcrf_nt = np.zeros(3)  # the field model at the measurement (GCRF, nT)
        self.ref_error_gcrf = np.zeros((3, 3))  # its direction's change per nT of model error

    @classmethod
    def from_config(cls, mekf_cfg: dict) -> AttitudeSchedule:
        """From a validated filter config (:mod:`flight.nav.mekf_config`)."""
        return cls(mekf_cfg["filter"]["eclipse_attitude"])

    def step(self, status: int, t_s: float) -> int:
        """Update the eclipse state from one builder status; returns a :class:`Transition`."""
        st = int(status)
        if st == _ECLIPSE:
            if not self.in_eclipse:
                self.in_eclipse = True
                self.entries += 1
                self.entry_t_s = t_s
                return Transition.ENTRY
        elif st in _SUNLIT and self.in_eclipse:
            self.in_eclipse = False
            self.exits += 1
            return Transition.EXIT
        return Transition.NONE

    def action(self, status: int) -> int:
        """The update for a builder status (:class:`Action`)."""
        st = int(status)
        if st == _OK:
            return Action.QUATERNION
        if st == _ECLIPSE and self.use_magnetometer:
            return Action.MAGNETOMETER
        return Action.NONE

    def update_magnetometer(self, mekf, builder: AttitudeMeasurement, t_s: float,
                            b_body_nt) -> bool:
        """Fuse the magnetometer direction of the builder's last ``SUN_ECLIPSE`` call.

        ``builder.build`` evaluated the field model and the Earth orientation
        before it looked at the Sun, so its model field (ECEF) is that of this
        sample's position and time; rotated to GCRF it is the reference. Its change per nT
        of field-model error (:meth:`AttitudeMeasurement.field_error_map_gcrf`) goes with it,
        for a filter that carries the error (the ``db_field`` consider block).
        """
        sigma = builder.field_direction_gcrf(self.b_ref_gcrf_nt)
        if not sigma > 0.0:
            self.vector_rejected += 1
            return False
        ref_err = (self.ref_error_gcrf if builder.field_error_map_gcrf(self.ref_error_gcrf)
                   else None)
        ok = mekf.update_vector(t_s, b_body_nt, self.b_ref_gcrf_nt, sigma, ref_err)
        if ok:
            self.vector_updates += 1
        else:
            self.vector_rejected += 1
        return ok

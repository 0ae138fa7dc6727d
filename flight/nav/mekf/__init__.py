"""The halfsat multiplicative extended Kalman filter (42 error states).

Mission spec section 2 (Awad and Bishop): navigate the IMU navigation base in
the inertial frame (GCRF, used as J2000) from gyro and accelerometer samples,
with asynchronous GPS position, GPS velocity and derived-quaternion updates,
estimating the IMU and measurement error parameters.

Error state (order fixed by :data:`flight.nav.mekf_config.BLOCK_NAMES`; r, v and
the attitude error are always present, the other blocks are a config choice
and, when absent, are held at their nominal value, zero)::

    dr(3) dv(3) dalpha(3) | b_q(3) b_p(3) b_v(3) b_a(3) s_a(3) gamma_a(6) b_g(3) s_g(3) gamma_g(6)
                          | phi_mag(3) phi_css(3) db_field(3)

* ``r``, ``v``: IMU position and velocity, GCRF (m, m/s).
* ``q``: ``q_body_eci`` in the JPL convention of :mod:`flight.math.quat`; the
  attitude error ``dalpha`` (rad) is on the left, in the body frame:
  ``q_true = [dalpha/2; 1] (x) q``.
* ``b_q`` (rad, body): derived-quaternion bias; ``b_p`` (m, ECEF), ``b_v``
  (m/s, ECEF): GPS biases; ``b_a, s_a, gamma_a`` and ``b_g, s_g, gamma_g``:
  IMU errors as defined in :mod:`flight.nav.imu_model`. All random constants.
* ``phi_mag``, ``phi_css`` (rad, body), ``db_field`` (nT, NED):
  :data:`flight.nav.mekf_config.CONSIDER_BLOCK_NAMES`, consider-only blocks of
  direction-built attitudes: each sensor's misalignment and the field-model error, a
  Gauss-Markov process whose cross-covariances decay before the updates that read them
  (:meth:`Mekf._decay_field_model`, docs/mekf.md "Direction consider blocks").

Design notes (why the code looks like this):

* **Sparse propagation.** Only the first 9 states have dynamics; the other
  blocks are constants, so the transition matrix is ``[[Phi_dd, Phi_dc], [0, I]]``.
  With ``Phi_top = [Phi_dd, Phi_dc]`` (9 x n) the propagated covariance is
  ``P_dd = Phi_top P Phi_top^T + Q``, ``P_dc = (Phi_top P)[:, 9:]`` and ``P_cc``
  unchanged: two small matrix products instead of two n^3 ones. The
  ``accumulated`` mode multiplies the ``Phi_top`` of successive samples and the
  process noise between measurements and applies them once (algebraically
  identical; chosen by benchmark, see ``bench/mekf.py``).
* **Joseph form at O(n^2 m).** With ``C = P H^T``, ``S = H C + R`` and any gain
  ``K``, ``(I-KH) P (I-KH)^T + K R K^T = P - K C^T - C K^T + K S K^T``; this is
  the Joseph form exactly, evaluated transposed as one (n x 2m)(2m x n)
  product ``P += [S K^T - C^T; -K^T]^T [K^T; C^T]`` (:meth:`Mekf._fuse`, :mod:`.fusion`).
* **Attitude reset** (paper eq. 1) in :meth:`Mekf._apply_correction` (:mod:`.reset`):
  ``q+ = normalize([dalpha/2; 1] (x) q-)``, ``dalpha`` zeroed, and the
  covariance reset Jacobian ``G = I - [dalpha/2 x]`` applied to the attitude
  rows and columns (Markley and Crassidis, *Fundamentals of Spacecraft
  Attitude Determination and Control*, 2014, sec. 6.2.4; first order in
  dalpha, derived for the left JPL error in the docstring there).
* **Reduced order** (``[filter]`` ``blocks``, ``consider``, ``omitted``): a left-out
  block is ignored or absorbed by added accelerometer / gyro white noise in Q; a
  consider block (Schmidt-Kalman) keeps its covariance and cross-covariances with
  zero gain rows (``_gain_keep``), exact in the Joseph form. Which blocks to leave
  out is decided by the truth-versus-filter analysis (hil/analysis/suboptimal.py, ``hil
  reduce``; docs/mekf.md "Reduced-order filters").
* **Measurements** are gated by a chi-square test on the normalised
  innovation squared (:mod:`flight.core.chi2`), rejected when non-finite, stale or
  in the future, and every rejection is counted and sets a named bit.
* **Integrity**: before the first gain of each filter step that has a
  measurement, P is symmetrised and proven positive definite by a Cholesky
  factorisation (compiled, or LAPACK through :mod:`flight.nav.mekf_kernels`); at 10 Hz while
  propagating, the state and the variances are checked and P symmetrised;
  the Cholesky also runs once per second.
* **No allocation after construction**: all arrays and views are built in
  ``__init__``; the cyclic methods use ``out=`` numpy calls and scalar math.
* **Speed: two backends, one filter.** At this size a numpy call costs ~1 us
  whatever its size, so the hot path has a compiled backend,
  :mod:`flight.nav._mekf_core` (``flight/nav/_mekf_core.c``, built by ``pip install``
  where a C compiler exists), on the same preallocated arrays. ``Mekf`` chooses the
  backend once, at construction (``filter.kernels``; ``Mekf._be``), and every
  hot-path operation of the concern modules goes through that module:
  :mod:`.backend_numpy` (the reference: scalar float code for vectors and
  quaternions, the transition from one template product, the Joseph form as one
  product; what runs where the extension is not built) or :mod:`.backend_compiled`
  (the same functions, each a thin call of one C kernel). On the compiled backend
  the nominal public calls are one compiled call each from their Python method:
  ``propagate``, ``update_gps_position``, the 3-d ``update_gps_velocity`` and the
  inertial ``update_quaternion`` (``Workspace.propagate``, ``.gps``,
  ``.quaternion``: checks, counters, status bits, statistics, Earth rotation, the
  10 Hz integrity check, kernels), and hand every other call (bad input, rejections
  found before the kernels, re-initialisation, coasting, the 1 Hz gravity refresh,
  horizontal velocity, NED quaternions, vectors) back to the Python methods, which
  are the reference for them. tests/test_mekf_core.py checks every kernel against
  textbook formulas and flies both backends through the same sequence;
  tests/test_mekf_whole.py flies the one-call methods against the Python methods
  bit for bit. Figures: ``docs/mekf.md`` and ``bench/mekf.py``.

Where each concern lives (one module each, PX4 EKF2 style: one per measurement kind):

* :mod:`.layout`      - state blocks, status word, measurement kinds, constants, the
  compiled backend's lookup and flag words.
* :mod:`.filter`      - :class:`Mekf`: construction, initialisation, state I/O, accessors;
  it composes the mixins below.
* :mod:`.propagation` - IMU correction, strapdown, transition, process noise, covariance.
* :mod:`.fusion`      - what every measurement shares: pre-checks, gate, gain, Joseph form.
* :mod:`.gps`, :mod:`.quaternion`, :mod:`.vector` - the measurement models.
* :mod:`.reset`       - the attitude reset (correction applied, covariance reset Jacobian).
* :mod:`.health`      - invariants, positive definiteness, divergence, re-initialisation.
* :mod:`.checks`      - input conversion of the public methods (bad input -> NaN).

* :mod:`.backend_numpy`, :mod:`.backend_compiled` - the two backends, one function per
  hot-path operation with the same names and arguments (the filter first).

May import: stdlib, numpy, flight.config, flight.core, flight.math, flight.env, flight.nav.
"""

from flight.nav.mekf.filter import Mekf
from flight.nav.mekf.layout import (
    BLOCK_SIZES,
    HAVE_COMPILED_CORE,
    OMEGA_EARTH_RAD_S,
    InnovationStats,
    Meas,
    MekfStatus,
    Reject,
)

__all__ = ["Mekf", "MekfStatus", "Meas", "Reject", "BLOCK_SIZES", "OMEGA_EARTH_RAD_S",
           "HAVE_COMPILED_CORE", "InnovationStats"]

"""The numpy-free flight core: code that runs unchanged on CPython and MicroPython.

Everything in this package imports only ``math``, ``array`` and ``flight.core``
itself, so the same source files run on CPython 3.11 and on MicroPython 1.27
(double-precision builds; tested under the WebAssembly port in CI,
tests/micropython/, docs/micropython.md):

* ``compat``  - the few standard-library names MicroPython lacks (``IntEnum``),
  and a flat 3x3 buffer with ``m[i, j]`` indexing for the flight variants of
  :mod:`flight.math.quat` and :mod:`flight.nav.triad`.
* ``kernels`` - scalar quaternion and small-matrix kernels (JPL convention of
  :mod:`flight.math.quat`) used by the scalar filter.
* ``chi2``    - chi-square quantiles for the innovation gates (both filters).
* ``gravity`` - the zonal gravity core (J2..J6) that :mod:`flight.env.gravity` wraps.
* ``mekf``    - the reduced-order MEKF on preallocated ``array('d')`` buffers.
* ``mekf_reduced_paper`` - the board's filter configuration: issue 22's recommended
  21-state filter, generated from ``flight/data/mekf_reduced_paper.toml``
  (``deploy/micropython/make_config.py``; a board has no TOML parser).
* ``executive`` - a minimal cyclic executive (rate groups, slip counting).

The numpy-based modules (:mod:`flight.math.quat`, :mod:`flight.nav.triad`,
:mod:`flight.env.sun`, :mod:`flight.env.wmm_scalar`) also import on MicroPython: their
numpy import is optional (``compat.np`` is None there) and their flight
variants, which take caller-owned buffers, run unchanged; their checked APIs
need numpy.

May import: __future__, array, gc, math, sys, time, flight.core. Optional imports:
numpy, ulab, enum. (Optional means inside ``try``/``except ImportError``; only
:mod:`flight.core.compat` does it, and numpy is None there on MicroPython.)
"""

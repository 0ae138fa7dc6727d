"""Build hook for the one compiled module, flight._mekf_core (the MEKF hot path).

Everything else is declared in setup.cfg. The extension is optional: where no
C compiler is available the install still succeeds and flight.mekf runs on its
numpy backend (slower, same results; see docs/mekf.md).
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("flight._mekf_core", ["flight/_mekf_core.c"], optional=True)])

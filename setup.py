"""Build hook for the compiled modules: flight.nav._mekf_core (the MEKF hot path),
flight.fsw._guard_core (the upset guard's CRC-32C seals, scalar packing and covariance
symmetry check), drivers._imu_core (the ICM-20948 burst decoded in one call) and
hil.world._orbit_core (the streaming HIL world's truth orbit integrator).

Everything else is declared in setup.cfg. All extensions are optional: where no
C compiler is available the install still succeeds, flight.nav.mekf runs on its
numpy backend (slower, same results; see docs/mekf.md), flight.fsw.param_guard on
zlib's CRC-32 and numpy (slower, same detections), drivers.icm20948 on its Python
decode (slower, the same samples) and hil.loop.emulation on its
scalar Python RK4 (slower, bit-identical results). hil.world._orbit_core,
flight.fsw._guard_core and drivers._imu_core must not fuse multiply-adds
(-ffp-contract=off) to round as their Python references do.
"""

import shutil
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_py import build_py


class BuildPyWithDialectHook(build_py):
    """Also put ``halfsat_dialect.pth`` into the wheel's root (site-packages): it makes
    ``pymavlink.dialects.v20.halfsat`` importable after ``pip install``, for
    ``mavlogdump.py --dialect halfsat`` and MAVProxy (see halfsat_dialect_hook.py)."""

    def run(self):
        super().run()
        shutil.copy(Path(__file__).with_name("halfsat_dialect.pth"), self.build_lib)


setup(py_modules=["halfsat_dialect_hook"], cmdclass={"build_py": BuildPyWithDialectHook},
      ext_modules=[Extension("flight.nav._mekf_core", ["flight/nav/_mekf_core.c"], optional=True,
                             extra_compile_args=["-ffp-contract=off"]),
                   Extension("flight.fsw._guard_core", ["flight/fsw/_guard_core.c"], optional=True,
                             extra_compile_args=["-ffp-contract=off"]),
                   Extension("drivers._imu_core", ["drivers/_imu_core.c"], optional=True,
                             extra_compile_args=["-ffp-contract=off"]),
                   Extension("hil.world._orbit_core", ["hil/world/_orbit_core.c"], optional=True,
                             extra_compile_args=["-ffp-contract=off"])])

"""The install-time build of the compiled CPU frame (everything else is in pyproject.toml).

``build_py`` also compiles ``crowdsync/_engine/fast``'s C++ into the package (the library
``crowdsync.fast.packaged_path()`` names), where a C++ compiler and jax are present, so a
first ``Crowd`` builds nothing and the installed package needs no compiler at run time.
Where the build cannot run, the install goes on without it (one line says why) and the
library is built on first use instead, as before. ``CROWDSYNC_BUILD_FAST=0`` skips it.
"""

import os
import pathlib
import sys

from setuptools import Distribution, setup
from setuptools.command.build_py import build_py


class BuildPyWithFastPath(build_py):
    def run(self):
        super().run()
        if os.environ.get("CROWDSYNC_BUILD_FAST", "") == "0":
            return
        try:
            os.environ.setdefault("CROWDSYNC_NO_CACHE", "1")  # no compile-cache folder at install
            sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
            from crowdsync._engine import fast

            # An editable install (pip install -e .) imports the package from the checkout:
            # the library goes beside the sources there (git ignores it).
            out = fast.packaged_path() if getattr(self, "editable_mode", False) else pathlib.Path(
                self.build_lib, "crowdsync", "_engine", "fast", fast.packaged_path().name)
            fast.build(out=out)
            print(f"crowdsync: built the compiled CPU frame into {out}")
        except Exception as e:  # noqa: BLE001 - the first-use build is the fallback
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
            print(f"crowdsync: the compiled CPU frame was not built at install ({first}); "
                  "it is built on first use instead", file=sys.stderr)


class BinaryDistribution(Distribution):
    """The wheel holds a compiled library: tag it for this platform (not ``py3-none-any``)."""

    def has_ext_modules(self):
        return os.environ.get("CROWDSYNC_BUILD_FAST", "") != "0"


setup(cmdclass={"build_py": BuildPyWithFastPath}, distclass=BinaryDistribution)

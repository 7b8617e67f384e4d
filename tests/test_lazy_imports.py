"""The command line's deferral of numpy submodules the planner does not use (kamambare._lazy_imports)."""

import subprocess
import sys

CODE = r"""
import importlib.util, sys
from kamambare._lazy_imports import defer_numpy_submodules
defer_numpy_submodules()
import kamambare.gait, kamambare.output.results  # what `kamambare plan` imports (scipy included)
lazy = sorted(n for n in ("numpy.f2py", "numpy.testing", "numpy.ma")
              if isinstance(sys.modules.get(n), importlib.util._LazyModule))
print(",".join(lazy))
import numpy as np
import numpy.testing as npt
npt.assert_allclose(np.polynomial.legendre.leggauss(2)[0], [-3 ** -0.5, 3 ** -0.5])
print(float(np.random.default_rng(0).standard_normal()), int(np.ma.masked_array([1, 2], mask=[0, 1]).sum()))
"""


def test_planner_import_leaves_unused_numpy_submodules_unexecuted() -> None:
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, check=True).stdout.split()
    # scipy's array-API layer would have executed all three (dir(numpy) + hasattr)
    assert out[0] == "numpy.f2py,numpy.ma,numpy.testing"
    # and each works on first use, as if imported eagerly
    assert abs(float(out[1]) - 0.1257302210933933) < 1e-12
    assert out[2] == "1"

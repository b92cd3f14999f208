"""coupling/verify.py holds verify's physics kernels only: importing it runs nothing, loads no
engine and no part of validation (the runs and the verdict are validation/verify.py's)."""
import subprocess
import sys


def test_importing_the_kernels_loads_no_engine_and_no_validation():
    code = ("import sys, coupling.verify; "
            "print(' '.join(m for m in sys.modules if m.split('.')[0] in ('dem', 'validation')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          check=True)
    loaded = set(proc.stdout.split())
    assert not loaded & {"dem.library", "dem.engine", "dem.worker", "dem.launcher", "dem.run"}, loaded
    assert not {m for m in loaded if m.split(".")[0] == "validation"}, loaded

"""The figures (`formation report`, a sweep's report.png) are drawn on figures of their own:
a notebook that imports the API keeps its matplotlib backend, and pyplot is never loaded."""

import subprocess
import sys


def test_drawing_modules_leave_the_callers_matplotlib_backend_alone():
    code = ("import sys, matplotlib; matplotlib.use('svg'); "
            "import formation_swarm.tools.report, formation_swarm.experiments.figure; "
            "print(matplotlib.get_backend(), 'matplotlib.pyplot' in sys.modules)")
    out = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["svg", "False"], out.stdout

